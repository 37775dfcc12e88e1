"""Spatial augmentation of raw step windows: touch lands anywhere on the patch, in any orientation.

A window is (B, T, 192) raw step features on the canonical skin (12x12 pressure, 24 temperature
pads, 24 electrostatic electrodes). The pads and electrodes each cover a run of row-major taxels
(half a row each on the canonical skin), so a flip of the grid is also a permutation of the pads;
the flips keep pressure and the pads that lie under it together. Shifts move the pressure image
only (the pads are half a row wide, too coarse to follow a one-taxel shift) and fill the uncovered
edge with the resting value. A zoom-out shows the touch as a bigger skin of the same pitch
would after resampling onto 12x12 (smaller, blurred footprints: a 19x27 skin, say).

Residual warmth (`residual_warmth`) adds what an earlier touch leaves on the temperature pads
in a long session: a patch of pads still warm, cooling off, whatever the touch now is (the
dataset's sessions all start from a skin at rest).

Across people (`across_people`): a touch played faster or slower (`time_rate`), a hand bigger,
smaller or turned (`warp`), a sensor whose gain varies smoothly over the patch (`gain_field`).
"""

from __future__ import annotations

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.snn import resample
from etouch_tools.snn.features import ELECTROSTATIC, N_ELECTROSTATIC, N_TEMPERATURE, PRESSURE, TEMPERATURE

ROWS, COLS = wk.CANONICAL_ROWS, wk.CANONICAL_COLS


def channel_of_taxel(n_channels: int) -> np.ndarray:
    """(ROWS, COLS) channel index of each taxel: channel k covers a run of row-major taxels."""
    n = ROWS * COLS
    return ((np.arange(n) * n_channels) // n).reshape(ROWS, COLS)


def channel_permutation(n_channels: int, *, flip_rows: bool, flip_cols: bool) -> np.ndarray:
    """perm such that channels[..., perm] are the channels of the flipped skin."""
    owner = channel_of_taxel(n_channels)
    flipped = owner[::-1 if flip_rows else 1, ::-1 if flip_cols else 1]
    perm = np.empty(n_channels, int)
    for k in range(n_channels):
        sources = np.unique(flipped[owner == k])
        if len(sources) != 1:  # a channel that straddles the flip axis: no exact permutation
            raise ValueError(f"channel {k} of {n_channels} does not map onto one channel under the flip")
        perm[k] = sources[0]
    return perm


_PERMS = {(r, c): (channel_permutation(N_TEMPERATURE, flip_rows=r, flip_cols=c),
                   channel_permutation(N_ELECTROSTATIC, flip_rows=r, flip_cols=c))
          for r in (False, True) for c in (False, True)}


def flip(raw: np.ndarray, *, flip_rows: bool, flip_cols: bool) -> np.ndarray:
    """(..., 192) raw features of the skin mirrored top-bottom and/or left-right (a new array)."""
    out = raw.copy()
    grid = raw[..., PRESSURE].reshape(*raw.shape[:-1], ROWS, COLS)
    grid = grid[..., ::-1 if flip_rows else 1, ::-1 if flip_cols else 1]
    out[..., PRESSURE] = grid.reshape(*raw.shape[:-1], ROWS * COLS)
    t_perm, e_perm = _PERMS[(flip_rows, flip_cols)]
    out[..., TEMPERATURE] = raw[..., TEMPERATURE][..., t_perm]
    out[..., ELECTROSTATIC] = raw[..., ELECTROSTATIC][..., e_perm]
    return out


def shift(raw: np.ndarray, *, rows: int, cols: int, fill_kpa: float) -> np.ndarray:
    """(..., 192) raw features with the pressure image moved by (rows, cols) taxels; the edge it
    leaves is filled with `fill_kpa` (the resting taxel), what moves off the patch is lost."""
    out = raw.copy()
    lead = raw.shape[:-1]
    grid = raw[..., PRESSURE].reshape(*lead, ROWS, COLS)
    moved = np.full_like(grid, fill_kpa)
    src_r, dst_r = _span(rows, ROWS)
    src_c, dst_c = _span(cols, COLS)
    moved[..., dst_r, dst_c] = grid[..., src_r, src_c]
    out[..., PRESSURE] = moved.reshape(*lead, ROWS * COLS)
    return out


def zoom_out(raw: np.ndarray, *, rows: int, cols: int, top: int, left: int, fill_kpa: float) -> np.ndarray:
    """(..., 192) raw features as a bigger skin of the same pitch would give after resampling onto
    12x12: the pressure image is placed at (top, left) on a rows x cols patch at rest (`fill_kpa`)
    and that patch area-resampled back onto the canonical grid (footprints shrink, peaks blur),
    as `snn.resample` treats a foreign grid. The pads are left as they are."""
    out = raw.copy()
    lead = raw.shape[:-1]
    big = np.full((int(np.prod(lead, dtype=int)), rows, cols), fill_kpa, np.float64)
    big[:, top:top + ROWS, left:left + COLS] = raw[..., PRESSURE].reshape(-1, ROWS, COLS)
    out[..., PRESSURE] = resample.resample_grid(big, ROWS, COLS).reshape(*lead, ROWS * COLS)
    return out


def _span(offset: int, size: int) -> tuple[slice, slice]:
    if offset >= 0:
        return slice(0, size - offset), slice(offset, size)
    return slice(-offset, size), slice(0, size + offset)


def spatial(raw: np.ndarray, rng: np.random.Generator, *, flip_prob: float, max_shift: int,
            fill_kpa: float, zoom_prob: float = 0.0, max_zoom: float = 2.5) -> np.ndarray:
    """Random flips (each axis with flip_prob), shifts (uniform in [-max_shift, max_shift] per
    axis) and, with zoom_prob, a zoom-out onto a patch up to max_zoom times as long per axis,
    per window of a (B, T, 192) batch. No draws for an augmentation that is off."""
    out = raw.copy()
    b = len(raw)
    if zoom_prob > 0:
        for k in np.flatnonzero(rng.random(b) < zoom_prob):
            rows, cols = (int(rng.integers(ROWS, int(ROWS * max_zoom) + 1)) for _ in range(2))
            top, left = int(rng.integers(0, rows - ROWS + 1)), int(rng.integers(0, cols - COLS + 1))
            out[k] = zoom_out(out[k], rows=rows, cols=cols, top=top, left=left, fill_kpa=fill_kpa)
    if flip_prob > 0:
        fr, fc = rng.random(b) < flip_prob, rng.random(b) < flip_prob
        for r in (False, True):
            for c in (False, True):
                sel = (fr == r) & (fc == c)
                if (r or c) and sel.any():
                    out[sel] = flip(out[sel], flip_rows=r, flip_cols=c)
    if max_shift > 0:
        offsets = rng.integers(-max_shift, max_shift + 1, (b, 2))
        for k in np.flatnonzero(offsets.any(axis=1)):
            out[k] = shift(out[k], rows=int(offsets[k, 0]), cols=int(offsets[k, 1]), fill_kpa=fill_kpa)
    return out


def residual_warmth(raw: np.ndarray, rng: np.random.Generator, *, prob: float, max_c: float, step_s: float,
                    cool_tau_s: float, max_lag_s: float = 10.0) -> np.ndarray:
    """Per window of a (B, T, 192) raw batch, with `prob`: the temperature inputs (warming, degC)
    of a random patch of pads get A * exp(-(lag + t) / cool_tau_s) added, A uniform up to max_c,
    lag uniform up to max_lag_s (how long ago the earlier touch ended). No draws when off."""
    out = raw.copy()
    if prob <= 0:
        return out
    owner = channel_of_taxel(N_TEMPERATURE)
    t_s = np.arange(raw.shape[1]) * step_s
    for k in np.flatnonzero(rng.random(len(raw)) < prob):
        h, w = (int(rng.integers(3, ROWS + 1)) for _ in range(2))
        top, left = int(rng.integers(0, ROWS - h + 1)), int(rng.integers(0, COLS - w + 1))
        pads = np.unique(owner[top:top + h, left:left + w])
        decay = np.exp(-(rng.uniform(0, max_lag_s) + t_s) / cool_tau_s)
        out[k][:, TEMPERATURE.start + pads] += (rng.uniform(0, max_c) * decay)[:, None]
    return out


# Across people and sensors: how fast a touch is played, how big and turned the hand is, how the
# sensor's gain varies over the patch. Each draws nothing when off (older seeds give the same models).

def time_rate(window: np.ndarray, rate: float, *, offset: float, fill_kpa: float) -> np.ndarray:
    """One (T, 192) raw window played `rate` times as fast (rate < 1: slower), reading from step
    `offset` on (linear interpolation between steps). Read past the window's end, pressure rests
    (`fill_kpa`) and the other modalities hold their last value, as a short recording is padded."""
    n = len(window)
    pos = offset + np.arange(n) * rate
    i0 = np.clip(np.floor(pos).astype(int), 0, n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    frac = np.clip(pos - i0, 0.0, 1.0)[:, None]
    out = window[i0] * (1 - frac) + window[i1] * frac
    past = pos > n - 1
    out[past] = window[-1]
    out[np.ix_(past, np.arange(PRESSURE.start, PRESSURE.stop))] = fill_kpa
    return out.astype(window.dtype)


def warp(window: np.ndarray, *, scale_rows: float, scale_cols: float, angle_rad: float, fill_kpa: float) -> np.ndarray:
    """(T, 192) raw window with the pressure image scaled per axis and turned about the patch's
    centre (bilinear sampling; what comes from outside the patch rests at `fill_kpa`): a bigger or
    smaller hand, touching at another angle. The pads are left as they are."""
    out = window.copy()
    c_r, c_c = (ROWS - 1) / 2, (COLS - 1) / 2
    rr, cc = np.meshgrid(np.arange(ROWS) - c_r, np.arange(COLS) - c_c, indexing="ij")
    cos, sin = np.cos(angle_rad), np.sin(angle_rad)
    src_r = (cos * rr + sin * cc) / scale_rows + c_r  # inverse map: where each output taxel reads from
    src_c = (-sin * rr + cos * cc) / scale_cols + c_c
    grid = np.pad(window[:, PRESSURE].reshape(-1, ROWS, COLS), ((0, 0), (1, 1), (1, 1)), constant_values=fill_kpa)
    r = np.clip(src_r + 1, 0, ROWS + 1 - 1e-9)
    c = np.clip(src_c + 1, 0, COLS + 1 - 1e-9)
    r0, c0 = np.floor(r).astype(int), np.floor(c).astype(int)
    fr, fc = r - r0, c - c0
    r1, c1 = np.minimum(r0 + 1, ROWS + 1), np.minimum(c0 + 1, COLS + 1)
    image = (grid[:, r0, c0] * (1 - fr) * (1 - fc) + grid[:, r1, c0] * fr * (1 - fc)
             + grid[:, r0, c1] * (1 - fr) * fc + grid[:, r1, c1] * fr * fc)
    outside = (src_r < -1) | (src_r > ROWS) | (src_c < -1) | (src_c > COLS)
    image[:, outside] = fill_kpa
    out[:, PRESSURE] = image.reshape(len(window), ROWS * COLS)
    return out


def gain_field(rng: np.random.Generator, jitter: float, *, knots: int = 3) -> np.ndarray:
    """(ROWS, COLS) smooth gain over the patch: `knots` x `knots` gains uniform in [1 - jitter,
    1 + jitter], interpolated bilinearly (a sensor more sensitive in one corner than in another)."""
    k = rng.uniform(1 - jitter, 1 + jitter, (knots, knots))
    at_r, at_c = np.linspace(0, knots - 1, ROWS), np.linspace(0, knots - 1, COLS)
    rows = np.stack([np.interp(at_r, np.arange(knots), k[:, j]) for j in range(knots)], axis=1)  # (ROWS, knots)
    return np.stack([np.interp(at_c, np.arange(knots), rows[i]) for i in range(ROWS)])


def across_people(raw: np.ndarray, rng: np.random.Generator, *, rate_jitter: float, warp_scale: float,
                  warp_rotate_deg: float, taxel_gain_jitter: float, fill_kpa: float) -> np.ndarray:
    """Per window of a (B, T, 192) raw batch: a playing rate log-uniform in [1 / (1 + rate_jitter),
    1 + rate_jitter] from a random start (`time_rate`); a warp with per-axis scales log-uniform
    within exp(+-warp_scale) and a turn uniform within +-warp_rotate_deg (`warp`); a smooth gain
    over the taxels within 1 +- taxel_gain_jitter (`gain_field`), around the resting `fill_kpa`."""
    out = raw.copy()
    n = raw.shape[1]
    for k in range(len(raw)):
        if rate_jitter > 0:
            rate = float(np.exp(rng.uniform(-1, 1) * np.log1p(rate_jitter)))
            offset = float(rng.uniform(0, max(0.0, (n - 1) * (1 - rate))))
            out[k] = time_rate(out[k], rate, offset=offset, fill_kpa=fill_kpa)
        if warp_scale > 0 or warp_rotate_deg > 0:
            s_r, s_c = np.exp(rng.uniform(-warp_scale, warp_scale, 2))
            angle = np.deg2rad(rng.uniform(-warp_rotate_deg, warp_rotate_deg))
            out[k] = warp(out[k], scale_rows=float(s_r), scale_cols=float(s_c), angle_rad=float(angle), fill_kpa=fill_kpa)
        if taxel_gain_jitter > 0:
            g = gain_field(rng, taxel_gain_jitter).reshape(-1)
            out[k][:, PRESSURE] = (out[k][:, PRESSURE] - fill_kpa) * g + fill_kpa
    return out
