"""Training windows like real captures: one touch from its onset, uncalibrated pressure scaling."""

from __future__ import annotations

import numpy as np

from etouch_tools.learn.capturelike import TouchCropper, as_uncalibrated, capture_like, touch_spans
from etouch_tools.snn.features import PRESSURE
from etouch_tools.learn.training import TrainConfig


def _session(touches: list[tuple[int, int]], *, steps: int = 40, kpa: float = 20.0) -> np.ndarray:
    raw = np.zeros((steps, 192), np.float32)
    raw[:, 150] = 1.5  # a temperature channel holds its value
    for a, b in touches:
        raw[a:b, 10:14] = kpa
    return raw


def test_touch_spans_find_each_touch() -> None:
    assert touch_spans(_session([(3, 6), (20, 30)]), 0.0) == [(3, 6), (20, 30)]
    assert touch_spans(_session([]), 0.0) == []


def test_a_crop_is_one_touch_from_its_onset_then_no_touch() -> None:
    cropper = TouchCropper([_session([(3, 6), (20, 30)]), _session([])], 40, floor_kpa=0.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = cropper.window(0, rng)
        load = w[:, PRESSURE].sum(axis=1)
        on = np.flatnonzero(load > 0)
        assert w.shape == (40, 192)
        assert on[0] <= 2 and len(on) in (3, 10)  # onset within the lead-in, one whole touch
        assert not load[on[-1] + 1:].any()  # then padding without pressure
        assert np.all(w[:, 150] == 1.5)  # other modalities hold their value
    assert cropper.window(1, rng) is None


def test_uncalibrated_scaling_maps_the_window_peak_to_the_reference_with_one_gain() -> None:
    raw = _session([(5, 10)], kpa=80.0)
    raw[12:15, 20] = 160.0
    out = as_uncalibrated(raw, 30.0)
    assert np.allclose(out[12:15, 20], 30.0)  # the window's peak maps to the reference
    assert np.allclose(out[5:10, 10:14], 15.0)  # an earlier, weaker touch by the same gain (as import scales a capture)
    assert np.allclose(out[:, 150], 1.5)  # only pressure is scaled


def test_options_default_off() -> None:
    cfg = TrainConfig()
    assert cfg.touch_crop_prob == 0.0 and cfg.uncalibrated_prob == 0.0


def test_capture_like_changes_only_the_drawn_windows_and_draws_nothing_when_off() -> None:
    sessions = [_session([(3, 6), (20, 30)]), _session([(10, 12)])]
    cropper = TouchCropper(sessions, 40, floor_kpa=0.0)
    batch = np.stack([sessions[0], sessions[1], sessions[0]])
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    same = batch.copy()
    capture_like(same, np.array([0, 1, 0]), rng, cropper=cropper, crop_prob=0.0, uncalibrated_prob=0.0, reference_kpa=30.0)
    assert np.array_equal(same, batch) and rng.bit_generator.state == state
    capture_like(batch, np.array([0, 1, 0]), rng, cropper=cropper, crop_prob=1.0, uncalibrated_prob=1.0, reference_kpa=30.0)
    assert np.allclose(batch[:, :, PRESSURE].max(axis=(1, 2)), 30.0)  # every window: its peak at the reference
    assert all(len(touch_spans(w, 0.0)) == 1 for w in batch)  # and one touch
