"""Augmentation: flips mirror the grid and carry the pads along; shifts move pressure only; residual
warmth warms a patch of pads and cools at the skin's rate."""

from __future__ import annotations

import numpy as np
import pytest

from etouch_tools.learn.augment import channel_of_taxel, channel_permutation, flip, residual_warmth, shift, spatial, zoom_out
from etouch_tools.snn.features import ELECTROSTATIC, PRESSURE, TEMPERATURE


def _window(rng: np.random.Generator, batch: int = 3, steps: int = 5) -> np.ndarray:
    return rng.uniform(0.0, 50.0, (batch, steps, 192))


def test_canonical_pads_cover_half_rows() -> None:
    owner = channel_of_taxel(24)
    assert owner[0, :6].tolist() == [0] * 6 and owner[0, 6:].tolist() == [1] * 6 and owner[11, 11] == 23


@pytest.mark.parametrize("rows, cols", [(True, False), (False, True), (True, True)])
def test_flip_is_an_involution_and_mirrors_the_grid(rows: bool, cols: bool) -> None:
    raw = _window(np.random.default_rng(0))
    out = flip(raw, flip_rows=rows, flip_cols=cols)
    grid, mirrored = raw[..., PRESSURE].reshape(3, 5, 12, 12), out[..., PRESSURE].reshape(3, 5, 12, 12)
    expect = grid[..., ::-1, :] if rows else grid
    expect = expect[..., :, ::-1] if cols else expect
    assert np.array_equal(mirrored, expect)
    assert np.array_equal(flip(out, flip_rows=rows, flip_cols=cols), raw)
    assert not np.array_equal(out, raw)


def test_flip_keeps_each_pad_under_its_taxels() -> None:
    # A press on the taxels of pad 0 (top-left half row) warms pad 0; mirrored left-right it is
    # under pad 1, top-bottom under pad 22, both ways under pad 23 — and the pad follows.
    raw = np.zeros((1, 1, 192))
    raw[0, 0, PRESSURE.start:PRESSURE.start + 6] = 30.0
    raw[0, 0, TEMPERATURE.start] = 2.0
    raw[0, 0, ELECTROSTATIC.start] = 0.9
    owner = channel_of_taxel(24)
    for rows, cols in ((False, True), (True, False), (True, True)):
        out = flip(raw, flip_rows=rows, flip_cols=cols)
        pressed = out[0, 0, PRESSURE].reshape(12, 12) > 0
        pads = set(owner[pressed].tolist())
        assert len(pads) == 1
        pad = pads.pop()
        assert np.flatnonzero(out[0, 0, TEMPERATURE]).tolist() == [pad]
        assert np.flatnonzero(out[0, 0, ELECTROSTATIC]).tolist() == [pad]
    assert channel_permutation(24, flip_rows=False, flip_cols=False).tolist() == list(range(24))


def test_flip_refuses_channels_that_straddle_the_axis() -> None:
    with pytest.raises(ValueError):
        channel_permutation(5, flip_rows=False, flip_cols=True)


def test_shift_moves_pressure_fills_the_edge_and_leaves_the_pads() -> None:
    raw = _window(np.random.default_rng(1))
    out = shift(raw, rows=2, cols=-1, fill_kpa=1.5)
    grid, moved = raw[..., PRESSURE].reshape(3, 5, 12, 12), out[..., PRESSURE].reshape(3, 5, 12, 12)
    assert np.array_equal(moved[..., 2:, :11], grid[..., :10, 1:])
    assert np.all(moved[..., :2, :] == 1.5) and np.all(moved[..., :, 11] == 1.5)
    assert np.array_equal(out[..., 144:], raw[..., 144:])
    assert np.array_equal(shift(raw, rows=0, cols=0, fill_kpa=1.5), raw)


def test_spatial_is_seeded_keeps_the_input_and_draws_nothing_when_off() -> None:
    raw = _window(np.random.default_rng(2), batch=16)
    before = raw.copy()
    a = spatial(raw, np.random.default_rng(7), flip_prob=0.5, max_shift=2, fill_kpa=1.0)
    b = spatial(raw, np.random.default_rng(7), flip_prob=0.5, max_shift=2, fill_kpa=1.0)
    assert np.array_equal(a, b) and np.array_equal(raw, before)
    assert not np.array_equal(a, raw)
    # Total load of a flipped window is unchanged (flips only move taxels).
    c = spatial(raw, np.random.default_rng(7), flip_prob=1.0, max_shift=0, fill_kpa=1.0)
    assert np.allclose(c[..., PRESSURE].sum(-1), raw[..., PRESSURE].sum(-1))
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    assert np.array_equal(spatial(raw, rng, flip_prob=0.0, max_shift=0, fill_kpa=1.0), raw)
    assert rng.bit_generator.state == state


def test_zoom_out_shrinks_the_footprint_like_a_bigger_skin() -> None:
    raw = np.zeros((1, 1, 192))
    grid = np.full((12, 12), 1.0)
    grid[4:8, 4:8] = 41.0  # a 4x4-taxel press
    raw[0, 0, PRESSURE] = grid.ravel()
    raw[0, 0, 150] = 3.0
    same = zoom_out(raw, rows=12, cols=12, top=0, left=0, fill_kpa=1.0)
    assert np.allclose(same, raw, atol=1e-5)
    out = zoom_out(raw, rows=24, cols=24, top=6, left=0, fill_kpa=1.0)
    small = out[0, 0, PRESSURE].reshape(12, 12)
    # Half the patch per axis: the press covers 2x2 canonical taxels, the mean load is a quarter.
    assert np.count_nonzero(small > 1.0 + 1e-4) == 4
    assert np.isclose((small - 1.0).sum(), (grid - 1.0).sum() / 4)
    assert out[0, 0, 150] == 3.0
    again = spatial(raw.repeat(8, axis=0), np.random.default_rng(4), flip_prob=0.0, max_shift=0, fill_kpa=1.0, zoom_prob=1.0)
    assert np.all(again[:, :, PRESSURE].max(-1) <= 41.0 + 1e-4) and not np.allclose(again, raw)


def test_residual_warmth_warms_a_patch_of_pads_that_cools_and_touches_nothing_else() -> None:
    raw = _window(np.random.default_rng(5), batch=16, steps=40)
    out = residual_warmth(raw, np.random.default_rng(6), prob=1.0, max_c=3.0, step_s=0.125, cool_tau_s=16.7)
    others = np.ones(192, bool)
    others[TEMPERATURE] = False
    assert np.array_equal(out[..., others], raw[..., others])
    added = out[..., TEMPERATURE] - raw[..., TEMPERATURE]
    assert (added >= 0).all() and (added <= 3.0 + 1e-9).all() and added.any()
    for k in range(16):
        warm = np.flatnonzero(added[k, 0] > 0)
        assert 0 < len(warm) and np.all(added[k][:, added[k, 0] == 0] == 0)  # the same pads all window long
        ratio = added[k, 1:, warm] / added[k, :-1, warm]  # cools at exp(-step / tau) per step
        assert np.allclose(ratio, np.exp(-0.125 / 16.7))


def test_residual_warmth_off_draws_nothing() -> None:
    raw = _window(np.random.default_rng(7))
    rng = np.random.default_rng(8)
    assert np.array_equal(residual_warmth(raw, rng, prob=0.0, max_c=3.0, step_s=0.125, cool_tau_s=16.7), raw)
    assert rng.random() == np.random.default_rng(8).random()
