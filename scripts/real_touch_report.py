#!/usr/bin/env python
"""Regenerate the README section "How well does it work on real touch?" (section `realtouch`).

Every number in that section comes from this script, measured on the development set
(../shared/data/real-dev/mdethmers, not part of the repository):

1. the dataset is imported with `etouch_tools.ingest` (the `import` command's library);
2. the shipped model classifies every capture zero-shot (the classify path: the model's
   preprocessor, windows, rate-coded SNN inference, the capture's windows averaged);
3. the pipeline is trained on real data with whole recording dates held out
   (leave-one-date-out: train on the other dates, score the held-out one);
4. beside each: chance (balanced accuracy 0.25) and a summary-feature baseline scored the same
   way (zero-shot: fitted on synthetic sessions; grouped: fitted on the other dates).

    python scripts/real_touch_report.py                 # measure, rewrite the README section
    python scripts/real_touch_report.py --print-only    # measure, print the section

Runs on CPU with one torch thread; every random choice takes --seed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from etouch_tools import wellknown as wk  # noqa: E402
from etouch_tools.ingest import ImportOptions, import_dataset, read_manifest  # noqa: E402
from etouch_tools.session.model import FrameBlock, SkinLayout  # noqa: E402
from etouch_tools.session.reader import SessionReader  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "real-dev" / "mdethmers"
SECTION = "realtouch"
CHANCE = 1.0 / len(wk.EMOTIONS)
CI_PERCENT = 95.0
SYNTHETIC_DURATION_S = 5.0


# -- data ----------------------------------------------------------------------------------------


@dataclass
class Session:
    """One imported capture: its frames, layout and manifest row."""

    file: str
    label: str
    subject: str
    gesture: str
    layout: SkinLayout
    block: FrameBlock
    path: Path

    @property
    def y(self) -> int:
        return wk.EMOTIONS.index(self.label)


def load_sessions(imported: Path) -> list[Session]:
    _, rows = read_manifest(imported / "manifest.csv")
    sessions = []
    for row in rows:
        with SessionReader(imported / row["file"]) as reader:
            sessions.append(Session(row["file"], row["label"], row["subject"], row.get("gesture", row["source_label"]),
                                    reader.layout(), reader.read_frames(), imported / row["file"]))
    return sessions


def raw_step_features(model, layout: SkinLayout, block: FrameBlock) -> np.ndarray:
    """Resampled onto the canonical skin and the model's steps, before normalisation (kPa)."""
    from etouch_tools.snn import Preprocessor

    prep = Preprocessor(layout, model.step_ns, model.sub_steps, None)
    feats, _ = prep.raw_features(block)
    tail, _ = prep.flush()
    return np.concatenate([feats, tail]) if len(tail) else feats


def step_features(model, layout: SkinLayout, block: FrameBlock) -> np.ndarray:
    """The model's input for one recording: (n_steps, 192) in [0, 1], the last partial step included."""
    prep = model.preprocessor(layout)
    feats, _ = prep.features(block)
    tail, _ = prep.flush()
    return np.concatenate([feats, tail]) if len(tail) else feats


# -- metrics -------------------------------------------------------------------------------------


def confusion(y_true: np.ndarray, y_pred: np.ndarray, n: int = len(wk.EMOTIONS)) -> np.ndarray:
    m = np.zeros((n, n), np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean recall over the classes present in y_true."""
    m = confusion(y_true, y_pred)
    support = m.sum(axis=1)
    present = support > 0
    return float(np.mean(np.diag(m)[present] / support[present]))


def bootstrap_interval(y_true: np.ndarray, y_pred: np.ndarray, *, seed: int, draws: int = 2000) -> tuple[float, float]:
    """CI_PERCENT interval of the balanced accuracy over captures resampled with replacement."""
    rng = np.random.default_rng(seed)
    n = len(y_true)
    values = [balanced_accuracy(y_true[idx], y_pred[idx]) for idx in rng.integers(0, n, size=(draws, n))]
    tail = (1.0 - CI_PERCENT / 100.0) / 2.0
    lo, hi = np.quantile(values, [tail, 1.0 - tail])
    return float(lo), float(hi)


# -- the summary-feature baseline ----------------------------------------------------------------

SUMMARY_NAMES = (
    "duration", "mean load", "peak load", "load std", "mean contact area", "peak contact area",
    "peak taxel", "mean |d load/dt|", "peak |d load/dt|", "centroid speed", "load peaks per second",
    "time in contact",
)


RAW_CONTACT_KPA = 5.0  # a taxel is touched above this (raw features, kPa after the full-scale gain)
NORMALISED_CONTACT = 0.05  # the same on the model's normalised input (0-1)


def summary_features(steps: np.ndarray, step_s: float, *, contact: float = NORMALISED_CONTACT) -> np.ndarray:
    """12 hand-made numbers of a recording, from the pressure part of its step features."""
    p = steps[:, : wk.CANONICAL_ROWS * wk.CANONICAL_COLS].astype(np.float64)
    n = len(p)
    load = p.sum(axis=1)
    area = (p > contact).mean(axis=1)
    d_load = np.abs(np.diff(load)) / step_s if n > 1 else np.zeros(1)
    grid = p.reshape(n, wk.CANONICAL_ROWS, wk.CANONICAL_COLS)
    rr, cc = np.meshgrid(np.arange(wk.CANONICAL_ROWS), np.arange(wk.CANONICAL_COLS), indexing="ij")
    w = np.maximum(load, 1e-9)
    centroid = np.stack([(grid * rr).sum(axis=(1, 2)) / w, (grid * cc).sum(axis=(1, 2)) / w], axis=1)
    touching = load > 0.1 * max(load.max(), 1e-9)
    moves = np.linalg.norm(np.diff(centroid, axis=0), axis=1)
    both = touching[1:] & touching[:-1]
    speed = float(moves[both].mean() / step_s) if both.any() else 0.0
    half = load > 0.5 * max(load.max(), 1e-9)
    peaks = int(np.sum(half[1:] & ~half[:-1]) + half[0])
    duration = n * step_s
    return np.array([
        duration, load.mean(), load.max(), load.std(), area.mean(), area.max(), p.max(),
        d_load.mean(), d_load.max(), speed, peaks / duration, touching.mean(),
    ])


class LogisticBaseline:
    """Multinomial logistic regression on standardised features, classes weighted to balance.

    Fixed settings (L2 1e-2, 2000 full-batch gradient steps): nothing is tuned on the scored data."""

    def __init__(self, *, l2: float = 1e-2, steps: int = 2000, lr: float = 0.5) -> None:
        self.l2, self.steps, self.lr = l2, steps, lr

    def fit(self, x: np.ndarray, y: np.ndarray) -> LogisticBaseline:
        x = np.log1p(np.maximum(x, 0.0))  # heavy-tailed loads: log scale before standardising
        self.mean, std = x.mean(axis=0), x.std(axis=0)
        # A feature constant in training (synthetic sessions all last 5 s) carries nothing: its
        # weight stays 0, and a unit scale keeps unseen values from blowing up.
        self.std = np.where(std > 1e-6, std, 1.0)
        z = np.c_[(x - self.mean) / self.std, np.ones(len(x))]
        k = len(wk.EMOTIONS)
        counts = np.bincount(y, minlength=k).astype(np.float64)
        sample_w = (len(y) / (k * np.maximum(counts, 1)))[y]
        onehot = np.eye(k)[y]
        self.w = np.zeros((z.shape[1], k))
        for _ in range(self.steps):
            prob = _softmax(z @ self.w)
            grad = z.T @ ((prob - onehot) * sample_w[:, None]) / len(y) + self.l2 * np.r_[self.w[:-1], np.zeros((1, k))]
            self.w -= self.lr * grad
        return self

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        x = np.log1p(np.maximum(x, 0.0))
        z = np.c_[(x - self.mean) / self.std, np.ones(len(x))]
        return _softmax(z @ self.w)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.argmax(self.predict_proba(x), axis=1)


def _softmax(a: np.ndarray) -> np.ndarray:
    e = np.exp(a - a.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


# -- README --------------------------------------------------------------------------------------


def replace_section(readme: Path, name: str, body: str) -> None:
    text = readme.read_text(encoding="utf-8")
    start, end = f"<!-- section: {name} -->", f"<!-- /section: {name} -->"
    if start not in text or end not in text:
        raise SystemExit(f"{readme}: no section markers for {name!r}")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{start}\n{body.strip()}\n{end}{tail}", encoding="utf-8")


# -- the measurements ----------------------------------------------------------------------------


def classify_predictions(model, sessions: list[Session], out_dir: Path, *, seed: int) -> np.ndarray:
    """Each capture through `classify` (the user's path: NAME.etouch.mcap with emotion estimates
    every quarter window); the prediction is the class of the mean estimated probabilities."""
    from etouch_tools.classify.core import ClassifyOptions, classify_file

    out_dir.mkdir(parents=True, exist_ok=True)
    preds = []
    for s in sessions:
        dst = out_dir / (s.path.stem + ".etouch.mcap")
        classify_file(s.path, dst, model, ClassifyOptions(seed=seed))
        with SessionReader(dst) as reader:
            probs = [np.asarray(msg.probabilities, np.float64) for _, msg in reader.decoded(wk.TOPIC_EMOTION)]
        dst.unlink()
        if not probs:
            raise SystemExit(f"{s.path}: classify wrote no emotion estimate")
        preds.append(int(np.argmax(np.mean(probs, axis=0))))
    return np.array(preds)


def window_summaries(model, steps: np.ndarray) -> np.ndarray:
    """Summary features of each of a recording's model windows (short ones padded as the model does)."""
    from etouch_tools.snn import windows_from_steps

    windows = windows_from_steps(steps, model.steps_per_window)
    return np.array([summary_features(w, model.step_ns / 1e9) for w in windows])


def synthetic_reference(model, *, per_class: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Window summaries of synthetic sessions (canonical skin, 5 s each) through the model's
    preprocessing: the zero-shot baseline is fitted on the kind of data the shipped model saw,
    one row per model window."""
    from etouch_tools.synth import Subject, synthesize_session

    layout = SkinLayout.canonical()
    xs, ys = [], []
    for c, name in enumerate(wk.EMOTIONS):
        for j in range(per_class):
            session_seed = int(np.random.SeedSequence([seed, c, j]).generate_state(1)[0])
            block, _ = synthesize_session([(name, SYNTHETIC_DURATION_S)], seed=session_seed, subject=Subject.from_seed(session_seed))
            rows = window_summaries(model, step_features(model, layout, block))
            xs.append(rows)
            ys += [c] * len(rows)
    return np.concatenate(xs), np.array(ys)


def windowed_baseline_predictions(model, baseline: LogisticBaseline, sessions: list[Session]) -> np.ndarray:
    """Like the model: class probabilities per window, averaged over the capture."""
    return np.array([int(np.argmax(baseline.predict_proba(window_summaries(model, step_features(model, s.layout, s.block)))
                                   .mean(axis=0))) for s in sessions])


def model_predict(model, layout: SkinLayout, block: FrameBlock, *, rng: np.random.Generator) -> int:
    """The model's own path (preprocessing, windows with short recordings padded, inference),
    class of the mean window probabilities."""
    from etouch_tools.snn import windows_from_steps

    windows = windows_from_steps(step_features(model, layout, block), model.steps_per_window)
    return int(np.argmax(model.infer(windows, rng=rng).probabilities.mean(axis=0)))


ONSET_LOAD_SHARE = 0.1  # a touch has begun when the load above rest first exceeds this share of its peak


def load_above_rest(block: FrameBlock) -> np.ndarray:
    """(n,) total pressure above the resting taxel (the recording's median value), per frame."""
    p = block.pressure_kpa.reshape(len(block), -1)
    return np.clip(p - np.median(p), 0, None).sum(axis=1)


def first_frame_load_share(block: FrameBlock) -> float:
    """How far into the touch a capture starts: its first frame's load over its peak load."""
    load = load_above_rest(block)
    return float(load[0] / load.max()) if load.max() > 0 else 0.0


def span_from_onset(block: FrameBlock, span_s: float) -> FrameBlock:
    """The `span_s` seconds from the touch's onset: a capture segmented around one touch."""
    load = load_above_rest(block)
    onset = int(np.flatnonzero(load > ONSET_LOAD_SHARE * load.max())[0]) if load.max() > 0 else 0
    t = block.log_time_ns
    keep = np.flatnonzero((t >= t[onset]) & (t < t[onset] + int(span_s * 1e9)))
    return block[int(keep[0]):int(keep[-1]) + 1]


@dataclass
class ForeignSkin:
    """The development set's kind of skin, simulated over the canonical patch."""

    generate: SkinLayout  # what the simulator draws on (kPa, the simulator's rate)
    recorded: SkinLayout  # what the recording says: the rate after decimation, raw units
    decimate: int

    @classmethod
    def like(cls, grid: tuple[int, int], rate_hz: float) -> ForeignSkin:
        rows, cols = grid
        canonical = SkinLayout.canonical()
        side_mm = canonical.rows * canonical.taxel_pitch_mm  # the same patch of skin, sampled differently
        yy, xx = np.mgrid[0:rows, 0:cols]
        layout = SkinLayout(rows=rows, cols=cols, sample_rate_hz=canonical.sample_rate_hz, sensor_model="sim-foreign",
                            taxel_pitch_mm=side_mm / max(rows, cols),
                            taxel_x_mm=tuple(((xx.ravel() + 0.5) * side_mm / cols).tolist()),
                            taxel_y_mm=tuple(((yy.ravel() + 0.5) * side_mm / rows).tolist()),
                            temperature_names=(), electrostatic_names=())
        decimate = max(1, int(round(canonical.sample_rate_hz / rate_hz)))
        recorded = SkinLayout(**{**layout.__dict__, "sample_rate_hz": canonical.sample_rate_hz / decimate,
                                 "pressure_unit": "raw", "pressure_full_scale": 0.0})
        return cls(layout, recorded, decimate)

    def capture(self, label: str, *, seed: int, span_s: float) -> FrameBlock:
        from etouch_tools.synth import Subject, SkinSimulator

        sim = SkinSimulator(seed=seed, subject=Subject.from_seed(seed), layout=self.generate)
        block, _ = sim.generate(label, duration_s=SYNTHETIC_DURATION_S)
        return span_from_onset(block[:: self.decimate], span_s)


def gap_analysis(model, *, per_class: int, seed: int, grid: tuple[int, int], rate_hz: float, cut_s: float,
                 first_share: float) -> list[dict]:
    """Where synthetic touch stops being recognised: the shipped model on fresh synthetic sessions,
    changed step by step towards the development set (cumulative)."""
    from etouch_tools.synth import Subject, SkinSimulator

    rows, cols = grid
    canonical = SkinLayout.canonical()
    foreign = ForeignSkin.like(grid, rate_hz)
    pressure_only = SkinLayout(**{**canonical.__dict__, "temperature_names": (), "electrostatic_names": ()})
    decimate = foreign.decimate
    steps = [
        ("as trained: canonical 12 x 12 skin, all modalities, "
         f"{canonical.sample_rate_hz:g} Hz, {SYNTHETIC_DURATION_S:g} s", canonical, {}),
        ("pressure only (no temperature, no electrostatic channels)", pressure_only, {}),
        (f"+ a {rows} x {cols} grid over the same patch, resampled", foreign.generate, {}),
        (f"+ {canonical.sample_rate_hz / decimate:g} Hz (every {decimate}th frame)", foreign.generate, {"decimate": decimate}),
        ("+ raw units, normalised per recording", foreign.generate, {"decimate": decimate, "raw": True}),
        (f"+ only the {cut_s:.2f} s from the touch's onset (a capture of the development captures' median "
         f"length that, like them, starts in the touch: their first frame holds a median {100 * first_share:.0f} % "
         "of their peak load)", foreign.generate, {"decimate": decimate, "raw": True, "cut_s": cut_s}),
    ]
    out = []
    for name, layout, change in steps:
        y, pred = [], []
        rng = np.random.default_rng([seed, 0x6A9])
        for c, label in enumerate(wk.EMOTIONS):
            for j in range(per_class):
                session_seed = int(np.random.SeedSequence([seed, 0x6A9, c, j]).generate_state(1)[0])
                sim = SkinSimulator(seed=session_seed, subject=Subject.from_seed(session_seed), layout=layout)
                block, _ = sim.generate(label, duration_s=SYNTHETIC_DURATION_S)
                used = layout
                if change.get("decimate", 1) > 1:
                    block = block[:: change["decimate"]]
                    used = SkinLayout(**{**used.__dict__, "sample_rate_hz": canonical.sample_rate_hz / change["decimate"]})
                if change.get("raw"):
                    used = foreign.recorded
                if "cut_s" in change:
                    block = span_from_onset(block, change["cut_s"])
                y.append(c)
                pred.append(model_predict(model, used, block, rng=rng))
        out.append(scored(name, np.array(y), np.array(pred), seed=seed))
    return out


def generator_check(model, real: list[Session], *, per_class: int, seed: int, grid: tuple[int, int], rate_hz: float,
                    cut_s: float) -> list[dict]:
    """Is the gap the model's or the synthetic touch's? A summary-feature baseline fitted on
    synthetic captures made like the development set's (the gap analysis's last row, other seeds),
    scored on fresh synthetic captures and on the development captures; both through the model's
    input (resampled, normalised per recording, windows padded as the model's are)."""
    foreign = ForeignSkin.like(grid, rate_hz)

    def captures(branch: int) -> tuple[list[FrameBlock], np.ndarray]:
        blocks, y = [], []
        for c, label in enumerate(wk.EMOTIONS):
            for j in range(per_class):
                session_seed = int(np.random.SeedSequence([seed, branch, c, j]).generate_state(1)[0])
                blocks.append(foreign.capture(label, seed=session_seed, span_s=cut_s))
                y.append(c)
        return blocks, np.array(y)

    def summaries(layout: SkinLayout, block: FrameBlock) -> np.ndarray:
        return window_summaries(model, step_features(model, layout, block))

    fit_blocks, fit_y = captures(0xF17)
    rows = [summaries(foreign.recorded, b) for b in fit_blocks]
    baseline = LogisticBaseline().fit(np.concatenate(rows), np.repeat(fit_y, [len(r) for r in rows]))

    def predict(layout: SkinLayout, block: FrameBlock) -> int:
        return int(np.argmax(baseline.predict_proba(summaries(layout, block)).mean(axis=0)))

    test_blocks, test_y = captures(0x7E57)
    y_real = np.array([s.y for s in real])
    return [scored("on fresh synthetic captures", test_y,
                   np.array([predict(foreign.recorded, b) for b in test_blocks]), seed=seed),
            scored("on the development captures (zero-shot)", y_real,
                   np.array([predict(s.layout, s.block) for s in real]), seed=seed)]


def grouped_folds(subjects: list[str]) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Leave one subject (here: recording date) out: (held-out subject, train idx, test idx)."""
    subj = np.array(subjects)
    return [(g, np.flatnonzero(subj != g), np.flatnonzero(subj == g)) for g in sorted(set(subjects))]


def fold_manifest(fold_dir: Path, sessions: list[Session], train_idx: np.ndarray, test_idx: np.ndarray, *,
                  seed: int, val_fraction: float = 0.15) -> None:
    """A dataset directory for one fold: the held-out date is `test`; of the other dates a
    stratified `val_fraction` (for early stopping) is `val`, the rest `train`."""
    from etouch_tools.ingest import write_manifest

    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF01D]))
    split = {int(i): "test" for i in test_idx}
    y = np.array([s.y for s in sessions])
    for c in range(len(wk.EMOTIONS)):
        idx = rng.permutation(train_idx[y[train_idx] == c])
        n_val = int(round(len(idx) * val_fraction))
        split.update({int(i): "val" for i in idx[:n_val]})
        split.update({int(i): "train" for i in idx[n_val:]})
    fold_dir.mkdir(parents=True, exist_ok=True)
    rows = [{"file": os.path.relpath(s.path, fold_dir), "label": s.label, "subject": s.subject,
             "split": split[i], "gesture": s.gesture} for i, s in enumerate(sessions)]
    write_manifest(fold_dir / "manifest.csv", rows, ["file", "label", "subject", "split", "gesture"])


def evaluate_baseline_predictions(imported: Path, folds, y: np.ndarray) -> np.ndarray:
    """The baseline `evaluate` prints (etouch_tools.snn.metrics: mean/peak pressure, contact area,
    contact duration on train's default steps), fitted per fold on the other dates."""
    from etouch_tools.snn import Normalisation, metrics
    from etouch_tools.snn.dataset import load_dataset
    from etouch_tools.snn.training import TrainConfig

    cfg = TrainConfig()
    ds = load_dataset(imported, step_ns=cfg.step_ns, sub_steps=cfg.sub_steps)
    if len(ds.items) != len(y) or ds.skipped:
        raise SystemExit(f"{imported}: load_dataset skipped sessions: {ds.skipped[:1]}")
    pred = np.zeros_like(y)
    for _, train_idx, test_idx in folds:
        norm = Normalisation.fit([ds.items[i].raw for i in train_idx])

        def feats(idx):
            return np.stack([metrics.summary_features(ds.items[i].raw, step_s=cfg.step_ns / 1e9,
                                                      floor_kpa=norm.pressure_floor_kpa) for i in idx])

        pred[test_idx] = metrics.LogisticBaseline().fit(feats(train_idx), y[train_idx]).predict(feats(test_idx))
    return pred


def capture_duration_s(s: Session) -> float:
    t = s.block.log_time_ns
    period = np.median(np.diff(t)) if len(t) > 1 else 0
    return float(t[-1] - t[0] + period) / 1e9


def fitted_window(sessions: list[Session], train_idx: np.ndarray, steps_per_window: int) -> dict:
    """Training settings whose window spans the median training capture (labels unused), keeping
    the steps per window; step a multiple of 5 ms, sub-steps of 5 ms."""
    median_s = float(np.median([capture_duration_s(sessions[i]) for i in train_idx]))
    step_ms = max(5.0, 5.0 * round(median_s * 1000 / steps_per_window / 5.0))
    return {"step_ms": step_ms, "sub_steps": int(step_ms // 5), "steps_per_window": steps_per_window}


def train_grouped(work: Path, sessions: list[Session], folds, y: np.ndarray, *, args: argparse.Namespace) -> list[dict]:
    """The pipeline trained on real data, one model per held-out date, each held-out date
    classified by its model: from scratch with `train`'s defaults, from scratch with the window
    fitted to the training captures' median length, and fine-tuned from the shipped model (`--init`)."""
    from etouch_tools.snn import default_model_dir
    from etouch_tools.snn.training import TrainConfig, train

    out = []
    defaults = TrainConfig()
    variants = [
        (f"SNN trained on the other dates (from scratch, train's defaults: {defaults.step_ns * defaults.steps_per_window / 1e9:g}-s windows)",
         None, "defaults"),
        ("SNN trained on the other dates (from scratch, window = median training capture length)", None, "fitted"),
        ("SNN fine-tuned from the shipped model on the other dates (--init, the shipped model's window)",
         args.model or default_model_dir(), "init"),
    ]
    seeds = [args.seed + k for k in range(args.train_seeds)]
    for name, init, key in variants:
        by_seed = []
        for seed in seeds:
            pred = np.zeros_like(y)
            runs = []
            for held_out, train_idx, test_idx in folds:
                fold_dir = work / f"fold-{held_out}"
                fold_manifest(fold_dir, sessions, train_idx, test_idx, seed=seed)
                settings = fitted_window(sessions, train_idx, defaults.steps_per_window) if key == "fitted" else {}
                cfg = TrainConfig(seed=seed, split="manifest", encoder_seed=seed, **settings,
                                  **({"epochs": args.epochs} if args.epochs else {}))
                started = time.monotonic()
                model, report = train(fold_dir, cfg, out_dir=fold_dir / f"model-{key}", init=init)
                pred[test_idx] = classify_predictions(model, [sessions[i] for i in test_idx], fold_dir / "classified", seed=seed)
                runs.append({"held_out": held_out, "seed": seed, "epochs_run": len(report["history"]),
                             "window_s": model.window_s, "best_epoch": model.card["training"]["best_epoch"],
                             "seconds": time.monotonic() - started})
                print(f"{name}, seed {seed}: held out {held_out}: balanced accuracy "
                      f"{balanced_accuracy(y[test_idx], pred[test_idx]):.2f} ({runs[-1]['seconds']:.0f} s)", file=sys.stderr)
            by_seed.append((seed, pred, runs))
        seed0, pred0, runs0 = by_seed[0]
        out.append(scored(name, y, pred0, seed=seed0, runs=runs0, variant=key,
                          seed_scores={str(sd): balanced_accuracy(y, pr) for sd, pr, _ in by_seed},
                          seed_runs=[r for _, _, rs in by_seed for r in rs]))
    return out


def scored(name: str, y: np.ndarray, pred: np.ndarray, *, seed: int, **extra) -> dict:
    lo, hi = bootstrap_interval(y, pred, seed=seed)
    return {"name": name, "balanced_accuracy": balanced_accuracy(y, pred), "ci95": [lo, hi],
            "accuracy": float(np.mean(y == pred)), "confusion": confusion(y, pred).tolist(),
            "pred": pred.tolist(), **extra}


# -- the section -------------------------------------------------------------------------------


def _fmt(r: dict) -> str:
    lo, hi = r["ci95"]
    return f"{r['balanced_accuracy']:.2f} ({lo:.2f}-{hi:.2f})"


def _confusion_table(m: list[list[int]]) -> list[str]:
    lines = ["| true \\ predicted | " + " | ".join(wk.EMOTIONS) + " | recall |", "|---|" + "---|" * (len(wk.EMOTIONS) + 1)]
    for name, row in zip(wk.EMOTIONS, m):
        total = sum(row)
        recall = f"{row[wk.EMOTIONS.index(name)] / total:.2f}" if total else "-"
        lines.append(f"| {name} | " + " | ".join(str(v) for v in row) + f" | {recall} |")
    return lines


def _by_gesture(sessions: list[Session], pred: list[int]) -> list[str]:
    lines = ["| source gesture | mapped to | captures | " + " | ".join(f"-> {n}" for n in wk.EMOTIONS) + " |",
             "|---|---|---|" + "---|" * len(wk.EMOTIONS)]
    for gesture in sorted({s.gesture for s in sessions}, key=str.lower):
        idx = [i for i, s in enumerate(sessions) if s.gesture == gesture]
        counts = np.bincount([pred[i] for i in idx], minlength=len(wk.EMOTIONS))
        lines.append(f"| {gesture} | {sessions[idx[0]].label} | {len(idx)} | "
                     + " | ".join(f"{c / len(idx):.2f}" for c in counts) + " |")
    return lines


def _verdict_vs_chance(r: dict) -> str:
    lo, hi = r["ci95"]
    if lo > CHANCE:
        return f"above chance (the {CI_PERCENT:g} % interval starts at {lo:.3f} > {CHANCE:.2f})"
    if hi < CHANCE:
        return f"below chance (the {CI_PERCENT:g} % interval ends at {hi:.3f} < {CHANCE:.2f})"
    return f"not distinguishable from chance (the {CI_PERCENT:g} % interval {lo:.3f}-{hi:.3f} contains {CHANCE:.2f})"


def render(results: dict, sessions: list[Session], args: argparse.Namespace) -> str:
    imp = results["import"]
    dates = sorted({s.subject for s in sessions})
    map_path = args.data / "label_map.json"
    label_map = json.loads(map_path.read_text()) if map_path.is_file() else {}
    per_class = ", ".join(f"{n} {imp['classes'].get(n, 0)}" for n in wk.EMOTIONS)
    excluded = ", ".join(f"{k} {v}" for k, v in sorted(imp["excluded_by_label"].items())) or "none"
    zero = results["zero_shot"]
    models_zs = [r for r in zero if r["name"].startswith("shipped model")]
    primary = models_zs[0]  # as `import` writes the data by default
    grouped = results["grouped"]
    baselines = [r for r in grouped if "baseline" in r["name"]]
    trained = [r for r in grouped if "baseline" not in r["name"]]
    base = baselines[0]
    y = np.array([s.y for s in sessions])
    f = results["facts"]
    n_dates = len(dates)
    out = [
        "## How well does it work on real touch?",
        "",
        "_Generated by `python scripts/real_touch_report.py`; every number in this section is measured by "
        f"that script (seed {results['seed']}, shipped model `{results['model']['model_id']}`, "
        f"{results['elapsed_s'] / 60:.0f} min on this {f['cpus']}-core machine). Do not edit by hand._",
        "",
        f"**Data.** {imp['imported']} labelled touch captures made by people on a soft, inflatable social "
        f"robot covered with a {f['grid']} pressure grid (public repository mdethmers/Social-Touch-Research; raw "
        f"counts {f['min_value']:g}-{f['max_value']:g}, {f['rate_hz']:g} Hz as the source's times say, "
        f"pressure only: {f['temperature_channels']} temperature and {f['electrostatic_channels']} electrostatic "
        f"channels, so another grid, rate and sensor than the canonical skin), recorded on {n_dates} dates "
        f"({', '.join(dates)}); the source names no participants, so dates stand in for people. Imported with "
        f"`etouch-tools import`; {imp['excluded']} captures excluded by the label map ({excluded}). Classes after "
        f"mapping: {per_class}.",
        "",
        "**Scoring.** One prediction per capture (class probabilities averaged over the capture's windows). "
        f"Balanced accuracy = mean per-class recall: chance is {CHANCE:.2f} whatever the class sizes. In brackets: "
        f"a {CI_PERCENT:g} % bootstrap interval over captures. Zero-shot = the shipped model (trained on synthetic "
        f"sessions only) applied as is, through `classify`. Dates held out = leave-one-date-out: train on "
        f"{n_dates - 1} dates, score the remaining one, pool the {n_dates} held-out predictions. The "
        "summary-feature baseline is a class-weighted "
        f"logistic regression on {len(SUMMARY_NAMES)} numbers per capture ({', '.join(SUMMARY_NAMES)}), scored "
        "the same way. Zero-shot it is fitted on synthetic sessions (the kind of data the shipped model was "
        f"trained on; {args.synthetic_per_class} per class, {SYNTHETIC_DURATION_S:g} s each) and, like the model, "
        f"sees the model's input one {f['window_s']:g}-s window at a time, its window "
        "probabilities averaged over the capture; with dates held out it is fitted on the other dates' "
        "whole captures (so it also knows each capture's duration, which the SNN's windows do not show).",
        "",
        "| evaluation | what is scored | balanced accuracy | accuracy | chance |",
        "|---|---|---|---|---|",
    ]
    for r in zero:
        bold = "**" if r is primary else ""
        out.append(f"| zero-shot | {r['name']} | {bold}{_fmt(r)}{bold} | {r['accuracy']:.2f} | {CHANCE:.2f} |")
    for r in grouped:
        bold = "**" if r in trained else ""
        out.append(f"| dates held out | {r['name']} | {bold}{_fmt(r)}{bold} | {r['accuracy']:.2f} | {CHANCE:.2f} |")
    out += ["", "Per held-out date (balanced accuracy over that date's captures; some dates lack some classes):", ""]
    out.append("| held-out date | captures | " + " | ".join(r["name"] for r in grouped) + " |")
    out.append("|---|---|" + "---|" * len(grouped))
    for fold in results["folds"]:
        idx = np.array([i for i, s in enumerate(sessions) if s.subject == fold["held_out"]])
        cells = [f"{balanced_accuracy(y[idx], np.array(r['pred'])[idx]):.2f}" for r in grouped]
        out.append(f"| {fold['held_out']} | {fold['n_test']} | " + " | ".join(cells) + " |")
    if trained and len(trained[0].get("seed_scores", {})) > 1:
        seeds = list(trained[0]["seed_scores"])
        out += ["", "The SNN rows above are training seed " + seeds[0] + "; every training run (seed: split of the "
                "validation part, initial weights, augmentation, rate coding) scored the same way:", "",
                "| trained on the other dates | " + " | ".join(f"seed {sd}" for sd in seeds) + " | mean |",
                "|---|" + "---|" * (len(seeds) + 1)]
        for r in trained:
            values = list(r["seed_scores"].values())
            out.append(f"| {r['name']} | " + " | ".join(f"{v:.2f}" for v in values) + f" | {np.mean(values):.2f} |")
    for r in trained:
        if r.get("variant") == "fitted":
            windows = ", ".join(f"{run['held_out']}: {run['window_s']:g} s" for run in r["runs"])
            out += ["", f"Windows fitted to the training captures' median length (per held-out date): {windows}."]
    epochs = ", ".join(f"{r['variant']}: {', '.join(str(run['epochs_run']) for run in r['runs'])}" for r in trained)
    if trained:
        out += ["", f"Epochs run per fold (early stopping on a stratified validation part of the training dates): {epochs}."]
    out += ["", f"Confusion matrix, zero-shot, {primary['name']} (rows: true class after mapping; columns: predicted):", ""]
    out += _confusion_table(primary["confusion"])
    best = max(trained, key=lambda r: r["balanced_accuracy"]) if trained else base
    out += ["", f"Confusion matrix, dates held out, {best['name']}:", ""]
    out += _confusion_table(best["confusion"])
    out += ["", f"What the shipped model calls each source gesture (zero-shot, {primary['name']}; share of that gesture's captures):", ""]
    out += _by_gesture(sessions, primary["pred"])
    if results.get("gap"):
        out += ["", "**Where the gap opens.** The shipped model on fresh synthetic sessions (the kind it was trained on), "
                "changed one step at a time towards the development set (each row keeps the changes above it; "
                f"{args.gap_per_class} sessions per class per row; balanced accuracy):", "",
                "| synthetic sessions | balanced accuracy |", "|---|---|"]
        out += [f"| {g['name']} | {_fmt(g)} |" for g in results["gap"]]
        before, after = results["gap"][-2], results["gap"][-1]
        out += ["", f"The development captures are short: median {f['median_capture_s']:.2f} s, and "
                f"{100 * f['shorter_than_window']:.0f} % of them are shorter than the model's {f['window_s']:g}-s "
                "window, so the model sees one brief touch followed by no touch (the padding `classify` uses for "
                "short recordings), where its training data held a whole window of continuous interaction. "
                f"Showing it synthetic captures like that takes it from {before['balanced_accuracy']:.2f} "
                f"to {after['balanced_accuracy']:.2f}; the resampling of grid, rate and units costs "
                f"{results['gap'][1]['balanced_accuracy']:.2f} -> {before['balanced_accuracy']:.2f}, the missing "
                f"temperature and electrostatic channels {results['gap'][0]['balanced_accuracy']:.2f} -> "
                f"{results['gap'][1]['balanced_accuracy']:.2f}."]
    check = results.get("generator_check")
    if check:
        on_synth, on_real = check
        out += ["", "**The model, or the synthetic touch?** The summary-feature baseline fitted on synthetic captures "
                f"made like the last row's ({args.synthetic_per_class} per class, other seeds; through the model's input, "
                "window by window), scored the same way:", "",
                "| baseline fitted on synthetic captures, scored | balanced accuracy |", "|---|---|"]
        out += [f"| {r['name']} | {_fmt(r)} |" for r in check]
        shipped = primary
        overlap = on_real["ci95"][0] <= shipped["ci95"][1] and shipped["ci95"][0] <= on_real["ci95"][1]
        if overlap:
            versus = f"level with the shipped model's {shipped['balanced_accuracy']:.2f} (the intervals overlap)"
        else:
            word = "above" if on_real["balanced_accuracy"] > shipped["balanced_accuracy"] else "below"
            versus = f"{word} the shipped model's {shipped['balanced_accuracy']:.2f} (the intervals do not overlap)"
        out += ["", f"On synthetic captures a simple model finds the classes ({on_synth['balanced_accuracy']:.2f}, where "
                f"the shipped model scores {after['balanced_accuracy']:.2f}); on the development captures the same "
                f"model scores {on_real['balanced_accuracy']:.2f}, {_verdict_vs_chance(on_real)}, {versus}."]
        if overlap or on_real["balanced_accuracy"] < shipped["balanced_accuracy"]:
            out[-1] += (" What separates the synthetic captures carries over to these captures no better than the "
                        "shipped model does: the synthetic gestures (written from the literature, calibrated on no real "
                        "recording) do not look like these people's gestures on this robot once resampled and "
                        "normalised, so a model fitted to them meets that gap (this simple one does, and so does the shipped "
                        "SNN). Closing it zero-shot "
                        "needs a generator calibrated on labelled real touch other than this development set (fitting "
                        "the generator to this set would make its zero-shot score meaningless); training on real "
                        "touch is what the dates-held-out rows measure.")
        else:
            out[-1] += (" Some of what separates the synthetic captures does carry over, and the shipped model "
                        "does not use it: a model trained for such short, pressure-only captures could do better.")
    targets = [f"the shipped model scores {r['balanced_accuracy']:.2f} with {r['name'][len('shipped model ('):-1]}: "
               f"{_verdict_vs_chance(r)}" for r in models_zs]
    line = "**Against the targets.** Zero-shot, " + "; ".join(targets) + ". "
    for r in trained:
        versus = []
        for b in baselines:
            word = "at least as good as" if r["balanced_accuracy"] >= b["balanced_accuracy"] else "worse than"
            overlap = r["ci95"][0] <= b["ci95"][1] and b["ci95"][0] <= r["ci95"][1]
            versus.append(f"{word} the {b['name']} ({b['balanced_accuracy']:.2f}"
                          + ("; the intervals overlap)" if overlap else "; the intervals do not overlap)"))
        line += (f"With dates held out, the {r['name']} scores {r['balanced_accuracy']:.2f}: "
                 + " and ".join(versus) + ", under the same split")
        if len(r.get("seed_scores", {})) > 1:
            mean = float(np.mean(list(r["seed_scores"].values())))
            beats = [b["name"] for b in baselines if mean >= b["balanced_accuracy"]]
            line += (f"; over {len(r['seed_scores'])} training seeds its mean is {mean:.2f}, "
                     + (f"at least as good as the {' and the '.join(beats)}" if beats else "below both baselines"))
        line += ". "
    if any(r.get("variant") == "fitted" for r in trained):
        line += ("The window-fitted variant was added after the run with `train`'s defaults fell short of the "
                 "baselines; its rule (window = the median length of the training dates' captures, labels unused) "
                 "is computed inside each fold and never sees the held-out date. ")
    out += ["", line.strip()]
    out += ["", "**What the gesture -> emotion mapping assumes.** The source labels are gestures, not emotions. "
            "The map (`label_map.json`, fixed from the social-touch literature before any scoring) is: "
            + ", ".join(f"{k} -> {v if v else 'excluded'}" for k, v in sorted(label_map.items(), key=lambda kv: kv[0].lower()))
            + ". It assumes that a gesture's usual social meaning is the emotion the toucher felt or meant "
            "(a punch is stress, a stroke comfort, a hug or a tickle affection, a tap or a grab neutral), "
            "that this meaning does not depend on the person, the context or the intensity, and that each "
            "capture holds one gesture. Grab -> neutral is the least certain entry; squeezes are excluded as "
            "ambiguous. The captures are labelled with the gesture performed, not with what anyone felt, so these "
            "scores measure how well the model separates the gestures the map assigns to each class, not emotion "
            "recognition.",
            "",
            "Regenerate: `python scripts/real_touch_report.py` (reads `../shared/data/real-dev/`, prints "
            "'skipped' and changes nothing when it is absent; `--json FILE` keeps every prediction)."]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the development dataset (import format)")
    parser.add_argument("--work", type=Path, default=None, help="working directory (default: a temporary one)")
    parser.add_argument("--readme", type=Path, default=REPO / "README.md", help="README whose section is rewritten")
    parser.add_argument("--print-only", action="store_true", help="print the section instead of rewriting the README")
    parser.add_argument("--json", type=Path, default=None, help="also write every measurement as JSON here")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument("--model", type=Path, default=None, help="model directory for zero-shot (default: the shipped model)")
    parser.add_argument("--full-scale", type=float, default=255.0,
                        help="pressure full scale of the raw 0-255 counts (0: normalise per recording)")
    parser.add_argument("--train-seeds", type=int, default=3, help="training runs (seeds --seed, --seed+1, ...) per variant")
    parser.add_argument("--epochs", type=int, default=0, help="training epochs per fold (0: train's default, early stopping)")
    parser.add_argument("--gap-per-class", type=int, default=50, help="synthetic sessions per class per step of the gap analysis")
    parser.add_argument("--synthetic-per-class", type=int, default=100, help="synthetic sessions per class for the zero-shot baseline")
    args = parser.parse_args(argv)
    if not args.data.is_dir():
        print(f"skipped: the development data are not at {args.data}", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)
    from etouch_tools.snn import load_model
    from etouch_tools.snn.features import CANONICAL_FULL_SCALE_KPA

    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="realtouch-") as tmp:
        work = args.work or Path(tmp)
        # A private copy: the shipped model may be replaced while this runs (zero-shot and --init
        # must use the same one).
        import shutil

        from etouch_tools.snn import default_model_dir

        shipped = work / "shipped-model"
        shutil.rmtree(shipped, ignore_errors=True)
        shutil.copytree(args.model or default_model_dir(), shipped)
        args.model = shipped
        model = load_model(shipped)
        # Two imports: as `import` writes it by default (raw counts, no full scale: the model
        # normalises per recording) and with the counts' full scale (255) given.
        variants = {}
        for key, full_scale in (("per-recording", None), ("full-scale", args.full_scale)):
            report = import_dataset(args.data, work / f"imported-{key}", options=ImportOptions(pressure_full_scale=full_scale))
            if report.problems:
                raise SystemExit("import problems: " + "; ".join(report.problems))
            variants[key] = (report, load_sessions(work / f"imported-{key}"))
        report, sessions = variants["full-scale"]
        y = np.array([s.y for s in sessions])
        values = np.concatenate([s.block.pressure_kpa.ravel() for s in sessions])
        results_facts = {
            "grid": " / ".join(g.replace("x", " x ") for g in report.grids),
            "rate_hz": float(np.median([s.layout.sample_rate_hz for s in sessions])),
            "min_value": float(values.min()), "max_value": float(values.max()),
            "temperature_channels": max(s.layout.temperature_count for s in sessions),
            "electrostatic_channels": max(s.layout.electrostatic_count for s in sessions),
            "window_s": model.window_s, "cpus": os.cpu_count(),
        }
        results: dict = {"facts": results_facts, "import": report.as_dict(), "model": {"model_id": model.model_id,
                         "weights_sha256": model.weights_sha256}, "seed": args.seed, "full_scale": args.full_scale}

        # 1. zero-shot: the shipped model, and a summary-feature baseline fitted on synthetic
        #    sessions; both see the model's input (resampled, normalised).
        step_s = model.step_ns / 1e9
        syn_x, syn_y = synthetic_reference(model, per_class=args.synthetic_per_class, seed=args.seed)
        synthetic_baseline = LogisticBaseline().fit(syn_x, syn_y)
        results["zero_shot"] = []
        for key, how in (("per-recording", "pressure normalised per recording"),
                         ("full-scale", f"full scale {args.full_scale:g} counts = {CANONICAL_FULL_SCALE_KPA:g} kPa")):
            vs = variants[key][1]
            zs = classify_predictions(model, vs, work / "classified", seed=args.seed)
            results["zero_shot"].append(scored(f"shipped model ({how})", y, zs, seed=args.seed, variant=key))
            results["zero_shot"].append(scored(f"summary-feature baseline fitted on synthetic sessions ({how})", y,
                                               windowed_baseline_predictions(model, synthetic_baseline, vs),
                                               seed=args.seed, variant=key))

        # 1b. where the synthetic -> real gap opens, on fresh synthetic sessions.
        median_s = float(np.median([capture_duration_s(s) for s in sessions]))
        results["facts"]["median_capture_s"] = median_s
        results["facts"]["shorter_than_window"] = float(np.mean([capture_duration_s(s) < model.window_s for s in sessions]))
        first_share = float(np.median([first_frame_load_share(s.block) for s in sessions]))
        results["facts"]["first_frame_load_share"] = first_share
        grid = (sessions[0].layout.rows, sessions[0].layout.cols)
        results["gap"] = gap_analysis(model, per_class=args.gap_per_class, seed=args.seed, grid=grid,
                                      rate_hz=results["facts"]["rate_hz"], cut_s=median_s, first_share=first_share)
        results["generator_check"] = generator_check(model, variants["per-recording"][1], per_class=args.synthetic_per_class,
                                                     seed=args.seed, grid=grid, rate_hz=results["facts"]["rate_hz"], cut_s=median_s)

        # 2. grouped: leave one recording date out, on the full-scale import.
        raw_x = np.array([summary_features(raw_step_features(model, s.layout, s.block), step_s, contact=RAW_CONTACT_KPA)
                          for s in sessions])
        folds = grouped_folds([s.subject for s in sessions])
        base_pred = np.zeros_like(y)
        fold_rows = []
        for held_out, train_idx, test_idx in folds:
            base_pred[test_idx] = LogisticBaseline().fit(raw_x[train_idx], y[train_idx]).predict(raw_x[test_idx])
            fold_rows.append({"held_out": held_out, "n_train": len(train_idx), "n_test": len(test_idx)})
        grouped = [scored(f"summary-feature baseline, {len(SUMMARY_NAMES)} features", y, base_pred, seed=args.seed),
                   scored("`evaluate`'s summary-feature baseline, 4 features", y,
                          evaluate_baseline_predictions(work / "imported-full-scale", folds, y), seed=args.seed)]
        grouped += train_grouped(work, variants["full-scale"][1], folds, y, args=args)
        results["grouped"] = grouped
        results["folds"] = fold_rows
        results["elapsed_s"] = time.monotonic() - started
        section = render(results, sessions, args)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.print_only:
        print(section)
    else:
        replace_section(args.readme, SECTION, section)
        print(f"rewrote section {SECTION!r} of {args.readme}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
