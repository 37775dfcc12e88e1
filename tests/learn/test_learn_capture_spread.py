"""Capture-like crops that vary as much as real touch (issue 23 item 5): the spread measured on
real-calib, the jitters applied to crops only, and selection on capture-like validation windows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.learn.capturelike import (CAPTURE_LOG_SPREAD, TouchCropper, capture_like, spread_pressure,
                                            spread_shape, touch_spans)
from etouch_tools.learn.training import TrainConfig, capture_like_validation
from etouch_tools.snn.features import PRESSURE
from etouch_tools.synth.calibration import STATS, Trial, missing_log_spread, within_class_spread


def _session(touches: list[tuple[int, int]], *, steps: int = 40, kpa: float = 20.0) -> np.ndarray:
    raw = np.zeros((steps, 192), np.float32)
    for a, b in touches:
        raw[a:b, 50:54] = kpa
        raw[a:b, 62:66] = kpa  # a 2 x 4 footprint in rows 4-5
    return raw


def _trials(ratio: float, *, people: int = 3, per: int = 9) -> list[Trial]:
    """Each person's trials of each class spread evenly in log over [1, ratio^2]: interquartile ratio `ratio`."""
    out = []
    for p in range(people):
        for label in ("stress", "comfort"):
            for v in np.exp(np.linspace(0.0, 2 * np.log(ratio), per)):
                out.append(Trial(f"p{p}", label, {s: float(v) * (p + 1) for s in STATS}))
    return out


def test_within_class_spread_is_the_interquartile_ratio_whatever_the_unit() -> None:
    spread = within_class_spread(_trials(3.0))
    assert spread["mean_touch_s"] == pytest.approx(3.0, rel=1e-6)  # each person's scale (p + 1) cancels
    assert within_class_spread(_trials(1.0))["contact_area"] == pytest.approx(1.0)
    few = [Trial("p", "stress", {"mean_touch_s": 1.0}), Trial("p", "stress", {"mean_touch_s": 5.0})]
    assert np.isnan(within_class_spread(few)["mean_touch_s"])  # fewer than 3 trials: no estimate


def test_missing_spread_adds_in_quadrature_and_is_never_negative() -> None:
    out = missing_log_spread({"mean_touch_s": float(np.exp(0.5)), "contact_area": 1.2},
                             {"mean_touch_s": float(np.exp(0.3)), "contact_area": 2.0})
    assert out["mean_touch_s"] == pytest.approx(0.4)  # sqrt(0.5^2 - 0.3^2)
    assert out["contact_area"] == 0.0  # synthetic already varies more


@pytest.mark.shared_data("real-calib")
def test_the_capture_spread_constants_are_what_real_calib_measures() -> None:
    from tests.conftest import shared_data_path
    from etouch_tools.synth.calibration import calib_trials, synthetic_trials

    real = [within_class_spread(calib_trials(shared_data_path("real-calib"), robot)) for robot in ("icub", "pepper")]
    narrower = {s: min(r[s] for r in real) for s in STATS}
    synthetic = within_class_spread(synthetic_trials(seed=1, per_class=40, subjects=12))
    missing = missing_log_spread(narrower, synthetic)
    assert missing["mean_touch_s"] == pytest.approx(CAPTURE_LOG_SPREAD["duration"], abs=0.01)
    assert missing["contact_area"] == pytest.approx(CAPTURE_LOG_SPREAD["area"], abs=0.01)
    assert missing["mean_pressure"] == pytest.approx(CAPTURE_LOG_SPREAD["pressure"], abs=0.01)


def test_spread_shape_keeps_the_onset_and_changes_duration_and_footprint() -> None:
    crop = _session([(0, 8)])
    rng = np.random.default_rng(4)
    lengths, areas = set(), set()
    for _ in range(40):
        out = spread_shape(crop, rng, spread=1.0)
        load = out[:, PRESSURE].sum(axis=1)
        on = np.flatnonzero(load > 0.5)
        assert on[0] == 0  # the touch still starts the window
        assert not out[on[-1] + 2:, PRESSURE].any()  # beyond the touch: no touch, never the rest value
        lengths.add(len(on))
        areas.add(int((out[on[0], PRESSURE] > 1.0).sum()))
    assert min(lengths) <= 4 and max(lengths) >= 14  # played up to 3.6x faster and slower
    assert len(areas) >= 3  # footprints grow and shrink
    assert np.allclose(spread_shape(crop, np.random.default_rng(4), spread=1e-12), crop, atol=1e-4)  # no spread: as cut


def test_spread_pressure_is_one_gain_within_the_measured_range() -> None:
    crop = _session([(0, 8)])
    rng = np.random.default_rng(5)
    gains = []
    for _ in range(50):
        out = spread_pressure(crop, rng, spread=1.0)
        g = out[0, 50] / crop[0, 50]
        assert np.allclose(out[:, PRESSURE], crop[:, PRESSURE] * g)  # one gain; no touch stays 0
        gains.append(g)
    assert np.exp(-CAPTURE_LOG_SPREAD["pressure"]) - 1e-6 <= min(gains) and max(gains) <= np.exp(CAPTURE_LOG_SPREAD["pressure"]) + 1e-6
    assert min(gains) < 0.8 and max(gains) > 1.25


def test_spread_touches_only_the_crops_and_draws_nothing_when_off() -> None:
    sessions = [_session([(3, 9), (20, 30)]), _session([(10, 14)])]
    cropper = TouchCropper(sessions, 40, floor_kpa=0.0)
    batch = np.stack([sessions[0], sessions[1]])
    a, b = batch.copy(), batch.copy()
    capture_like(a, np.array([0, 1]), np.random.default_rng(2), cropper=cropper, crop_prob=1.0, uncalibrated_prob=0.0,
                 reference_kpa=30.0)
    capture_like(b, np.array([0, 1]), np.random.default_rng(2), cropper=cropper, crop_prob=1.0, uncalibrated_prob=0.0,
                 reference_kpa=30.0, spread=0.0)
    assert np.array_equal(a, b)  # spread 0 is the cropper as before, draw for draw
    whole = batch.copy()
    capture_like(whole, np.array([0, 1]), np.random.default_rng(2), cropper=cropper, crop_prob=0.0, uncalibrated_prob=0.0,
                 reference_kpa=30.0, spread=1.0)
    assert np.array_equal(whole, batch)  # windows that are not crops are left alone
    spread = batch.copy()
    capture_like(spread, np.array([0, 1]), np.random.default_rng(2), cropper=cropper, crop_prob=1.0, uncalibrated_prob=1.0,
                 reference_kpa=30.0, spread=1.0)
    assert not np.array_equal(spread, a)
    assert all(len(touch_spans(w, 0.0)) == 1 for w in spread)  # still one touch each


def test_new_options_default_off_and_have_help() -> None:
    cfg = TrainConfig()
    assert cfg.capture_spread == 0.0 and cfg.val_capture_like_weight == 0.0
    help_of = {f.name: f.metadata.get("help", "") for f in dataclasses.fields(TrainConfig)}
    assert "real-calib" in help_of["capture_spread"] and "validation" in help_of["val_capture_like_weight"]


def test_capture_like_validation_gives_one_crop_per_session_with_a_touch() -> None:
    from etouch_tools.learn.dataset import Dataset, Item
    from etouch_tools.snn.features import Normalisation

    raws = [_session([(3, 9)]), _session([]), _session([(5, 7), (20, 25)], kpa=40.0)]
    items = [Item(f"s{k}.mcap", Path(f"s{k}.mcap"), label, "p", {}, raw) for k, (raw, label)
             in enumerate(zip(raws, ("stress", "neutral", "comfort")))]
    ds = Dataset(Path("."), items, "", ["file", "label"])
    norm = Normalisation(0.0, 40.0, 0.0, 0.0, 1.0, 0.0, 1.0, pressure_typical_peak_kpa=30.0)
    w = capture_like_validation(ds, [0, 1, 2], norm, 40, seed=0, step_s=0.125)
    assert w is not None and list(w.y) == [0, 2] and list(w.session) == [0, 1]  # the session without a touch gives none
    assert np.allclose(w.x[:, :, PRESSURE].max(axis=(1, 2)), 30.0 / 40.0)  # each scaled like an uncalibrated capture
    assert not w.present.any()  # pressure only
    assert capture_like_validation(ds, [1], norm, 40, seed=0, step_s=0.125) is None


@pytest.mark.slow
def test_capture_like_selection_is_recorded_per_epoch(tmp_path: Path) -> None:
    from etouch_tools.learn.training import train
    from etouch_tools.synth.dataset import write_dataset

    data = tmp_path / "data"
    write_dataset(data, seed=5, per_class=6, subjects=4)
    cfg = TrainConfig(epochs=2, seed=3, touch_crop_prob=0.5, capture_spread=1.0, val_capture_like_weight=0.5)
    _, report = train(data, cfg, out_dir=tmp_path / "m")
    card = json.loads((tmp_path / "m" / "model.json").read_text())["training"]
    for row in card["history"]:
        mixed = 0.5 * row["val_acc_mixed"] + 0.5 * row["val_acc_capture_like"]
        assert row["val_acc"] == pytest.approx(mixed)  # the selection score is the weighted mix
    assert card["config"]["capture_spread"] == 1.0
