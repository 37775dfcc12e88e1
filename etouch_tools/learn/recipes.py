"""Named training recipes: `train --preset NAME` and `study --recipe NAME`.

A recipe is a dict of TrainConfig overrides; adding one is one entry in RECIPES. `paper` names
every TrainConfig field (a test checks it), so it stays the paper's network when the defaults
move: 192 -> 128 LIF -> 4 LIF, rate coding (spike iff U[0,1) < feature, per input per step),
cross-entropy on output spike counts, Adam at lr 1e-3, a stratified 70/15/15 split, 5-s windows
whatever the sessions' length, and none of the augmentation the paper does not describe. The
paper gives neither a time step nor a window length beyond "5 s at 200 Hz"; the 125-ms step x 40
(one 5-s window) is this project's choice.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from etouch_tools.errors import InvalidDataError
from etouch_tools.learn.training import TrainConfig

PAPER: dict[str, Any] = {
    "step_ms": 125.0, "sub_steps": 25, "steps_per_window": 40,
    "epochs": 120, "batch_size": 32, "lr": 1e-3, "patience": 20, "seed": 0,
    "noise_std": 0.0, "pressure_gain_jitter": 0.0, "modality_dropout": 0.0, "pressure_only_prob": 0.0,
    "splice_prob": 0.0, "encoder_seed": 0, "split": "stratified", "pressure_scale_quantile": 0.99,
    "val_encodings": 3, "pressure_knee_kpa": 0.0, "flip_prob": 0.0, "max_shift_taxels": 0, "zoom_prob": 0.0,
    "val_pressure_only_weight": 0.0, "warmth_prob": 0.0, "warmth_max_c": 3.0, "warmth_cool_tau_s": 1 / 0.06,
    "touch_crop_prob": 0.0, "uncalibrated_prob": 0.0, "encoder": "rate", "delta_threshold": 0.05, "class_weighted": False,
    "fit_window_steps": 0, "label_smoothing": 0.0, "weight_decay": 0.0,
    "norm_per": "", "rate_jitter": 0.0, "warp_scale": 0.0, "warp_rotate_deg": 0.0, "taxel_gain_jitter": 0.0,
    "norm_per_typical": False, "val_capture_like_weight": 0.0, "capture_spread": 0.0, "delta_noise_z": 0.0,
}

# train's defaults before the ON/OFF events: the rate code alone, 5-s windows, no class weights, flips or shifts.
RATE = {"encoder": "rate", "class_weighted": False, "flip_prob": 0.0, "max_shift_taxels": 0, "fit_window_steps": 0}

PEOPLE_AUG = {"rate_jitter": 0.3, "warp_scale": 0.15, "warp_rotate_deg": 15.0, "taxel_gain_jitter": 0.2,
              "pressure_gain_jitter": 0.3}

NOISY_PAD = {"delta_noise_z": 3.0, "flip_prob": 0.0, "max_shift_taxels": 0}

RECIPES: dict[str, dict[str, Any]] = {
    "default": {},  # TrainConfig's defaults, whatever they are today
    "paper": PAPER,
    # The shipped model's recipe (its card's training config; tests/study/test_study.py checks they agree).
    # Trained on 5-s sessions, so the window was never fitted.
    "shipped": {"warmth_prob": 0.3, "epochs": 200, "patience": 40, "class_weighted": False},
    "5s-window": {"fit_window_steps": 0},
    "rate": RATE,
    "rate-fitted": {**RATE, "fit_window_steps": 40},
    # Windows like segmented raw captures (docs/calibration.md): one touch from its onset, uncalibrated scaling.
    "capture-like": {"touch_crop_prob": 0.5, "uncalibrated_prob": 1.0},
    # issue 23 item 5: the shipped recipe with crops as varied as real-calib's touch (docs/calibration.md: c5 there)
    "shipped-capture": {"warmth_prob": 0.3, "epochs": 120, "patience": 30, "class_weighted": False,
                        "touch_crop_prob": 0.5, "uncalibrated_prob": 0.5, "pressure_only_prob": 0.3, "capture_spread": 1.0,
                        "val_capture_like_weight": 0.5, "rate_jitter": 1.0, "zoom_prob": 0.3},
    # Across people (issue 23): each person's touch normalised with their own fit (learn/person_norm.py);
    # augmentation across people: rate, hand size and angle, a sensor's uneven gain, a wider gain range.
    "person-norm": {"norm_per": "subject"},
    "person-norm-peak": {"norm_per": "subject", "norm_per_typical": True},  # a saturating pad: scale by a typical touch
    "people-aug": PEOPLE_AUG,
    "person-norm+aug": {**PEOPLE_AUG, "norm_per": "subject"},
    # issue 23: the numbers the feature references see (load, area, centroid, speed) as spike inputs too
    "global": {"encoder": "rate+delta+global"},
    # A small noisy pad (issue 23, ShearSense August): ON/OFF events only for changes above its noise (z = 3),
    # and no mirrored or shifted images (they move the pad's fixed per-taxel noise pattern; docs/study.md)
    "noisy-pad": NOISY_PAD,
    "noisy-pad-global": {**NOISY_PAD, "encoder": "rate+delta+global"},
}

DESCRIPTIONS = {
    "default": "train's defaults (rate code + ON/OFF events, classes weighted alike, flips and shifts, window fitted to short sessions in 20 steps)",
    "paper": "the paper's 192-128-4 rate-coded LIF network, no augmentation",
    "shipped": "train's defaults with --warmth-prob 0.3 --epochs 200 --patience 40 --no-class-weighted (how the shipped model was trained)",
    "5s-window": "train's defaults with --fit-window-steps 0 (5-s windows whatever the sessions' length)",
    "rate": "the rate code alone, 5-s windows, no class weights, flips or shifts (train's defaults before the ON/OFF events)",
    "rate-fitted": "rate with the window fitted to short sessions in 40 steps",
    "capture-like": "train's defaults with --touch-crop-prob 0.5 --uncalibrated-prob 1.0 (windows like segmented raw captures)",
    "shipped-capture": "shipped with --epochs 120 --patience 30, crops (0.5) scaled as uncalibrated captures (0.5) and jittered "
                       "by real-calib's within-class spread (--capture-spread 1), pressure-only windows (0.3), selection half on "
                       "capture-like crops, rate up to 2x either way, zoom 0.3",
    "person-norm": "train's defaults with each subject's touch normalised by its own fit, labels unused (held-out people: "
                   "fitted on their own touch, transductive)",
    "people-aug": "train's defaults with augmentation across people: rate up to 1.3x either way, hand scaled up to 16 % per "
                  "axis and turned up to 15 degrees, a smooth taxel gain within 20 %, pressure gain within 30 %",
    "person-norm-peak": "person-norm with each person's pressure scale set by their median touch peak (relative to the "
                        "training part's), not the 99 % quantile of steps' peaks",
    "person-norm+aug": "person-norm and people-aug together",
    "noisy-pad": "train's defaults with the ON/OFF threshold at least 3 x the pad's step-change noise (delta_noise_z 3; "
                 "measured on the training sessions, 1.4826 x the median change; a quiet pad keeps 0.05), no flips or shifts",
    "noisy-pad-global": "noisy-pad with the global channels of `global` (600 inputs)",
    "global": "train's defaults with --encoder rate+delta+global (plus 120 population-coded global channels: total load, "
              "contact area, centroid row and column, centroid speed and their rises and falls; 600 inputs)",
}


def recipe_config(name: str, **overrides: Any) -> TrainConfig:
    """TrainConfig of a named recipe, then `overrides` (e.g. seed, epochs) on top."""
    if name not in RECIPES:
        raise InvalidDataError(f"unknown recipe {name!r} (known: {', '.join(RECIPES)})")
    known = {f.name for f in fields(TrainConfig)}
    values = {**RECIPES[name], **overrides}
    unknown = sorted(set(values) - known)
    if unknown:
        raise InvalidDataError(f"recipe {name!r}: no training setting {', '.join(unknown)}")
    return TrainConfig(**values)
