"""Properties of resampling a foreign skin onto the canonical one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etouch_tools.errors import InvalidDataError
from etouch_tools.snn.resample import (
    TimeResampler,
    area_weights,
    resample_channels,
    resample_grid,
    resample_times,
)

grid_sizes = st.integers(min_value=1, max_value=40)


@settings(max_examples=60, deadline=None)
@given(r=grid_sizes, c=grid_sizes, rows=grid_sizes, cols=grid_sizes, value=st.floats(0.0, 500.0))
def test_uniform_load_stays_uniform(r: int, c: int, rows: int, cols: int, value: float) -> None:
    out = resample_grid(np.full((2, r, c), value, np.float32), rows, cols)
    assert out.shape == (2, rows, cols)
    np.testing.assert_allclose(out, value, rtol=1e-6, atol=1e-4)


@settings(max_examples=60, deadline=None)
@given(r=grid_sizes, c=grid_sizes, rows=grid_sizes, cols=grid_sizes, seed=st.integers(0, 2**32 - 1))
def test_total_load_preserved(r: int, c: int, rows: int, cols: int, seed: int) -> None:
    """Total load = mean pressure x patch area; both grids cover the same patch."""
    pressure = np.random.default_rng(seed).gamma(1.0, 20.0, size=(3, r, c)).astype(np.float32)
    out = resample_grid(pressure, rows, cols)
    np.testing.assert_allclose(out.mean(axis=(1, 2)), pressure.mean(axis=(1, 2), dtype=np.float64), rtol=1e-5)
    assert (out >= 0).all()


@pytest.mark.parametrize("shape", [(4, 4), (3, 7), (1, 1), (12, 12), (19, 27), (64, 32)])
def test_shapes_smaller_and_larger_than_canonical(shape: tuple[int, int]) -> None:
    pressure = np.random.default_rng(0).random((5, *shape), dtype=np.float32)
    out = resample_grid(pressure)
    assert out.shape == (5, 12, 12) and out.dtype == np.float32


def test_small_grid_is_spread_over_blocks() -> None:
    """A 4x4 grid onto 12x12: each source taxel covers exactly a 3x3 block."""
    pressure = np.arange(16, dtype=np.float32).reshape(1, 4, 4)
    out = resample_grid(pressure)
    np.testing.assert_array_equal(out[0], np.kron(pressure[0], np.ones((3, 3), np.float32)))


def test_point_load_lands_in_the_right_place() -> None:
    """A press in the top-left corner of a 24x24 grid stays in the top-left target taxel."""
    pressure = np.zeros((1, 24, 24), np.float32)
    pressure[0, 0, 1] = 40.0
    out = resample_grid(pressure)
    assert out[0, 0, 0] == pytest.approx(10.0)
    assert out.sum() == pytest.approx(10.0)


def test_area_weights_rows_sum_to_one() -> None:
    for src, dst in [(19, 12), (27, 12), (5, 12), (12, 12), (1, 7)]:
        w = area_weights(src, dst)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        np.testing.assert_allclose(w.sum(axis=0), dst / src)


def test_bad_grid_input() -> None:
    with pytest.raises(InvalidDataError):
        resample_grid(np.zeros((3, 4)))
    with pytest.raises(InvalidDataError):
        area_weights(0, 12)


# -- channel strips --


@settings(max_examples=40, deadline=None)
@given(k=st.integers(1, 60), count=st.integers(1, 60), value=st.floats(-50.0, 50.0))
def test_channels_uniform_stays_uniform(k: int, count: int, value: float) -> None:
    out = resample_channels(np.full((3, k), value), count)
    assert out.shape == (3, count)
    np.testing.assert_allclose(out, value, rtol=1e-6, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(k=st.integers(2, 60), count=st.integers(1, 60))
def test_channels_linear_ramp_is_kept(k: int, count: int) -> None:
    """Linear interpolation reproduces a linear profile wherever it does not extrapolate."""
    src_pos = (np.arange(k) + 0.5) / k
    dst_pos = (np.arange(count) + 0.5) / count
    out = resample_channels((3.0 * src_pos + 1.0)[None], count)[0]
    expected = 3.0 * np.clip(dst_pos, src_pos[0], src_pos[-1]) + 1.0
    np.testing.assert_allclose(out, expected, rtol=1e-5)


def test_channels_absent_modality_is_refused() -> None:
    with pytest.raises(InvalidDataError, match="absent"):
        resample_channels(np.zeros((5, 0)), 24)


def test_channels_bounded_by_source() -> None:
    values = np.random.default_rng(1).normal(size=(20, 7))
    out = resample_channels(values, 24)
    assert (out.min(axis=1) >= values.min(axis=1) - 1e-6).all()
    assert (out.max(axis=1) <= values.max(axis=1) + 1e-6).all()


# -- time grids --


def test_times_linear_signal_is_exact() -> None:
    times_ns = np.array([0, 100_000_000, 250_000_000, 300_000_000], np.int64)
    values = (times_ns / 1e9)[:, None] * 2.0
    grid, out = resample_times(times_ns, values, 5_000_000)
    assert grid[0] == 0 and grid[-1] == 300_000_000 and np.all(np.diff(grid) == 5_000_000)
    np.testing.assert_allclose(out[:, 0], grid / 1e9 * 2.0, rtol=1e-6, atol=1e-7)


def test_times_grid_points_at_frames_hold_frame_values() -> None:
    times_ns = np.arange(0, 1_000_000_000, 100_000_000, dtype=np.int64)  # 10 Hz
    values = np.random.default_rng(2).random((len(times_ns), 3, 4), dtype=np.float32)
    grid, out = resample_times(times_ns, values, 5_000_000)  # onto 200 Hz
    assert out.shape == (len(grid), 3, 4)
    np.testing.assert_allclose(out[::20], values, rtol=1e-6)


@settings(max_examples=50, deadline=None)
@given(
    gaps=st.lists(st.integers(1, 30_000_000), min_size=1, max_size=60),
    step_ns=st.integers(1_000_000, 20_000_000),
    cuts=st.lists(st.integers(0, 60), max_size=5),
    offset_ns=st.integers(-50_000_000, 50_000_000),
)
def test_times_streaming_equals_whole(gaps: list[int], step_ns: int, cuts: list[int], offset_ns: int) -> None:
    times_ns = np.concatenate([[1_000_000_000], 1_000_000_000 + np.cumsum(gaps)]).astype(np.int64)
    values = np.random.default_rng(len(gaps)).random((len(times_ns), 2))
    start_ns = int(times_ns[0]) + offset_ns
    grid, whole = resample_times(times_ns, values, step_ns, start_ns=start_ns)
    resampler = TimeResampler(step_ns, start_ns=start_ns)
    bounds = [0, *sorted(min(c, len(times_ns)) for c in cuts), len(times_ns)]
    parts = [resampler.push(times_ns[a:b], values[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), grid)
    np.testing.assert_allclose(np.concatenate([p[1] for p in parts]), whole, rtol=1e-6)
    assert (grid >= max(start_ns, times_ns[0])).all() and (grid <= times_ns[-1]).all()
    assert np.all((grid - start_ns) % step_ns == 0)


def test_times_refuse_non_monotonic() -> None:
    with pytest.raises(InvalidDataError, match="strictly increasing"):
        resample_times(np.array([0, 10, 5]), np.zeros((3, 1)), 1)
    with pytest.raises(InvalidDataError):
        TimeResampler(0)
