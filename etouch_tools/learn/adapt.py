"""Few-shot adaptation to one person: K labelled touches per class fine-tune a model's readout.

    new_model, report = adapt("model/", "person/", shots_per_class=3, seed=0, out_dir="adapted/")

The K touches of each class are drawn with the seed from the data folder's manifest (optionally
the rows of one subject). Training is `training.train` with the model as init in its readout
mode: the hidden layer is kept and frozen, the readout starts from the model's and is
fine-tuned with the model's own recipe (window, encoder, augmentation, loss); model selection
scores the shots themselves (there is no labelled touch to spare for validation). Modes:

- `readout`: the model's input normalisation is kept;
- `readout+norm`: the normalisation is refitted on every touch of that person the manifest lists
  (the shots and all the others; their labels are not read: unlabelled touch, like the first
  minute a robot spends with someone), keeping the model's pressure knee, present floor and the
  typical peak that uncalibrated recordings are scaled to;
- `norm`: that refit alone, no labels and no shots (`shots_per_class` 0): the weights are the
  model's, the card's normalisation the person's (what a model trained with `norm_per` expects
  for a new person; `person_normalisation`);
- `prototype`: no gradient. The shots' hidden spike counts (the frozen network run on them) give
  one prototype per class, mixed into the readout (`learn.prototypes`: the mix chosen on the
  shots by leave one shot out, or equal parts for K = 1); the model's normalisation is kept and
  its decision (fitted to the old readout) dropped.

The new card's `adaptation` field records the base model, shots per class, seed, mode, subject
and the files used (the shots, and the touches the normalisation was fitted on).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.classes import label_key
from etouch_tools.config import option
from etouch_tools.dataset_dir import MANIFEST_NAME, write_manifest
from etouch_tools.errors import InvalidDataError, ModelError
from etouch_tools.learn.dataset import load_dataset, read_manifest
from etouch_tools.learn.person_norm import refit_like
from etouch_tools.snn.features import Normalisation
from etouch_tools.snn.model import SNNModel, load_model, save_model
from etouch_tools.learn.training import TrainConfig, check_model_output, train

MODES = ("readout", "readout+norm", "norm", "prototype")


@dataclass(frozen=True)
class AdaptConfig:
    """How a model is adapted to one person: `adapt`'s defaults (and the command's options)."""

    shots_per_class: int = option(0, "Labelled touches per class used (drawn with --seed); 0 (or left out) with --mode norm.",
                                  min=0)
    subject: str | None = option(None, "Use only this subject's rows of the manifest.")
    mode: str = option(MODES[0], "readout (the model's normalisation kept), readout+norm (refitted on every touch of the "
                       "person, labels unused), norm (that refit alone: no shots, no labels, the weights kept) or prototype (no "
                       "training: the shots' hidden spike counts give a prototype per class, mixed into the readout).")
    seed: int = option(0, "Seed of the draw of the shots and of training.")
    epochs: int = option(60, "Epochs of readout training (the shots choose the best).", min=1)
    lr: float = 1e-2  # a readout on few touches: few optimiser steps, so above train's 1e-3
    batch_size: int = 8  # windows per step: several steps an epoch even for K = 1 (train's 32 would make one)


_DRAW_TAG = 0xADA7  # the shots' draw: its own stream of the seed


def draw_shots(rows: list[dict[str, str]], class_names: tuple[str, ...], *, shots_per_class: int, seed: int,
               where: str) -> dict[str, list[str]]:
    """class -> the files of its K shots, drawn with the seed from `rows` (manifest rows). A class
    with no row gets none; one with fewer than K rows is refused (InvalidDataError)."""
    if shots_per_class < 1:
        raise InvalidDataError(f"{where}: --shots must be at least 1 (K = 0 is the model as it is; "
                               "--mode norm refits its normalisation alone)")
    by_key = {label_key(name): name for name in class_names}
    files: dict[str, list[str]] = {name: [] for name in class_names}
    for row in rows:
        name = by_key.get(label_key(row.get("label") or ""))
        if name is not None and row.get("file"):
            files[name].append(row["file"])
    rng = np.random.default_rng(np.random.SeedSequence([seed, _DRAW_TAG]))
    shots = {}
    for name in class_names:  # the model's class order: the draw does not depend on the manifest's row order
        have = sorted(files[name])
        if have and len(have) < shots_per_class:
            raise InvalidDataError(f"{where}: class {name!r} has {len(have)} touch{'es' if len(have) > 1 else ''}; "
                                   f"--shots {shots_per_class} needs at least {shots_per_class} per class")
        picks = sorted(rng.choice(len(have), size=shots_per_class, replace=False).tolist()) if have else []
        shots[name] = [have[k] for k in picks]
    if not any(shots.values()):
        raise InvalidDataError(f"{where}: no touch labelled with one of the model's classes ({', '.join(class_names)})")
    return shots


def person_rows(data_dir: Path, *, subject: str | None, column: str = "subject") -> list[dict[str, str]]:
    """The manifest rows of one subject (every row when None); an unknown subject is refused."""
    _, rows, _, _ = read_manifest(data_dir)
    if subject is None:
        return rows
    mine = [r for r in rows if (r.get(column) or "").strip() == subject]
    if not mine:
        known = sorted({(r.get(column) or "").strip() for r in rows})
        raise InvalidDataError(f"{data_dir / MANIFEST_NAME}: no {column} {subject!r} (has: {', '.join(known)})")
    return mine


def adapt(model: SNNModel | Path | str, data_dir: Path | str, *, shots_per_class: int = AdaptConfig.shots_per_class,
          seed: int = AdaptConfig.seed, mode: str = AdaptConfig.mode, subject: str | None = AdaptConfig.subject,
          column: str = "subject", out_dir: Path | str, epochs: int = AdaptConfig.epochs, lr: float = AdaptConfig.lr,
          batch_size: int = AdaptConfig.batch_size, overwrite: bool = False, command: str = "") -> tuple[SNNModel, dict[str, Any]]:
    """Fine-tune the model's readout on K touches per class of DATA_DIR (the rows whose `column`
    is `subject`, when given) and write the new model to OUT_DIR; returns (new model, report).
    Deterministic for a seed. OUT_DIR holding a model is refused unless `overwrite`. Mode `norm`:
    no shots (`shots_per_class` 0), the normalisation refitted on the person's touch, labels unread."""
    data_dir = Path(data_dir)
    if mode not in MODES:
        raise InvalidDataError(f"unknown adaptation mode {mode!r} ({' or '.join(MODES)})")
    if mode == "norm" and shots_per_class:
        raise InvalidDataError(f"--mode norm reads no labels: --shots {shots_per_class} has no use (leave it out)")
    base = model if isinstance(model, SNNModel) else load_model(model)
    if base.path is None:
        raise ModelError("adapt needs a model read from a folder (load_model), not one built in memory")
    check_model_output(out_dir, overwrite=overwrite)
    rows = person_rows(data_dir, subject=subject, column=column)
    if mode == "norm":
        return _refit_normalisation(base, data_dir, rows, subject=subject, column=column, out_dir=out_dir, command=command)
    where = f"{data_dir}" + (f" ({column} {subject})" if subject is not None else "")
    shots = draw_shots(rows, tuple(base.class_names), shots_per_class=shots_per_class, seed=seed, where=where)
    used = [f for name in base.class_names for f in shots[name]]
    if mode == "prototype":
        return _prototype_adapt(base, data_dir, shots, used, shots_per_class=shots_per_class, subject=subject, column=column,
                                seed=seed, out_dir=out_dir, command=command)
    cfg = _base_config(base, epochs=epochs, lr=lr, batch_size=batch_size, seed=seed)
    with tempfile.TemporaryDirectory(prefix="etouch-adapt-") as tmp:
        norm, norm_files = (base.normalisation, []) if mode == "readout" else _person_normalisation(base, data_dir, rows, cfg, Path(tmp))
        manifest = _shots_manifest(Path(tmp), shots, used, subject=subject)
        adaptation = {
            "base_model": base.model_id, "shots_per_class": shots_per_class, "seed": seed, "mode": mode,
            "subject": subject, "subject_column": column, "data_dir": data_dir.name, "files": shots,
            "classes_without_shots": [name for name in base.class_names if not shots[name]],
            "normalisation": "the base model's" if mode == "readout"
            else f"refitted on {len(norm_files)} touches of the person (labels unused)",
            "normalisation_files": norm_files,
            "selection": "the shots themselves (no validation part)",
        }
        new, report = train(data_dir, cfg, out_dir=out_dir, init=base.path, manifest=manifest, every_class_trains=False,
                            overwrite=overwrite, init_mode="readout", normalisation=norm, validate_on_train=True,
                            card_extra={"adaptation": adaptation}, command=command)
    return new, {**report, "adaptation": adaptation, "files": used}


def _base_config(base: SNNModel, *, epochs: int, lr: float, batch_size: int, seed: int) -> TrainConfig:
    """The recipe the model was trained with (its card), with adaptation's epochs, lr and batch; no early
    stop (the shots choose the epoch; patience = epochs), the split the manifest's."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    given = ((base.card.get("training") or {}).get("config")) or {}
    cfg = TrainConfig(**{k: v for k, v in given.items() if k in known})
    # the normalisation is given (the model's or the person's): no per-group refit of the shots
    return dataclasses.replace(cfg, epochs=epochs, patience=epochs, lr=lr, batch_size=batch_size, seed=seed, split="manifest",
                               norm_per="")


def _refit_normalisation(base: SNNModel, data_dir: Path, rows: list[dict[str, str]], *, subject: str | None, column: str,
                         out_dir: Path | str, command: str) -> tuple[SNNModel, dict[str, Any]]:
    """Mode `norm`: the model's weights, its normalisation refitted on the person's touch (labels unread)."""
    cfg = _base_config(base, epochs=1, lr=AdaptConfig.lr, batch_size=AdaptConfig.batch_size, seed=0)
    with tempfile.TemporaryDirectory(prefix="etouch-adapt-") as tmp:
        norm, files = _person_normalisation(base, data_dir, rows, cfg, Path(tmp))
    rule = json.dumps(norm.to_json(), sort_keys=True).encode()
    # other inputs from the same weights: another id (the weights' id, any decision kept, then the normalisation's)
    parts = [p for p in str(base.model_id).split("+") if not p.startswith("n")] or ["etouch-snn"]
    adaptation = {
        "base_model": base.model_id, "shots_per_class": 0, "seed": None, "mode": "norm", "subject": subject,
        "subject_column": column, "data_dir": data_dir.name, "files": {}, "classes_without_shots": [],
        "normalisation": f"refitted on {len(files)} touches of the person (labels unused)",
        "normalisation_files": files, "base_normalisation": base.normalisation.to_json(), "command": command,
    }
    card = dict(base.card, model_id="+".join([*parts, f"n{hashlib.sha256(rule).hexdigest()[:6]}"]),
                normalisation=norm.to_json(), adaptation=adaptation)
    new = save_model(out_dir, base.arrays, card)
    return new, {"adaptation": adaptation, "files": [], "normalisation_files": files}


def _person_normalisation(base: SNNModel, data_dir: Path, rows: list[dict[str, str]], cfg: TrainConfig,
                          tmp: Path) -> tuple[Normalisation, list[str]]:
    """The model's normalisation refitted on every touch in `rows`, labels unread (each row gets
    a placeholder class), read at the model's step as train reads them."""
    files = sorted({r["file"] for r in rows if r.get("file")})
    manifest = tmp / "person.csv"
    write_manifest(manifest, [{"file": f, "label": base.class_names[0]} for f in files], ("file", "label"))
    peak = base.normalisation.pressure_typical_peak_kpa
    ds = load_dataset(data_dir, step_ns=base.step_ns, sub_steps=base.sub_steps, uncalibrated_peak_kpa=peak,
                      manifest=manifest, class_names=tuple(base.class_names))
    # uncalibrated recordings were scaled to the model's typical peak; classify keeps scaling them so (refit_like)
    fitted = refit_like(base.normalisation, [it.raw for it in ds.items], scale_quantile=cfg.pressure_scale_quantile,
                        typical=cfg.norm_per_typical)
    return fitted, [it.file for it in ds.items]


def _shots_manifest(tmp: Path, shots: dict[str, list[str]], used: list[str], *, subject: str | None) -> Path:
    """The shots as a manifest in `tmp` (every one in the training part)."""
    label_of = {f: name for name, fs in shots.items() for f in fs}
    manifest = tmp / "shots.csv"
    write_manifest(manifest, [{"file": f, "label": label_of[f], "subject": subject or "", "split": "train"} for f in used],
                   ("file", "label", "subject", "split"))
    return manifest


def _prototype_adapt(base: SNNModel, data_dir: Path, shots: dict[str, list[str]], used: list[str], *, shots_per_class: int,
                     subject: str | None, column: str, seed: int, out_dir: Path | str, command: str) -> tuple[SNNModel, dict[str, Any]]:
    """Mode `prototype`: the readout mixed with the shots' prototypes (learn.prototypes); fc1 kept."""
    from etouch_tools.learn.prototypes import fit_prototype_readout
    from etouch_tools.learn.training import make_windows, session_predictions

    with tempfile.TemporaryDirectory(prefix="etouch-adapt-") as tmp:
        manifest = _shots_manifest(Path(tmp), shots, used, subject=subject)
        ds = load_dataset(data_dir, step_ns=base.step_ns, sub_steps=base.sub_steps, manifest=manifest,
                          uncalibrated_peak_kpa=base.normalisation.pressure_typical_peak_kpa, class_names=tuple(base.class_names))
    if ds.skipped:
        raise InvalidDataError(f"{data_dir}: a shot could not be read: {ds.skipped[0]}")
    w = make_windows(ds, list(range(len(ds.items))), base.normalisation, base.steps_per_window, modalities=base.modalities)
    hidden = _hidden_counts(base, w.x)
    fit = fit_prototype_readout(base.arrays["fc2.weight"], base.arrays["fc2.bias"], hidden, w.session, w.y,
                                steps=base.steps_per_window)
    arrays = {**base.arrays, "fc2.weight": fit.weight, "fc2.bias": fit.bias}
    prototype: dict[str, Any] = {
        "mix": fit.mix, "scale": fit.scale,
        "mix_scores": None if fit.mix_scores is None else {str(m): s for m, s in fit.mix_scores.items()},
        "mix_chosen_by": "the default (a class has one shot)" if fit.mix_scores is None else "leave one shot out on the shots",
        "hidden_windows": int(len(hidden))}
    adaptation = {
        "base_model": base.model_id, "shots_per_class": shots_per_class,
        "seed": seed, "mode": "prototype", "subject": subject, "subject_column": column, "data_dir": data_dir.name,
        "files": shots, "classes_without_shots": [name for name in base.class_names if not shots[name]],
        "normalisation": "the base model's", "normalisation_files": [],
        "prototype": prototype,
        "decision": "identity (the base's decision was fitted to its own readout)", "command": command,
    }
    card = {k: v for k, v in base.card.items() if k not in ("decision", "model_id", "weights_sha256")}
    # how the network itself answers its shots (its LIF readout saturates: the mix is exact only in currents)
    probe = SNNModel(arrays, {**card, "model_id": "probe"})
    shots_pred = session_predictions(probe, w, len(ds.items), seed=base.encoder_seed).argmax(1)
    prototype["shots_accuracy"] = float((shots_pred == ds.labels()).mean())
    new = save_model(out_dir, arrays, {**card, "model_id": "", "adaptation": adaptation})
    return new, {"adaptation": adaptation, "files": used}


def _hidden_counts(model: SNNModel, x: np.ndarray) -> np.ndarray:
    """(windows, 128) hidden spike counts of the model on normalised windows (rate coding seeded as inference)."""
    rng = np.random.default_rng(model.encoder_seed)
    parts = [model.infer(x[start:start + 256], rng=rng).hidden_spikes.sum(axis=1) for start in range(0, len(x), 256)]
    return np.concatenate(parts).astype(np.float64) if parts else np.zeros((0, 128))
