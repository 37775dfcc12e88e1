"""Training the SNN: surrogate-gradient BPTT with cross-entropy on output spike counts, Adam.

Deterministic for a seed (one torch thread, numpy generators for augmentation and encoding).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.classes import label_map_of
from etouch_tools.config import option
from etouch_tools.errors import EtouchError, InvalidDataError, ModelError
from etouch_tools.learn import metrics, person_norm, touch_features
from etouch_tools.learn.augment import across_people, residual_warmth, spatial
from etouch_tools.learn.capturelike import Splicer, TouchCropper, capture_like, capture_windows
from etouch_tools.learn.dataset import SPLIT_NAMES, Dataset, assign_splits, index_map, load_dataset
from etouch_tools.snn import lif
from etouch_tools.snn.decision import fit_decision
from etouch_tools.snn.encode import (check_encoder, encode, encoder_card, encoder_inputs, has_delta, n_inputs,
                                     noise_delta_threshold)
from etouch_tools.snn.features import ELECTROSTATIC, N_FEATURES, PRESSURE, TEMPERATURE, Normalisation, windows_from_steps
from etouch_tools.snn.model import SNNModel, load_model, save_model


@dataclass
class TrainConfig:
    """Every training setting; the defaults are `train`'s. A field with help is a `train` option."""

    step_ms: float = option(125.0, "Model step (ms); features are averaged over it.")
    sub_steps: int = 25  # interpolation points per step (5 ms at 125 ms)
    steps_per_window: int = option(40, "Steps per classified window (window_s = step_ms * steps / 1000).", min=1)  # one 5-s window
    epochs: int = option(120, "Maximum number of epochs.", min=1)
    batch_size: int = option(32, "Windows per optimiser step.", min=1)
    lr: float = option(1e-3, "Adam learning rate.")
    patience: int = option(20, "Stop after this many epochs without a better validation accuracy.", min=1)
    seed: int = option(0, "Seed of the split, initial weights, augmentation and encoding during training.")
    noise_std: float = option(0.01, "Std of Gaussian noise added to normalised features in training.", min=0.0)
    pressure_gain_jitter: float = option(0.1, "Pressure scaled by U(1-j, 1+j) per training window.", min=0.0, max=0.9)
    modality_dropout: float = option(0.25, "Chance per window to silence temperature (and, independently, electrostatic) in training.",
                                       min=0.0, max=1.0)
    pressure_only_prob: float = option(0.0, "Chance per training window to silence both temperature and electrostatic "
                                         "(a pressure-only skin).", min=0.0, max=1.0)
    splice_prob: float = option(0.0, "Chance a training window is cut across two same-class sessions (touch already under way).",
                                  min=0.0, max=1.0)
    touch_crop_prob: float = option(0.0, "Chance a training window is one touch of its session, onset-aligned and padded like a "
                                      "short capture.", min=0.0, max=1.0)
    uncalibrated_prob: float = option(0.0, "Chance a training window's pressure is scaled as a recording in uncalibrated units is "
                                        "(one gain: its peak, as import records it, -> a typical peak).", min=0.0, max=1.0)
    encoder_seed: int = option(0, "Rate-coding seed stored in the model (used at inference and for validation).")
    split: str = option("manifest", "manifest (its split column, else stratified), stratified (70/15/15 per class) or subject "
                          "(whole subjects held out).")
    pressure_scale_quantile: float = 0.99  # pressure 1.0 = this quantile of the steps' peak taxel pressure
    val_encodings: int = 3  # validation scores average this many rate-coding draws (less selection noise)
    pressure_knee_kpa: float = option(0.0, "0: linear pressure normalisation; > 0: log1p(p / knee) compression.", min=0.0)  # was worse on synth data
    flip_prob: float = option(0.5, "Chance per training window and axis to mirror the skin (pads permuted with the grid).",
                                min=0.0, max=1.0)
    max_shift_taxels: int = option(1, "Training windows' pressure image moved by up to this many taxels per axis.", min=0, max=6)
    zoom_prob: float = option(0.0, "Chance per training window to show it as a bigger skin of the same pitch resampled onto 12x12 "
                                "(smaller footprints).", min=0.0, max=1.0)
    val_pressure_only_weight: float = option(0.0, "Share of the validation score (model selection) measured with temperature and "
                                               "electrostatic silenced.", min=0.0, max=1.0)
    warmth_prob: float = option(0.0, "Chance per training window that a patch of pads is still warm (cooling) from an earlier touch.",
                                  min=0.0, max=1.0)
    warmth_max_c: float = 3.0  # up to this warm (a hug leaves about 3 degC on the synthetic skin)
    warmth_cool_tau_s: float = 1 / 0.06  # cooling time constant of a pad (the synthetic skin's)
    encoder: str = option("rate+delta", "Input encoding: rate (192 inputs, the paper's), rate+delta (plus ON/OFF events of "
                            "pressure changes, 480 inputs) or rate+delta+global (plus population-coded total load, contact "
                            "area, centroid and speed and their changes, 600 inputs).")
    delta_threshold: float = option(0.05, "rate+delta(+global): a change of normalised pressure per step that fires an ON or "
                                      "OFF event.",
                                      min=0.0, max=1.0)
    class_weighted: bool = option(True, "Weight the loss so that every class counts alike (balanced accuracy, for unbalanced classes).")
    fit_window_steps: int = option(20, "When the median training session is shorter than the window, the window spans it in this "
                                     "many steps (short captures are not padded with seconds of rest); 0 keeps --step-ms x "
                                     "--steps-per-window. Giving either of those implies 0.", min=0)
    label_smoothing: float = option(0.0, "Cross-entropy label smoothing (a regulariser: no window is pushed to an ever larger "
                                      "spike-count margin).", min=0.0, max=0.5)
    weight_decay: float = option(0.0, "Decoupled weight decay (AdamW) per optimiser step; 0 is plain Adam.", min=0.0, max=1.0)
    # Across people (learn/person_norm.py, learn/augment.py across_people); recipes set them (train --preset).
    norm_per: str = option("", "A manifest column (subject): each value's sessions normalised with their own fit, labels unused; "
                           "empty: one fit for all (docs/study.md, per-person normalisation).")
    rate_jitter: float = option(0.0, "Training windows played at a rate log-uniform in [1 / (1 + j), 1 + j] (people touch at "
                                "other speeds).", min=0.0)
    warp_scale: float = option(0.0, "Training windows' pressure image scaled per axis by exp(U(-w, w)) (other hand sizes).",
                               min=0.0)
    warp_rotate_deg: float = option(0.0, "Training windows' pressure image turned by U(-d, d) degrees.", min=0.0, max=180.0)
    taxel_gain_jitter: float = option(0.0, "A smooth gain over the taxels within 1 +- j per training window (a sensor's uneven "
                                      "gain).", min=0.0, max=0.9)
    norm_per_typical: bool = option(False, "With --norm-per: each group's pressure scale from its median session peak, not the "
                                    "quantile of its steps' peaks (a saturating pad).")
    # Real captures' variety and selection on them (learn/capturelike.py, docs/calibration.md).
    val_capture_like_weight: float = option(0.0, "Share of the validation score (model selection) measured on one touch of each "
                                              "validation session cut and scaled like a segmented raw capture of a pressure-only "
                                              "sensor.", min=0.0, max=1.0)
    capture_spread: float = option(0.0, "Cropped (--touch-crop-prob) windows vary as much as real emotional touch varies within "
                                     "one person and class (real-calib): duration, contact area and pressure jittered "
                                     "log-uniformly by this multiple of the spread synthetic touch lacks (1: as measured; 0: off).",
                                     min=0.0, max=2.0)
    # A noisy pad (snn/encode.noise_delta_threshold, docs/study.md).
    delta_noise_z: float = option(0.0, "rate+delta(+global): the ON/OFF threshold is at least this many times the pad's "
                                    "noise, 1.4826 x the median step-to-step change of normalised pressure over the training "
                                    "sessions' taxels (recorded in the model); 0: --delta-threshold alone.", min=0.0)
    # The fields without help above (sub_steps, pressure_scale_quantile, val_encodings, warmth_max_c,
    # warmth_cool_tau_s) are the model's constants: recipes may set them, no option shows them.

    @property
    def step_ns(self) -> int:
        return int(round(self.step_ms * 1e6))


def fitted_window(cfg: TrainConfig, train_steps: Sequence[int]) -> TrainConfig:
    """cfg with the window fitted to the training sessions (their lengths in cfg's steps; labels
    unused): when the median session is shorter than the window, the window spans it in
    cfg.fit_window_steps steps of a multiple of 5 ms (5-ms sub-steps), so that short captures are
    not padded with seconds of rest. Unchanged when fit_window_steps is 0 or sessions are as long."""
    median_steps = float(np.median(train_steps)) if len(train_steps) else 0.0
    if cfg.fit_window_steps <= 0 or not 0 < median_steps < cfg.steps_per_window:
        return cfg
    step_ms = max(5.0, 5.0 * round(median_steps * cfg.step_ms / cfg.fit_window_steps / 5.0))
    return replace(cfg, step_ms=step_ms, sub_steps=int(step_ms // 5), steps_per_window=cfg.fit_window_steps)


def noise_fitted_delta(cfg: TrainConfig, ds: Dataset, train_idx: list[int], norm: Normalisation) -> TrainConfig:
    """cfg with its ON/OFF threshold raised to cfg.delta_noise_z x the pad's step-change noise
    (`snn.encode.noise_delta_threshold`), measured on the training sessions normalised as the
    network sees them; unchanged when delta_noise_z is 0 or the encoder has no ON/OFF events."""
    if cfg.delta_noise_z <= 0 or not has_delta(cfg.encoder):
        return cfg
    pressure = [norm.apply(ds.items[i].raw)[:, PRESSURE] for i in train_idx]
    return replace(cfg, delta_threshold=noise_delta_threshold(pressure, z=cfg.delta_noise_z, floor=cfg.delta_threshold))


class StopRequest:
    """Set `requested` (the CLI's Ctrl-C handler does) to end training after the current batch:
    the best model of the epochs completed so far is written."""

    requested = False


class TrainingInterrupted(EtouchError):
    """Training was stopped before its first epoch completed: there is no model to save."""

    exit_code = 130


@dataclass
class Windows:
    x: np.ndarray  # (W, T, 192) float32 normalised features
    y: np.ndarray  # (W,) class ids
    session: np.ndarray  # (W,) index into the split's sessions
    present: np.ndarray  # (W, 2) bool: temperature, electrostatic present


def make_windows(ds: Dataset, indices: list[int], norm: Normalisation | None, steps: int, *, hop: int | None = None,
                 modalities: tuple[bool, bool] = (True, True)) -> Windows:
    """Windows of the sessions; normalised, or raw (float32) when norm is None. `modalities`:
    (temperature, electrostatic) the model uses; channels it was trained without stay silent."""
    xs, ys, ss, ps = [], [], [], []
    for k, i in enumerate(indices):
        it = ds.items[i]
        if norm is None:
            feats = it.raw.astype(np.float32)
        else:
            feats = norm.apply(it.raw, temperature=it.has_temperature and modalities[0],
                               electrostatic=it.has_electrostatic and modalities[1])
        w = windows_from_steps(feats, steps, hop_steps=hop)
        xs.append(w)
        ys += [ds.class_id(it.label)] * len(w)
        ss += [k] * len(w)
        ps += [(it.has_temperature, it.has_electrostatic)] * len(w)
    if not xs:
        return Windows(np.zeros((0, steps, N_FEATURES), np.float32), np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2), bool))
    return Windows(np.concatenate(xs), np.array(ys), np.array(ss), np.array(ps, bool).reshape(-1, 2))


def augment(raw: np.ndarray, present: np.ndarray, cfg: TrainConfig, rng: np.random.Generator, norm: Normalisation) -> np.ndarray:
    """Raw windows -> normalised with pressure gain jitter, noise and modality dropout."""
    raw = raw.copy()
    b = len(raw)
    gain = rng.uniform(1 - cfg.pressure_gain_jitter, 1 + cfg.pressure_gain_jitter, (b, 1, 1)).astype(np.float32)
    floor_kpa = np.float32(norm.pressure_floor_kpa)
    raw[:, :, PRESSURE] = (raw[:, :, PRESSURE] - floor_kpa) * gain + floor_kpa
    x = norm.apply(raw)
    floor = norm.present_floor
    x += rng.normal(0.0, cfg.noise_std, x.shape).astype(np.float32)
    np.clip(x[:, :, PRESSURE], 0.0, 1.0, out=x[:, :, PRESSURE])
    # A skin with neither extra modality (no draw when off, so older seeds give the same models).
    pressure_only = rng.random(b) < cfg.pressure_only_prob if cfg.pressure_only_prob > 0 else np.zeros(b, bool)
    for col, block in ((0, TEMPERATURE), (1, ELECTROSTATIC)):
        keep = present[:, col] & (rng.random(b) >= cfg.modality_dropout) & ~pressure_only
        x[:, :, block] = np.where(keep[:, None, None], np.clip(x[:, :, block], floor, 1.0), 0.0)
    return x


def pressure_only(w: Windows) -> Windows:
    """The same windows as a skin without temperature and electrostatic channels would give."""
    x = w.x.copy()
    x[:, :, TEMPERATURE] = 0.0
    x[:, :, ELECTROSTATIC] = 0.0
    return Windows(x, w.y, w.session, np.zeros_like(w.present))


def capture_like_validation(ds: Dataset, indices: list[int], norm: Normalisation, steps: int, *, seed: int,
                            step_s: float) -> Windows | None:
    """One window per validation session as a segmented raw capture shows it (`capture_windows`,
    the same crops every epoch), each its own session, with its class; None when no session has a touch."""
    x, kept = capture_windows([ds.items[i].raw for i in indices], steps, norm=norm, reference_kpa=norm.pressure_typical_peak_kpa,
                              rng=np.random.default_rng([seed, 0x7A1C]), step_s=step_s,
                              step_peaks_by_session=[ds.items[i].step_peaks_kpa for i in indices])
    if not len(kept):
        return None
    return Windows(x, ds.labels()[indices][kept], np.arange(len(kept)), np.zeros((len(kept), 2), bool))


def _mixed(score: tuple[float, float], other: tuple[float, float], weight: float) -> tuple[float, float]:
    """(accuracy, loss) with `weight` of another validation view's in it."""
    return (1 - weight) * score[0] + weight * other[0], (1 - weight) * score[1] + weight * other[1]


def _val_score(model: SNNModel, w: Windows, y: np.ndarray, cfg: TrainConfig) -> tuple[float, float]:
    """Session accuracy and log loss, the probabilities averaged over `val_encodings` codings."""
    probs = np.mean([session_predictions(model, w, len(y), seed=cfg.encoder_seed + k)
                     for k in range(max(1, cfg.val_encodings))], axis=0)
    acc = float((probs.argmax(1) == y).mean())
    loss = float(-np.log(np.maximum(probs[np.arange(len(y)), y], 1e-9)).mean())
    return acc, loss


def session_predictions(model: SNNModel, w: Windows, n_sessions: int, *, seed: int) -> np.ndarray:
    """Mean window probabilities per session (rate coding seeded) -> (n_sessions, classes)."""
    rng = np.random.default_rng(seed)
    return session_means(w.session, n_sessions, lambda x: model.infer(x, rng=rng).probabilities, w.x,
                         n_classes=len(model.class_names))


def session_means(session: np.ndarray, n_sessions: int, probabilities: Callable[[np.ndarray], np.ndarray],
                  x: np.ndarray, *, n_classes: int, batch: int = 256) -> np.ndarray:
    """The one session prediction: each session's windows' class probabilities averaged,
    (n_sessions, n_classes); `probabilities` maps a batch of windows (in order) to theirs.
    A session without windows gets zeros."""
    out = np.zeros((n_sessions, n_classes))
    for start in range(0, len(x), batch):
        np.add.at(out, session[start:start + batch], probabilities(x[start:start + batch]))
    return out / np.maximum(np.bincount(session, minlength=n_sessions)[:n_sessions], 1)[:, None]


def window_logits(model: SNNModel, w: Windows, *, seed: int) -> np.ndarray:
    """(W, classes) output spike counts of every window (rate coding seeded): what a decision is fitted on."""
    rng = np.random.default_rng(seed)
    counts = [model.infer(w.x[start:start + 256], rng=rng).output_counts for start in range(0, len(w.x), 256)]
    return np.concatenate(counts) if counts else np.zeros((0, len(model.class_names)), np.int32)


def fitted_decision(model: SNNModel, w: Windows, *, seed: int, unsure_wrong_share: float, data: str) -> SNNModel:
    """`model` with its decision fitted on windows it was not trained on (snn/decision.py's rule)."""
    decision, report = fit_decision(window_logits(model, w, seed=seed), w.y, unsure_wrong_share=unsure_wrong_share)
    return model.with_decision(decision, fit={**report, "data": data, "encoder_seed": seed})


def make_card(cfg: TrainConfig, norm: Normalisation, *, class_names: tuple[str, ...] = wk.EMOTIONS,
              modalities: dict[str, bool] | None = None, **extra: Any) -> dict[str, Any]:
    return {
        "model_id": "",
        "class_names": list(class_names),
        "label_map": label_map_of(class_names),
        "modalities": modalities or {"pressure": True, "temperature": True, "electrostatic": True,
                                     "absence_trained": cfg.modality_dropout > 0 or cfg.pressure_only_prob > 0},
        "architecture": {"inputs": n_inputs(cfg.encoder), "hidden": 128, "outputs": len(class_names), "neuron": "LIF", "beta": lif.BETA,
                         "threshold": lif.THRESHOLD, "reset": "zero", "surrogate": "atan",
                         "surrogate_alpha": lif.SURROGATE_ALPHA, "weight_quantum": f"2^-{lif.QUANT_BITS}"},
        "lif_semantics": lif.SEMANTICS,
        "inputs": {"0-143": "pressure 12x12 row-major: clip((p - floor) / scale, 0, 1) (knee 0; else log1p compression)",
                   "144-167": "temperature 24 pads: warming dT over the resting temperature, "
                              "floor + (1 - floor) * clip((dT - lo) / (hi - lo), 0, 1); 0 = absent",
                   "168-191": "electrostatic 24 electrodes: floor + (1 - floor) * clip((e - lo) / (hi - lo), 0, 1); 0 = absent",
                   **encoder_inputs(cfg.encoder)},
        "step_ns": cfg.step_ns,
        "sub_steps": cfg.sub_steps,
        "steps_per_window": cfg.steps_per_window,
        "window_s": cfg.step_ns * cfg.steps_per_window / 1e9,
        "preprocessing": "frames -> canonical skin (area resampling / strip interpolation) -> linear interpolation "
                         "onto step/sub_steps -> mean over each step (box filter) -> per-modality normalisation",
        "encoder": encoder_card(cfg.encoder, seed=cfg.encoder_seed, delta_threshold=cfg.delta_threshold),
        "normalisation": norm.to_json(),
        "modality_dropout": cfg.modality_dropout,
        "tool_version": __version__,
        **extra,
    }


def train(data_dir: Path | str, cfg: TrainConfig, *, out_dir: Path | str, init: Path | str | None = None,
          on_load: Callable[[int, int], None] | None = None,
          on_epoch: Callable[[dict[str, Any]], None] | None = None, command: str = "",
          val_subjects: tuple[str, ...] = (), test_subjects: tuple[str, ...] = (),
          on_split: Callable[[dict[str, list[str]], dict[str, int]], None] | None = None,
          stop: StopRequest | None = None, manifest: Path | None = None,
          every_class_trains: bool = True, overwrite: bool = False, calibrate: bool = False,
          unsure_wrong_share: float = 0.5, init_mode: str = "auto",
          normalisation: Normalisation | None = None, validate_on_train: bool = False,
          card_extra: dict[str, Any] | None = None) -> tuple[SNNModel, dict[str, Any]]:
    """Train on a dataset directory and write the model; returns (model, report). Named val/test
    subjects choose those parts; `manifest` names another manifest of the directory's files (a
    study's fold) instead of DATA_DIR/manifest.csv. A split leaving a class without a training
    session is refused (InvalidDataError naming the class) unless `every_class_trains` is False
    (a study's fold, whose scores count such a class as missed). A model already in OUT_DIR is
    refused before any work (OutputExistsError) unless `overwrite`. `calibrate`: the decision
    (snn/decision.py) is fitted on the validation windows and stored in the card; the reported
    scores are then the calibrated model's. `stop.requested` ends training after the current batch with the
    best model so far (report["interrupted_epoch"] names the epoch cut short).

    Few-shot adaptation (`learn.adapt`): `init_mode="readout"` keeps the init model's classes (the
    sessions are read in them) and its hidden layer, frozen, and fine-tunes its readout;
    `normalisation` is used as given instead of being fitted on the training part;
    `validate_on_train` lets a split without validation sessions select on the training ones;
    `card_extra` adds fields to the card written."""
    import torch
    import torch.nn.functional as F

    from etouch_tools.snn.network import SpikingNet

    check_model_output(out_dir, overwrite=overwrite)
    torch.set_num_threads(1)
    t_start = time.perf_counter()
    check_encoder(cfg.encoder)
    base = load_model(init) if init is not None else None
    if init_mode not in ("auto", "readout") or (init_mode == "readout" and base is None):
        raise InvalidDataError(f"init mode {init_mode!r}: 'auto', or 'readout' with an init model")
    readout_only = init_mode == "readout"
    if base is not None and base.step_ns != cfg.step_ns:
        cfg.step_ms, cfg.sub_steps, cfg.steps_per_window = base.step_ns / 1e6, base.sub_steps, base.steps_per_window
    if base is not None:  # fine-tuning keeps the model's inputs
        cfg.encoder = base.encoder_kind
        if has_delta(base.encoder_kind):
            cfg.delta_threshold = base.delta_threshold
    peak = base.normalisation.pressure_typical_peak_kpa if base is not None else 0.0
    ds = load_dataset(data_dir, step_ns=cfg.step_ns, sub_steps=cfg.sub_steps, uncalibrated_peak_kpa=peak, progress=on_load,
                      manifest=manifest, class_names=tuple(base.class_names) if readout_only and base is not None else None)
    # other classes than the model's: transfer (its hidden layer kept, frozen; a new readout trained)
    transfer = base is not None and tuple(base.class_names) != tuple(ds.class_names)
    split = assign_splits(ds, mode=cfg.split, seed=cfg.seed)
    if val_subjects or test_subjects:
        split = assign_splits(ds, mode="subject", seed=cfg.seed, val_subjects=val_subjects, test_subjects=test_subjects)
    if validate_on_train and not split["val"]:
        split = {**split, "val": list(split["train"])}  # no labelled session to spare: select on the training ones
    if not split["train"] or not split["val"]:
        raise InvalidDataError(f"{data_dir}: the split leaves no training or no validation sessions")
    if every_class_trains:
        check_every_class_trains(ds, split, mode="subject" if val_subjects or test_subjects else cfg.split)
    fitted_to_s = None  # the median training session the window was fitted to
    if base is None:  # fine-tuning keeps the model's window
        lengths = [len(ds.items[i].raw) for i in split["train"]]
        fitted = fitted_window(cfg, lengths)
        if fitted != cfg:
            fitted_to_s = round(float(np.median(lengths)) * cfg.step_ms / 1000, 3)
            other = load_dataset(data_dir, step_ns=fitted.step_ns, sub_steps=fitted.sub_steps, progress=on_load,
                                 manifest=manifest)
            remap = index_map(ds, other)
            ds, cfg, split = other, fitted, {part: [int(remap[i]) for i in idx] for part, idx in split.items()}
    subjects = {s: sorted({ds.items[i].subject for i in split[s]}) for s in SPLIT_NAMES}
    if on_split:
        on_split(subjects, {s: len(split[s]) for s in SPLIT_NAMES})
    norm = normalisation or Normalisation.fit([ds.items[i].raw for i in split["train"]], knee_kpa=cfg.pressure_knee_kpa,
                                              scale_quantile=cfg.pressure_scale_quantile)
    raw_ds = ds  # the sessions as read (the summary baseline's)
    person_fits: dict[str, Normalisation] = {}  # each group's own fit (norm_per)
    if cfg.norm_per and normalisation is None:  # each group (person) normalised with its own fit, labels unused
        ds, person_fits = person_norm.per_group(ds, range(len(ds.items)), cfg.norm_per, norm,
                                                scale_quantile=cfg.pressure_scale_quantile, typical=cfg.norm_per_typical)
    enc_cfg = noise_fitted_delta(cfg, ds, split["train"], norm) if base is None else cfg  # fine-tuning keeps the model's
    T = cfg.steps_per_window
    tr = make_windows(ds, split["train"], None, T, hop=max(1, T // 2))
    mods = trained_modalities(ds, split["train"], cfg)
    if readout_only and base is not None and base.card.get("modalities"):  # the hidden layer's inputs stay the model's
        mods = dict(base.card["modalities"])
    used = (mods.get("temperature", True), mods.get("electrostatic", True))
    va = make_windows(ds, split["val"], norm, T, modalities=used)
    te = make_windows(ds, split["test"], norm, T, modalities=used)

    splicer = Splicer(ds, split["train"], T)
    cropper = TouchCropper([ds.items[i].raw for i in split["train"]], T, floor_kpa=norm.pressure_floor_kpa,
                           step_s=cfg.step_ns / 1e9, step_peaks_by_session=[ds.items[i].step_peaks_kpa for i in split["train"]])
    w_po = cfg.val_pressure_only_weight
    va_po = pressure_only(va)
    w_cl = cfg.val_capture_like_weight
    va_cl = capture_like_validation(ds, split["val"], norm, T, seed=cfg.seed, step_s=cfg.step_ns / 1e9) if w_cl > 0 else None
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x7EA1]))
    net = SpikingNet(n_in=n_inputs(cfg.encoder), n_out=len(ds.class_names))
    class_weight = _class_weight(tr.y, len(ds.class_names)) if cfg.class_weighted else None
    if transfer and base is not None:  # transfer implies a base model
        _keep_hidden_layer(net, base, init)
    elif base is not None:
        net.load_arrays(base.arrays)
        if readout_only:
            net.fc1.requires_grad_(False)
    trainable = [p for p in net.parameters() if p.requires_grad]
    opt = (torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay) if cfg.weight_decay > 0
           else torch.optim.Adam(trainable, lr=cfg.lr))
    card_base = make_card(enc_cfg, norm, class_names=ds.class_names, modalities=mods)
    if enc_cfg.delta_threshold != cfg.delta_threshold:
        card_base["encoder"]["delta_threshold_fit"] = {
            "z": cfg.delta_noise_z, "floor": cfg.delta_threshold,
            "rule": "max(floor, z x 1.4826 x median |x[t] - x[t-1]|) over the training sessions' normalised taxels"}
    best: dict[str, Any] = {"score": (-1.0, -np.inf), "arrays": net.arrays(), "epoch": 0, "val_acc": None}
    history: list[dict[str, Any]] = []
    epoch_s = []
    stale = 0
    interrupted = None
    for epoch in range(1, cfg.epochs + 1):
        t0 = time.perf_counter()
        net.train()
        order = rng.permutation(len(tr.x))
        loss_sum = correct = 0.0
        for start in range(0, len(order), cfg.batch_size):
            if stop is not None and stop.requested:
                break
            idx = order[start:start + cfg.batch_size]
            raw, present = tr.x[idx].copy(), tr.present[idx].copy()
            for k in np.flatnonzero(rng.random(len(idx)) < cfg.splice_prob):
                raw[k], present[k] = splicer.window(int(tr.y[idx[k]]), rng)
            capture_like(raw, tr.session[idx], rng, cropper=cropper, crop_prob=cfg.touch_crop_prob,
                         uncalibrated_prob=cfg.uncalibrated_prob, reference_kpa=norm.pressure_typical_peak_kpa,
                         spread=cfg.capture_spread)
            if cfg.warmth_prob > 0:
                raw = residual_warmth(raw, rng, prob=cfg.warmth_prob, max_c=cfg.warmth_max_c, step_s=cfg.step_ns / 1e9,
                                      cool_tau_s=cfg.warmth_cool_tau_s)
            if cfg.flip_prob > 0 or cfg.max_shift_taxels > 0 or cfg.zoom_prob > 0:
                raw = spatial(raw, rng, flip_prob=cfg.flip_prob, max_shift=cfg.max_shift_taxels,
                              fill_kpa=norm.pressure_floor_kpa, zoom_prob=cfg.zoom_prob)
            if cfg.rate_jitter > 0 or cfg.warp_scale > 0 or cfg.warp_rotate_deg > 0 or cfg.taxel_gain_jitter > 0:
                raw = across_people(raw, rng, rate_jitter=cfg.rate_jitter, warp_scale=cfg.warp_scale,
                                    warp_rotate_deg=cfg.warp_rotate_deg, taxel_gain_jitter=cfg.taxel_gain_jitter,
                                    fill_kpa=norm.pressure_floor_kpa)
            xb = augment(raw, present, cfg, rng, norm)
            spikes = encode(xb, rng, kind=cfg.encoder, delta_threshold=enc_cfg.delta_threshold)
            counts, _ = net(torch.from_numpy(np.ascontiguousarray(spikes.transpose(1, 0, 2), dtype=np.float32)))
            target = torch.from_numpy(tr.y[idx])
            loss = F.cross_entropy(counts, target, weight=class_weight, label_smoothing=cfg.label_smoothing)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(idx)
            correct += float((counts.argmax(1) == target).sum())
        if stop is not None and stop.requested:
            interrupted = epoch  # cut short: the best of the completed epochs is kept
            break
        epoch_s.append(time.perf_counter() - t0)
        arrays = net.arrays()
        model = SNNModel(arrays, card_base)
        y_val = ds.labels()[split["val"]]
        val_acc, val_loss = _val_score(model, va, y_val, cfg)
        row = {"epoch": epoch, "loss": loss_sum / len(order), "train_acc": correct / len(order),
               "val_acc": val_acc, "val_loss": val_loss, "seconds": epoch_s[-1]}
        if w_po > 0:
            po_acc, po_loss = _val_score(model, va_po, y_val, cfg)
            row.update(val_acc_full=val_acc, val_acc_pressure_only=po_acc)
            val_acc, val_loss = _mixed((val_acc, val_loss), (po_acc, po_loss), w_po)
            row.update(val_acc=val_acc, val_loss=val_loss)
        if va_cl is not None:
            cl_acc, cl_loss = _val_score(model, va_cl, va_cl.y, cfg)
            row.update(val_acc_mixed=val_acc, val_acc_capture_like=cl_acc)
            val_acc, val_loss = _mixed((val_acc, val_loss), (cl_acc, cl_loss), w_cl)
            row.update(val_acc=val_acc, val_loss=val_loss)
        history.append(row)
        if (val_acc, -val_loss) > best["score"]:
            best = {"score": (val_acc, -val_loss), "arrays": arrays, "epoch": epoch, "val_acc": val_acc}
            stale = 0
        else:
            stale += 1
        row.update(best_epoch=best["epoch"], best_val_acc=best["val_acc"])
        if on_epoch:
            on_epoch(row)
        if stale >= cfg.patience:
            break

    if interrupted is not None and not history:
        raise TrainingInterrupted(f"{data_dir}: interrupted in the first epoch: nothing saved")
    model = SNNModel(best["arrays"], card_base)
    if calibrate:
        model = fitted_decision(model, va, seed=cfg.encoder_seed, unsure_wrong_share=unsure_wrong_share,
                                data=f"validation split ({len(split['val'])} sessions)")
    evaluation: dict[str, dict[str, Any] | None] = {}
    for name, part, w in (("val", "val", va), ("test", "test", te), ("test_pressure_only", "test", pressure_only(te))):
        if len(split[part]):
            probs = session_predictions(model, w, len(split[part]), seed=cfg.encoder_seed)
            evaluation[name] = metrics.scores(ds.labels()[split[part]], probs.argmax(1), ds.class_names)
    evaluation["baseline_test"] = (baseline_scores(raw_ds, split["train"], split["test"], cfg.step_ns / 1e9)
                                   if split["test"] else None)
    card = dict(card_base)
    if calibrate:
        card["decision"] = model.card["decision"]
    card["training"] = {
        "config": asdict(cfg), "optimizer": "AdamW" if cfg.weight_decay > 0 else "Adam", "loss": "cross-entropy on output spike counts"
        + (", classes weighted alike over the training windows" if cfg.class_weighted else ""),
        "epochs_run": len(history), "best_epoch": best["epoch"], "best_val_acc": best["val_acc"], "history": history,
        "interrupted_epoch": interrupted, "window_fitted_to_median_s": fitted_to_s,
        "selected_on": "train" if split["val"] == split["train"] else "val",
        "seconds": round(time.perf_counter() - t_start, 2),
        "median_epoch_s": float(np.median(epoch_s)), "init_model": None if base is None else base.model_id,
        "init_mode": None if base is None else ("transfer: hidden layer kept, new readout" if transfer
                                                else "readout: hidden layer kept, readout fine-tuned" if readout_only
                                                else "fine-tune"),
        "command": command,
    }
    card["data"] = {
        "dir": Path(data_dir).name, "manifest_sha256": ds.manifest_sha256, "sessions": len(ds.items),
        "skipped": len(ds.skipped), "split_mode": cfg.split,
        "split_counts": {s: len(split[s]) for s in SPLIT_NAMES},
        "split_subjects": subjects,
        "train_windows": int(len(tr.x)),
    }
    card["data"]["dataset"] = _dataset_info(Path(data_dir))
    if person_fits:
        card["person_normalisation"] = {
            "column": cfg.norm_per, "fits": {g: n.to_json() for g, n in person_fits.items()},
            "note": "trained with each group's sessions normalised by its own fit (labels unused; held-out groups "
                    "fitted on their own touch); `normalisation` is the training part's pooled fit, used as it is "
                    "unless refitted for a new person (adapt MODEL DATA --mode norm)"}
    card["metrics"] = {k: _brief(v) for k, v in evaluation.items() if v}
    card.update(card_extra or {})
    saved = save_model(out_dir, best["arrays"], card)
    return saved, {"evaluation": evaluation, "history": history, "split": split, "skipped": ds.skipped,
                   "label_notes": list(ds.notes),
                   "interrupted_epoch": interrupted, "subjects": subjects}


def check_model_output(out_dir: Path | str, *, overwrite: bool) -> None:
    """OUT_DIR may receive a model: it holds none (an empty or new folder), or `overwrite`."""
    from etouch_tools.snn.model import CARD_FILE, WEIGHTS_FILE
    from etouch_tools.session.atomic import check_new_output

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidDataError(f"{out_dir}: is a file, not a model directory")
    for name in (CARD_FILE, WEIGHTS_FILE):
        if (out_dir / name).exists():
            check_new_output(out_dir / name, overwrite=overwrite,
                             hint="a model is there; pass --overwrite to replace it (or choose another --out)")


def _keep_hidden_layer(net: Any, base: SNNModel, init: Path | str | None) -> None:
    """Transfer to other classes: the model's input->hidden weights, frozen; the readout starts fresh."""
    import torch

    weight, bias = (np.asarray(base.arrays[k], np.float32) for k in ("fc1.weight", "fc1.bias"))
    if tuple(weight.shape) != tuple(net.fc1.weight.shape):
        raise ModelError(f"{init}: its hidden layer is {weight.shape[1]} -> {weight.shape[0]}; this training needs "
                         f"{net.fc1.weight.shape[1]} -> {net.fc1.weight.shape[0]}")
    with torch.no_grad():
        net.fc1.weight.copy_(torch.from_numpy(weight))
        net.fc1.bias.copy_(torch.from_numpy(bias))
    net.fc1.requires_grad_(False)


def check_every_class_trains(ds: Dataset, split: dict[str, list[int]], *, mode: str) -> None:
    """A model cannot learn a class it never sees: refuse a split whose training part lacks one
    (as `--split subject` did when one class's every segment came from the held-out people)."""
    labels = ds.labels()
    trained = set(labels[split["train"]].tolist())
    for c, name in enumerate(ds.class_names):
        if c in trained or not (labels == c).any():  # a class the dataset has no session of is not the split's doing
            continue
        where = {part: int((labels[idx] == c).sum()) for part, idx in split.items() if len(idx)}
        held = ", ".join(f"{n} in {part}" for part, n in where.items() if n)
        raise InvalidDataError(
            f"{ds.root}: class {name!r} has no training session under --split {mode} ({held}); label more "
            "sessions of it (from more subjects), choose another --split, or leave the class out")


def _class_weight(y: np.ndarray, n_classes: int) -> Any:
    """Cross-entropy weights n / (classes * count) over training windows: each class weighs alike."""
    import torch

    counts = np.bincount(y, minlength=n_classes).astype(np.float32)
    return torch.from_numpy(len(y) / (n_classes * np.maximum(counts, 1.0)))


def baseline_scores(ds: Dataset, train_idx: list[int], eval_idx: list[int], step_s: float) -> dict[str, Any]:
    """The summary-feature baseline (`metrics.baseline_predict`) fitted on train_idx, scored on eval_idx."""
    def feats(idx: list[int]) -> np.ndarray:
        return touch_features.feature_matrix([ds.items[i].raw for i in idx], step_s=step_s)

    labels = ds.labels()
    pred = metrics.baseline_predict(feats(train_idx), labels[train_idx], feats(eval_idx), n_classes=len(ds.class_names))
    return metrics.scores(labels[eval_idx], pred, ds.class_names)


def _dataset_info(data_dir: Path) -> dict[str, Any] | None:
    """What made the data (synth's dataset.json), so the card says how to regenerate it."""
    from etouch_tools import jsonio
    from etouch_tools.errors import EtouchError

    try:
        info = jsonio.load_file(data_dir / "dataset.json", what="dataset description")
    except EtouchError:
        return None
    keys = ("generator", "generator_version", "seed", "per_class", "sessions", "duration_s", "sample_rate_hz", "skin_model")
    return {k: info[k] for k in keys if k in info} if isinstance(info, dict) else None


def _brief(s: dict[str, Any]) -> dict[str, Any]:
    return {"accuracy": s["accuracy"], "balanced_accuracy": s["balanced_accuracy"], "macro_f1": s["macro_f1"],
            "per_class_f1": {k: v["f1"] for k, v in s["per_class"].items()}, "confusion": s["confusion"], "n": s["n"]}


def trained_modalities(ds: Dataset, train_idx: list[int], cfg: TrainConfig) -> dict[str, bool]:
    """What the model learns from: a modality no training session has, or that training always
    silences, is one the model was trained without (classify then keeps it silent)."""
    always_silenced = cfg.pressure_only_prob >= 1.0 or cfg.modality_dropout >= 1.0
    items = [ds.items[i] for i in train_idx]
    return {
        "pressure": True,
        "temperature": any(it.has_temperature for it in items) and not always_silenced,
        "electrostatic": any(it.has_electrostatic for it in items) and not always_silenced,
        "absence_trained": cfg.modality_dropout > 0 or cfg.pressure_only_prob > 0
        or any(not (it.has_temperature and it.has_electrostatic) for it in items),
    }


def check_compatible(model: SNNModel) -> None:
    if model.class_names != wk.EMOTIONS:
        raise ModelError(f"{model.path}: classes {model.class_names} differ from {wk.EMOTIONS}")
