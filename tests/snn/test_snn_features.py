"""Preprocessing onto the model's step grid: streaming, rates, foreign layouts, absent modalities."""

from __future__ import annotations

import numpy as np
import pytest

from etouch_tools.errors import InvalidDataError, LayoutMismatchError
from etouch_tools.session.model import FrameBlock, SkinLayout
from etouch_tools.snn.features import ELECTROSTATIC, PRESSURE, TEMPERATURE, Normalisation, Preprocessor, windows_from_steps

STEP_NS = 125_000_000
NORM = Normalisation(pressure_floor_kpa=1.0, pressure_scale_kpa=60.0, pressure_knee_kpa=2.0, temperature_lo_c=0.0,
                     temperature_hi_c=2.0, electrostatic_lo=0.0, electrostatic_hi=1.0)


def frames(layout: SkinLayout, seconds: float, rate_hz: float, *, seed: int = 0, start_ns: int = 10**18) -> FrameBlock:
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = start_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)
    return FrameBlock(t, np.arange(n, dtype=np.uint64),
                      rng.gamma(1.0, 5.0, (n, layout.rows, layout.cols)).astype(np.float32),
                      (31 + rng.normal(0, 0.2, (n, layout.temperature_count))).astype(np.float32),
                      rng.random((n, layout.electrostatic_count)).astype(np.float32))


def prep(layout: SkinLayout, norm: Normalisation | None = NORM) -> Preprocessor:
    return Preprocessor(layout, STEP_NS, 25, norm)


def test_streaming_in_blocks_equals_all_at_once() -> None:
    lay = SkinLayout.canonical()
    block = frames(lay, 6.0, 200.0)
    whole, whole_t = prep(lay).features(block)
    p = prep(lay)
    parts = [p.features(block[a:b]) for a, b in ((0, 7), (7, 333), (333, 334), (334, 1200))]
    np.testing.assert_allclose(np.concatenate([f for f, _ in parts]), whole, atol=1e-6)
    np.testing.assert_array_equal(np.concatenate([t for _, t in parts]), whole_t)
    assert len(whole) == 48 and whole.dtype == np.float32 and whole.shape[1] == 192
    np.testing.assert_array_equal(np.diff(whole_t), STEP_NS)
    assert whole_t[0] == block.log_time_ns[0] + STEP_NS


def test_step_grid_comes_from_frame_times_whatever_the_rate() -> None:
    lay200 = SkinLayout.canonical()
    lay10 = SkinLayout(rows=12, cols=12, sample_rate_hz=10.0, sensor_model="slow", temperature_names=lay200.temperature_names,
                       electrostatic_names=lay200.electrostatic_names)
    ramp = lambda t_s: 5.0 + 20.0 * t_s  # noqa: E731 - pressure (kPa) rising linearly in time
    feats = {}
    for lay in (lay200, lay10):
        n = int(5 * lay.sample_rate_hz)
        t_s = np.arange(n) / lay.sample_rate_hz
        block = FrameBlock((10**18 + np.round(t_s * 1e9)).astype(np.int64), np.arange(n, dtype=np.uint64),
                           np.repeat(ramp(t_s)[:, None, None], 144, axis=1).reshape(n, 12, 12).astype(np.float32),
                           np.full((n, 24), 31.0, np.float32), np.full((n, 24), 0.5, np.float32))
        f, _ = prep(lay, None).raw_features(block)
        feats[lay.sample_rate_hz] = f
    n = min(len(f) for f in feats.values())
    assert n >= 38
    # A linear signal averaged over each step is the same whether sampled at 10 Hz or 200 Hz.
    np.testing.assert_allclose(feats[10.0][:n, PRESSURE], feats[200.0][:n, PRESSURE], rtol=1e-4)
    expected = ramp((np.arange(n) * 125 + 60) / 1000.0)  # step means of the ramp (5 ms sub-steps)
    np.testing.assert_allclose(feats[200.0][:n, 0], expected, rtol=1e-3)


def test_foreign_pressure_only_layout_is_resampled_and_absent_channels_silent() -> None:
    lay = SkinLayout(rows=19, cols=27, sample_rate_hz=10.0, sensor_model="foreign")
    p = prep(lay)
    assert any("19x27 -> 12x12" in n for n in p.notes)
    assert any("no temperature" in n for n in p.notes) and any("no electrostatic" in n for n in p.notes)
    f, _ = p.features(frames(lay, 5.0, 10.0))
    assert (f[:, TEMPERATURE] == 0).all() and (f[:, ELECTROSTATIC] == 0).all()
    assert (f[:, PRESSURE] > 0).any()


def test_present_channels_never_fall_silent() -> None:
    lay = SkinLayout.canonical()
    f, _ = prep(lay).features(frames(lay, 3.0, 200.0))
    assert f[:, TEMPERATURE].min() >= NORM.present_floor and f[:, ELECTROSTATIC].min() >= NORM.present_floor
    assert f.max() <= 1.0 and f.min() >= 0.0


def test_other_channel_counts_are_interpolated_and_said() -> None:
    lay = SkinLayout(rows=8, cols=8, sample_rate_hz=100.0, sensor_model="small", temperature_names=("a", "b", "c", "d"),
                     electrostatic_names=tuple("efgh"))
    p = prep(lay)
    assert any("temperature 4 -> 24" in n for n in p.notes) and any("8x8 -> 12x12" in n for n in p.notes)
    f, _ = p.features(frames(lay, 2.0, 100.0))
    assert f.shape[1] == 192 and len(f) >= 15


def test_bad_layouts_and_frames_are_refused() -> None:
    with pytest.raises(LayoutMismatchError):
        prep(SkinLayout(rows=0, cols=0, sample_rate_hz=10.0, sensor_model="none"))
    lay = SkinLayout.canonical()
    wrong = frames(SkinLayout(rows=4, cols=4, sample_rate_hz=200.0, sensor_model="x"), 1.0, 200.0)
    with pytest.raises(LayoutMismatchError):
        prep(lay).features(wrong)
    block = frames(lay, 1.0, 200.0)
    block.pressure_kpa[5, 0, 0] = np.nan
    with pytest.raises(InvalidDataError, match="NaN"):
        prep(lay).features(block)


def test_normalisation_round_trips_and_warming_is_relative() -> None:
    assert Normalisation.from_json(NORM.to_json()) == NORM
    lay = SkinLayout.canonical()
    block = frames(lay, 4.0, 200.0)
    block.temperature_c[:] = 29.0
    block.temperature_c[400:] = 31.0  # a warm hand arrives after 2 s
    raw, _ = prep(lay, None).raw_features(block)
    assert np.abs(raw[:10, TEMPERATURE]).max() < 1e-9  # resting temperature -> no warming
    assert raw[-1, TEMPERATURE].min() > 1.9


def test_short_recordings_are_padded_with_no_touch() -> None:
    f = np.full((10, 192), 0.5, np.float32)
    w = windows_from_steps(f, 40)
    assert w.shape == (1, 40, 192)
    assert (w[0, 10:, PRESSURE] == 0).all() and (w[0, 10:, TEMPERATURE] == 0.5).all()
    assert windows_from_steps(np.zeros((100, 192), np.float32), 40, hop_steps=20).shape == (4, 40, 192)


def test_uncalibrated_pressure_is_scaled_per_recording_and_calibrated_by_full_scale() -> None:
    base = dict(rows=12, cols=12, sample_rate_hz=200.0, sensor_model="adc", temperature_names=(), electrostatic_names=())
    block = frames(SkinLayout(**base), 3.0, 200.0)
    block.pressure_kpa[:] *= 40.0  # counts, not kPa
    raw_p = Preprocessor(SkinLayout(**base, pressure_unit="raw"), STEP_NS, 25, None, uncalibrated_peak_kpa=30.0)
    steps, _ = raw_p.raw_features(block)
    assert steps[:, PRESSURE].max() == pytest.approx(30.0) and any("per recording" in n for n in raw_p.notes)
    # Streaming gives the same result (the gain follows the running peak, causally).
    p2 = Preprocessor(SkinLayout(**base, pressure_unit="raw"), STEP_NS, 25, None, uncalibrated_peak_kpa=30.0)
    parts = np.concatenate([p2.raw_features(block[a:b])[0] for a, b in ((0, 100), (100, 600))])
    np.testing.assert_allclose(parts, steps, rtol=1e-6)
    cal = Preprocessor(SkinLayout(**base, pressure_unit="raw", pressure_full_scale=4000.0), STEP_NS, 25, None)
    cal_steps, _ = cal.raw_features(block)
    kpa, _ = Preprocessor(SkinLayout(**base), STEP_NS, 25, None).raw_features(block)
    np.testing.assert_allclose(cal_steps[:, PRESSURE], kpa[:, PRESSURE] * 200.0 / 4000.0, rtol=1e-6)


def test_augmentation_silences_absent_and_dropped_modalities_only() -> None:
    from etouch_tools.learn.training import TrainConfig, augment

    raw = np.zeros((64, 40, 192), np.float32)
    raw[:, :, PRESSURE] = 20.0
    raw[:, :, TEMPERATURE] = 0.5
    raw[:, :, ELECTROSTATIC] = 0.5
    present = np.ones((64, 2), bool)
    present[:8, 0] = False  # no temperature on these skins
    rng = np.random.default_rng(0)
    x = augment(raw, present, TrainConfig(modality_dropout=0.25), rng, NORM)
    temp_on = (x[:, :, TEMPERATURE] > 0).all(axis=(1, 2))
    assert not temp_on[:8].any()  # absent stays absent
    assert 0.5 < temp_on[8:].mean() < 0.95  # about 75 % kept
    assert (x[temp_on][:, :, TEMPERATURE] >= NORM.present_floor).all()  # present never falls silent
    both = augment(raw, present, TrainConfig(modality_dropout=0.0, pressure_only_prob=1.0), rng, NORM)
    assert (both[:, :, 144:] == 0).all() and (both[:, :, PRESSURE] > 0).all()


def test_absent_modalities_never_fire_in_the_model() -> None:
    from etouch_tools.snn import load_model

    model = load_model(None)
    lay = SkinLayout(rows=19, cols=27, sample_rate_hz=10.0, sensor_model="pressure-only")
    p = model.preprocessor(lay)
    f, _ = p.features(frames(lay, 5.0, 10.0))
    out = model.infer(windows_from_steps(f, model.steps_per_window))
    # temperature and electrostatic inputs (144-191) stay silent; pressure levels and its ON/OFF events fire
    assert not out.input_spikes[:, :, 144:192].any() and out.input_spikes[:, :, :144].any()
    assert model.n_inputs == 480 and out.input_spikes[:, :, 192:].any()
