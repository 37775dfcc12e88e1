"""Scoring a model on labelled sessions, beside the paper's figures and a summary-feature baseline."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.config import option
from etouch_tools.errors import InvalidDataError
from etouch_tools.learn import metrics, touch_features
from etouch_tools.learn.dataset import Dataset, assign_splits, group_blocks, load_dataset
from etouch_tools.snn.model import SNNModel
from etouch_tools.learn.training import make_windows, session_predictions

EVAL_SPLITS = ("test", "val", "train", "all")
_SEED_HELP = "Rate-coding seed; default: the model's encoder seed."


@dataclass(frozen=True)
class EvaluateConfig:
    """Which sessions are scored, how: `evaluate`'s defaults (and the command's options)."""

    split: str = option("test", "test, val, train (from the manifest / the model's training split) or all.")
    seed: int | None = option(None, _SEED_HELP)
    by_column: str | None = option(None, "Break results down by this manifest column (e.g. gesture).")


@dataclass(frozen=True)
class CalibrateConfig:
    """What the decision is fitted on: `calibrate`'s defaults (and the command's options)."""

    split: str = option("all", "Sessions to fit on: all, or test, val, train of the manifest.")
    unsure_wrong_share: float = option(0.5, "Share of the fitting windows' wrong answers that the unsure margin makes "
                                            "unsure (0: never unsure).", min=0.0, max=0.99)
    capture_like: bool = option(False, "Also fit on one window per session as a segmented raw capture of a pressure-only "
                                       "sensor shows it (one touch from its onset, padded, uncalibrated scaling): for "
                                       "models meant for short captures of other sensors.")
    seed: int | None = option(None, _SEED_HELP)


def evaluate(model: SNNModel, data_dir: Path | str, *, split: str = EvaluateConfig.split,
             seed: int | None = EvaluateConfig.seed, by_column: str | None = EvaluateConfig.by_column, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Scores of `model` on one split of a dataset (session level: mean window probabilities)."""
    if split not in EVAL_SPLITS:
        raise InvalidDataError(f"unknown split {split!r} (one of {', '.join(EVAL_SPLITS)})")
    ds = load_dataset(data_dir, step_ns=model.step_ns, sub_steps=model.sub_steps,
                      uncalibrated_peak_kpa=model.normalisation.pressure_typical_peak_kpa, progress=progress,
                      class_names=model.class_names)
    splits = _splits(model, ds)
    idx = list(range(len(ds.items))) if split == "all" else splits[split]
    if not idx:
        raise InvalidDataError(f"{data_dir}: the {split} split is empty (use --split all for sessions without a split)")
    if by_column and by_column not in ds.columns:
        raise InvalidDataError(f"{data_dir}: manifest has no column {by_column!r} (columns: {', '.join(ds.columns)})")
    seed = model.encoder_seed if seed is None else seed
    windows = make_windows(ds, idx, model.normalisation, model.steps_per_window, modalities=model.modalities)
    probs = session_predictions(model, windows, len(idx), seed=seed)
    y_true, y_pred = ds.labels()[idx], probs.argmax(1)
    report = metrics.scores(y_true, y_pred, ds.class_names)
    report.update({
        "model_id": model.model_id, "weights_sha256": model.weights_sha256, "data_dir": str(data_dir),
        "decision": model.decision.to_json(),
        "split": split, "encoder_seed": seed, "sessions": len(idx), "skipped": ds.skipped,
        "label_notes": list(ds.notes),
        "chance": 1.0 / len(ds.class_names),
        "paper": {"per_class_accuracy": metrics.PAPER_ACCURACY, "f1_range": list(metrics.PAPER_F1_RANGE)},
        "notes": sorted({n for i in idx for n in ds.items[i].notes}),
    })
    report["baseline"] = _baseline(ds, splits, idx, split, model.step_ns / 1e9)
    if by_column:
        report["by_column"] = {"column": by_column, "groups": _by_column(ds, idx, y_pred, by_column)}
    return report


def calibrate(model: SNNModel, data_dir: Path | str, *, split: str = CalibrateConfig.split,
              seed: int | None = CalibrateConfig.seed, unsure_wrong_share: float = CalibrateConfig.unsure_wrong_share,
              capture_like: bool = CalibrateConfig.capture_like,
              progress: Callable[[int, int], None] | None = None) -> tuple[SNNModel, dict[str, Any]]:
    """`model` with its decision (snn/decision.py) fitted on the windows of one split of a dataset
    it was not trained on (its classes; other labels skipped). `capture_like`: each session also
    gives one window as a segmented raw capture of a pressure-only sensor shows it
    (snn/capturelike.capture_windows), so the decision is fitted for both kinds of recording.
    Returns (model, the fit's report)."""
    from etouch_tools.learn.capturelike import capture_windows
    from etouch_tools.learn.training import Windows, fitted_decision

    if split not in EVAL_SPLITS:
        raise InvalidDataError(f"unknown split {split!r} (one of {', '.join(EVAL_SPLITS)})")
    ds = load_dataset(data_dir, step_ns=model.step_ns, sub_steps=model.sub_steps,
                      uncalibrated_peak_kpa=model.normalisation.pressure_typical_peak_kpa, progress=progress,
                      class_names=model.class_names)
    idx = list(range(len(ds.items))) if split == "all" else _splits(model, ds)[split]
    if not idx:
        raise InvalidDataError(f"{data_dir}: the {split} split is empty (use --split all for sessions without a split)")
    if ds.manifest_sha256 and ds.manifest_sha256 == (model.card.get("data") or {}).get("manifest_sha256") and split in ("all", "train"):
        raise InvalidDataError(f"{data_dir}: the model was trained on these sessions; calibrate on sessions it never saw "
                               "(another dataset, or --split val/test of its own)")
    windows = make_windows(ds, idx, model.normalisation, model.steps_per_window, modalities=model.modalities)
    seed = model.encoder_seed if seed is None else seed
    what = f"{split} split of {Path(data_dir).name} ({len(idx)} sessions)"
    if capture_like:
        x, kept = capture_windows([ds.items[i].raw for i in idx], model.steps_per_window, norm=model.normalisation,
                                  reference_kpa=model.normalisation.pressure_typical_peak_kpa,
                                  rng=np.random.default_rng([seed, 0xCA97]), step_s=model.step_ns / 1e9,
                                  step_peaks_by_session=[ds.items[i].step_peaks_kpa for i in idx])
        y = ds.labels()[idx][kept] if len(kept) else np.zeros(0, int)
        windows = Windows(np.concatenate([windows.x, x]), np.concatenate([windows.y, y]),
                          np.concatenate([windows.session, kept]), np.concatenate([windows.present, np.zeros((len(y), 2), bool)]))
        what += f", with {len(y)} capture-like windows"
    calibrated = fitted_decision(model, windows, seed=seed, unsure_wrong_share=unsure_wrong_share, data=what)
    fit = dict(calibrated.card["decision"]["fit"], skipped=list(ds.skipped), label_notes=list(ds.notes))
    return calibrated, fit


def _splits(model: SNNModel, ds: Dataset) -> dict[str, list[int]]:
    """The split the model was trained with when this is its training data; else the manifest's."""
    data = model.card.get("data") or {}
    training = (model.card.get("training") or {}).get("config") or {}
    if ds.manifest_sha256 and data.get("manifest_sha256") == ds.manifest_sha256:
        return assign_splits(ds, mode=training.get("split", "manifest"), seed=int(training.get("seed", 0)))
    return assign_splits(ds, mode="manifest", seed=0)


def _baseline(ds: Dataset, splits: dict[str, list[int]], idx: list[int], split: str, step_s: float) -> dict[str, Any]:
    """The summary-feature baseline (`metrics.baseline_predict`): fit on the train split and score
    the same sessions; for `all` (or when evaluating train), 5-fold cross-validation grouped by
    subject (`group_blocks`; by session when fewer than 5 subjects)."""
    labels, n_classes = ds.labels(), len(ds.class_names)
    x = touch_features.feature_matrix([it.raw for it in ds.items], step_s=step_s)
    if split in ("test", "val") and splits["train"]:
        out = metrics.scores(labels[idx], metrics.baseline_predict(x[splits["train"]], labels[splits["train"]], x[idx],
                                                                   n_classes=n_classes), ds.class_names)
        out["protocol"] = "fit on the train split, scored on the same sessions as the model"
        return out
    subjects = {ds.items[i].subject for i in idx}
    block = group_blocks(subjects, 5, seed=0) if len(subjects) >= 5 else None
    fold = np.array([block[ds.items[i].subject] if block else k % 5 for k, i in enumerate(idx)])
    pred = np.zeros(len(idx), int)
    x, y = x[idx], labels[idx]
    for f in range(5):
        test = fold == f
        if test.any() and (~test).any():
            pred[test] = metrics.baseline_predict(x[~test], y[~test], x[test], n_classes=n_classes)
    out = metrics.scores(y, pred, ds.class_names)
    out["protocol"] = "5-fold cross-validation on the evaluated sessions" + (" grouped by subject" if block else "")
    return out


def _by_column(ds: Dataset, idx: list[int], y_pred: np.ndarray, column: str) -> dict[str, Any]:
    groups: dict[str, dict[str, Any]] = {}
    for k, i in enumerate(idx):
        it = ds.items[i]
        g = groups.setdefault(it.columns.get(column, ""), {"n": 0, "correct": 0, "label": it.label,
                                                            "predicted": {c: 0 for c in ds.class_names}})
        g["n"] += 1
        g["correct"] += int(y_pred[k] == ds.class_id(it.label))
        g["predicted"][ds.class_names[y_pred[k]]] += 1
        if g["label"] != it.label:
            g["label"] = "mixed"
    for g in groups.values():
        g["accuracy"] = g["correct"] / g["n"]
    return dict(sorted(groups.items()))
