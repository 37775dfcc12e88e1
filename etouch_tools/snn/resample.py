"""Resampling a foreign skin onto the canonical one: grids by area, channel strips, time grids.

Pure numpy, no state except in `TimeResampler` (so a long session streams block by block).
The model's preprocessing calls these; nothing here knows about the model.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError

# -- grids ---------------------------------------------------------------------------------------


@lru_cache(maxsize=64)
def area_weights(source_count: int, target_count: int) -> np.ndarray:
    """(target_count, source_count) weights of 1-D area resampling of equal cells over [0, 1].

    weights[j, i] is the fraction of target cell j covered by source cell i, so each row sums
    to 1: a target cell holds the area-weighted mean of the source cells under it. Works the
    same whether the target is finer (a source cell is spread over several) or coarser.
    """
    if source_count < 1 or target_count < 1:
        raise InvalidDataError(f"cannot resample {source_count} cells onto {target_count}")
    # Integer edges on a common grid of source_count * target_count units: exact overlaps.
    src_edges = np.arange(source_count + 1) * target_count
    dst_edges = np.arange(target_count + 1) * source_count
    lo = np.maximum(dst_edges[:-1, None], src_edges[None, :-1])
    hi = np.minimum(dst_edges[1:, None], src_edges[None, 1:])
    overlap = np.clip(hi - lo, 0, None).astype(np.float64)
    weights = overlap / source_count  # a target cell is source_count units long
    weights.setflags(write=False)
    return weights


def resample_grid(
    pressure: np.ndarray, rows: int = wk.CANONICAL_ROWS, cols: int = wk.CANONICAL_COLS
) -> np.ndarray:
    """(n, r, c) pressure -> (n, rows, cols) by area resampling; float32.

    Both grids cover the same patch of skin (the source is stretched to the target's
    aspect). Each target taxel is the area-weighted mean of the source taxels under it, so
    a uniform pressure stays the same uniform pressure and the total load (mean pressure
    times patch area) is preserved exactly, for source grids smaller or larger than the target.
    """
    pressure = np.asarray(pressure)
    if pressure.ndim != 3:
        raise InvalidDataError(f"pressure must be (n, rows, cols); got shape {pressure.shape}")
    n, r, c = pressure.shape
    if (r, c) == (rows, cols):
        return np.ascontiguousarray(pressure, dtype=np.float32)
    w_rows = area_weights(r, rows)
    w_cols = area_weights(c, cols)
    # out[t] = Wr @ p[t] @ Wc.T, done as two batched matmuls in float64 for exact sums.
    out = np.matmul(w_rows, pressure.astype(np.float64))
    out = np.matmul(out, w_cols.T)
    return out.astype(np.float32)


# -- channel strips ------------------------------------------------------------------------------


def resample_channels(values: np.ndarray, count: int) -> np.ndarray:
    """(n, k) channels along a strip -> (n, count) by linear interpolation; float32.

    Channels are taken as equally spaced along the strip with their centres at (i + 0.5) / k;
    target centres beyond the outermost source centres take the outermost value. One source
    channel fills all targets. No channels cannot be resampled: an absent modality is the
    caller's to mark as absent, never to invent (raises InvalidDataError).
    """
    values = np.asarray(values)
    if values.ndim != 2:
        raise InvalidDataError(f"channels must be (n, k); got shape {values.shape}")
    n, k = values.shape
    if k == 0:
        raise InvalidDataError("no channels to resample (the modality is absent)")
    if count < 1:
        raise InvalidDataError(f"cannot resample onto {count} channels")
    if k == count:
        return np.ascontiguousarray(values, dtype=np.float32)
    if k == 1:
        return np.repeat(values.astype(np.float32), count, axis=1)
    src_pos = (np.arange(k) + 0.5) / k
    dst_pos = (np.arange(count) + 0.5) / count
    right = np.clip(np.searchsorted(src_pos, dst_pos, side="right"), 1, k - 1)
    left = right - 1
    frac = np.clip((dst_pos - src_pos[left]) / (src_pos[right] - src_pos[left]), 0.0, 1.0)
    v = values.astype(np.float64)
    out = v[:, left] * (1.0 - frac) + v[:, right] * frac
    return out.astype(np.float32)


# -- time grids ----------------------------------------------------------------------------------


class TimeResampler:
    """Linear interpolation of frames onto the uniform time grid start_ns + k * step_ns.

    Stateful: `push` blocks in time order and the output is the same as resampling the whole
    recording at once (the last frame of a block is kept to bridge to the next one). A grid
    point is emitted once a frame at or after it has been seen. Before the first frame nothing
    is emitted; gaps between frames are bridged linearly.
    """

    def __init__(self, step_ns: int, *, start_ns: int | None = None) -> None:
        if int(step_ns) <= 0:
            raise InvalidDataError(f"time step must be positive; got {step_ns} ns")
        self.step_ns = int(step_ns)
        self.next_ns: int | None = None if start_ns is None else int(start_ns)
        self._last_t: int | None = None
        self._last_v: np.ndarray | None = None

    def push(self, times_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frames (n,) int ns and (n, ...) values -> (grid_times_ns (g,), values (g, ...) float32)."""
        times_ns = np.asarray(times_ns, dtype=np.int64)
        values = np.asarray(values)
        if times_ns.ndim != 1 or len(values) != len(times_ns):
            raise InvalidDataError(f"{len(times_ns)} times for {len(values)} frames")
        tail = values.shape[1:]
        if len(times_ns) == 0:
            return np.zeros(0, np.int64), np.zeros((0, *tail), np.float32)
        flat = values.reshape(len(values), -1).astype(np.float64, copy=False)
        if self._last_t is not None:
            if self._last_v is None or self._last_v.shape[0] != flat.shape[1]:
                raise InvalidDataError("frames changed shape between blocks")
            times_ns = np.concatenate([[self._last_t], times_ns])
            flat = np.concatenate([self._last_v[None], flat])
        steps = np.diff(times_ns)
        if (steps <= 0).any():
            bad = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise InvalidDataError(
                f"frame times are not strictly increasing (frame {bad}: {times_ns[bad]} ns after {times_ns[bad - 1]} ns)"
            )
        if self.next_ns is None:
            self.next_ns = int(times_ns[0])
        last = int(times_ns[-1])
        first_k = 0 if self.next_ns >= times_ns[0] else -(-(int(times_ns[0]) - self.next_ns) // self.step_ns)
        start = self.next_ns + first_k * self.step_ns
        count = 0 if start > last else (last - start) // self.step_ns + 1
        grid = start + np.arange(count, dtype=np.int64) * self.step_ns
        out = _interp_rows(times_ns, flat, grid)
        if count:
            self.next_ns = int(grid[-1]) + self.step_ns
        else:
            self.next_ns = start
        self._last_t, self._last_v = last, flat[-1].copy()
        return grid, out.astype(np.float32).reshape(count, *tail)


def _interp_rows(times_ns: np.ndarray, flat: np.ndarray, grid_ns: np.ndarray) -> np.ndarray:
    """Rows of `flat` (frames at times_ns) linearly interpolated at grid_ns (within the frames)."""
    if len(grid_ns) == 0:
        return np.zeros((0, flat.shape[1]))
    if len(times_ns) == 1:
        return np.repeat(flat, len(grid_ns), axis=0)
    right = np.clip(np.searchsorted(times_ns, grid_ns, side="right"), 1, len(times_ns) - 1)
    left = right - 1
    # Differences in int64 first: ns times lose precision as float64 only beyond ~104 days.
    frac = (grid_ns - times_ns[left]).astype(np.float64) / (times_ns[right] - times_ns[left]).astype(np.float64)
    frac = np.clip(frac, 0.0, 1.0)
    if ((frac == 0.0) | (frac == 1.0)).all():  # grid points on frames (a skin at the model's rate): a gather
        return flat[np.where(frac == 0.0, left, right)]
    frac = frac[:, None]
    return flat[left] * (1.0 - frac) + flat[right] * frac


def resample_times(
    times_ns: np.ndarray, values: np.ndarray, step_ns: int, *, start_ns: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Frames at times_ns -> (grid_times_ns, values) on start_ns + k * step_ns (default start:
    the first frame), up to the last frame, by linear interpolation. See TimeResampler."""
    return TimeResampler(step_ns, start_ns=start_ns).push(times_ns, values)
