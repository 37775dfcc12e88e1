"""Named training recipes: `train --preset NAME` and `study --recipe NAME`.

A recipe is a dict of TrainConfig overrides; adding one is one entry in RECIPES (a recipe fitted
to each fold's data is a function of the training captures' durations instead). `paper` names
every TrainConfig field (a test checks it), so it stays the paper's network when the defaults
move: 192 -> 128 LIF -> 4 LIF, rate coding (spike iff U[0,1) < feature, per input per step),
cross-entropy on output spike counts, Adam at lr 1e-3, a stratified 70/15/15 split, and none of
the augmentation the paper does not describe. The paper gives neither a time step nor a window
length beyond "5 s at 200 Hz"; the 125-ms step x 40 (one 5-s window) is this project's choice.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.snn.training import TrainConfig

PAPER: dict[str, Any] = {
    "step_ms": 125.0, "sub_steps": 25, "steps_per_window": 40,
    "epochs": 120, "batch_size": 32, "lr": 1e-3, "patience": 20, "seed": 0,
    "noise_std": 0.0, "pressure_gain_jitter": 0.0, "modality_dropout": 0.0, "pressure_only_prob": 0.0,
    "splice_prob": 0.0, "encoder_seed": 0, "split": "stratified", "pressure_scale_quantile": 0.99,
    "val_encodings": 3, "pressure_knee_kpa": 0.0, "flip_prob": 0.0, "max_shift_taxels": 0, "zoom_prob": 0.0,
    "val_pressure_only_weight": 0.0, "warmth_prob": 0.0, "warmth_max_c": 3.0, "warmth_cool_tau_s": 1 / 0.06,
    "touch_crop_prob": 0.0, "uncalibrated_prob": 0.0, "encoder": "rate", "delta_threshold": 0.05, "class_weighted": False,
}

def fitted_window(train_durations_s: list[float], *, steps: int = TrainConfig.steps_per_window) -> dict[str, Any]:
    """The window spans the median training capture (labels unused) in `steps` steps: the step a
    multiple of 5 ms, sub-steps of 5 ms (short captures are not padded with seconds of rest)."""
    step_ms = max(5.0, 5.0 * round(float(np.median(train_durations_s)) * 1000 / steps / 5.0))
    return {"step_ms": step_ms, "sub_steps": int(step_ms // 5), "steps_per_window": steps}


# ON/OFF events of pressure changes beside the rate code, classes weighted alike, and the skin
# mirrored and shifted by a taxel (people touch anywhere on it, with either hand).
DELTA = {"encoder": "rate+delta", "class_weighted": True, "flip_prob": 0.5, "max_shift_taxels": 1}


def delta_fitted(train_durations_s: list[float]) -> dict[str, Any]:
    """`delta` with the window fitted to the median training capture in 20 steps (coarser steps
    than fitted-window's 40: fewer, surer events)."""
    return {**fitted_window(train_durations_s, steps=20), **DELTA}


RECIPES: dict[str, dict[str, Any] | Callable[[list[float]], dict[str, Any]]] = {
    "default": {},  # TrainConfig's defaults, whatever they are today
    "paper": PAPER,
    # The shipped model's recipe (its card's training config; tests/test_study.py checks they agree).
    "shipped": {"warmth_prob": 0.3, "flip_prob": 0.5, "max_shift_taxels": 1, "epochs": 200, "patience": 40,
                "encoder": "rate+delta"},
    "fitted-window": fitted_window,
    # Windows like segmented raw captures (docs/calibration.md): one touch from its onset, uncalibrated scaling.
    "capture-like": {"touch_crop_prob": 0.5, "uncalibrated_prob": 1.0},
    "delta": DELTA,
    "delta-fitted": delta_fitted,
}

DESCRIPTIONS = {
    "default": "train's defaults",
    "paper": "the paper's 192-128-4 rate-coded LIF network, no augmentation",
    "shipped": "train's defaults with --warmth-prob 0.3 --flip-prob 0.5 --max-shift-taxels 1 --epochs 200 --patience 40 --encoder rate+delta (how the shipped model was trained)",
    "fitted-window": "train's defaults with the window fitted to the median training capture (per fold)",
    "capture-like": "train's defaults with --touch-crop-prob 0.5 --uncalibrated-prob 1.0 (windows like segmented raw captures)",
    "delta": "train's defaults with --encoder rate+delta --class-weighted --flip-prob 0.5 --max-shift-taxels 1 (ON/OFF pressure events beside the rate code)",
    "delta-fitted": "delta, with the window fitted to the median training capture in 20 steps (per fold)",
}


def recipe_config(name: str, *, train_durations_s: list[float] | None = None, **overrides: Any) -> TrainConfig:
    """TrainConfig of a named recipe, then `overrides` (e.g. seed, epochs) on top. A recipe fitted
    per fold needs the durations of the fold's training captures."""
    if name not in RECIPES:
        raise InvalidDataError(f"unknown recipe {name!r} (known: {', '.join(RECIPES)})")
    recipe = RECIPES[name]
    if callable(recipe):
        if not train_durations_s:
            raise InvalidDataError(f"recipe {name!r} is fitted to each fold's training data: use it with `study`")
        recipe = recipe(train_durations_s)
    known = {f.name for f in fields(TrainConfig)}
    values = {**recipe, **overrides}
    unknown = sorted(set(values) - known)
    if unknown:
        raise InvalidDataError(f"recipe {name!r}: no training setting {', '.join(unknown)}")
    return TrainConfig(**values)
