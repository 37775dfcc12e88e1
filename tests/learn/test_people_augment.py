"""Augmentation across people (`learn.augment.across_people`, recipe `people-aug`): a touch played
faster or slower, a hand bigger, smaller or turned, a sensor's gain uneven over the patch."""

from __future__ import annotations

import numpy as np
import pytest

from etouch_tools.learn.augment import COLS, ROWS, across_people, gain_field, time_rate, warp
from etouch_tools.learn.recipes import PAPER, RECIPES, recipe_config
from etouch_tools.learn.training import TrainConfig
from etouch_tools.snn.features import PRESSURE, TEMPERATURE

OFF = {"rate_jitter": 0.0, "warp_scale": 0.0, "warp_rotate_deg": 0.0, "taxel_gain_jitter": 0.0}


def _window(seed: int = 0, steps: int = 20) -> np.ndarray:
    return np.random.default_rng(seed).random((steps, 192))


def _image(w: np.ndarray) -> np.ndarray:
    return w[:, PRESSURE].reshape(-1, ROWS, COLS)


def test_a_rate_of_one_is_the_window_and_half_rate_plays_it_twice_as_slow() -> None:
    w = _window()
    assert np.allclose(time_rate(w, 1.0, offset=0.0, fill_kpa=0.0), w)
    slow = time_rate(w, 0.5, offset=4.0, fill_kpa=0.0)
    assert np.allclose(slow[::2], w[4:14])
    assert np.allclose(slow[1::2][:-1], (w[4:13] + w[5:14]) / 2)


def test_a_faster_touch_ends_early_and_then_rests() -> None:
    w = _window(1)
    fast = time_rate(w, 2.0, offset=0.0, fill_kpa=-1.0)
    assert np.allclose(fast[:10], w[::2])
    assert np.all(fast[10:, PRESSURE] == -1.0)  # read past the end: no touch
    assert np.allclose(fast[10:, TEMPERATURE], w[-1, TEMPERATURE])  # the other modalities hold


def test_an_identity_warp_changes_nothing_and_a_quarter_turn_rotates_the_image() -> None:
    w = _window(2)
    assert np.allclose(warp(w, scale_rows=1.0, scale_cols=1.0, angle_rad=0.0, fill_kpa=0.0), w)
    turned = warp(w, scale_rows=1.0, scale_cols=1.0, angle_rad=np.pi / 2, fill_kpa=0.0)
    assert np.allclose(_image(turned), np.rot90(_image(w), 1, axes=(1, 2)))
    assert np.array_equal(turned[:, TEMPERATURE], w[:, TEMPERATURE])  # the pads stay


def test_a_bigger_hand_covers_more_taxels_and_a_smaller_one_fewer() -> None:
    w = np.zeros((3, 192))
    img = np.zeros((ROWS, COLS))
    img[4:8, 4:8] = 10.0
    w[:, PRESSURE] = img.reshape(-1)
    area = [(_image(warp(w, scale_rows=s, scale_cols=s, angle_rad=0.0, fill_kpa=0.0))[0] > 5.0).sum() for s in (0.7, 1.0, 1.4)]
    assert area[0] < area[1] == 16 < area[2]


def test_the_gain_field_stays_in_its_bounds_and_is_smooth() -> None:
    g = gain_field(np.random.default_rng(3), 0.2)
    assert g.shape == (ROWS, COLS) and 0.8 <= g.min() <= g.max() <= 1.2 and g.std() > 0
    assert np.abs(np.diff(g, axis=0)).max() < 0.4 / 5  # neighbouring taxels differ little
    assert np.all(gain_field(np.random.default_rng(3), 0.0) == 1.0)


def test_off_draws_nothing_and_on_changes_every_window() -> None:
    rng = np.random.default_rng(4)
    x = np.random.default_rng(5).random((6, 20, 192))
    state = rng.bit_generator.state
    assert np.array_equal(across_people(x, rng, fill_kpa=0.0, **OFF), x)
    assert rng.bit_generator.state == state  # older seeds give the same models
    for name, value in (("rate_jitter", 0.3), ("warp_scale", 0.2), ("warp_rotate_deg", 15.0), ("taxel_gain_jitter", 0.2)):
        y = across_people(x, np.random.default_rng(6), fill_kpa=0.0, **{**OFF, name: value})
        assert all(not np.allclose(y[k], x[k]) for k in range(len(x))), name
        assert y.shape == x.shape and np.isfinite(y).all()


@pytest.mark.parametrize("name", ["norm_per", "norm_per_typical", *OFF])
def test_new_settings_are_off_by_default_and_in_the_paper(name: str) -> None:
    assert getattr(TrainConfig(), name) in ("", 0.0, False)
    assert PAPER[name] == getattr(TrainConfig(), name)
    assert recipe_config("default") == TrainConfig()


def test_the_recipes_turn_them_on() -> None:
    aug = recipe_config("people-aug")
    assert aug.rate_jitter > 0 and aug.warp_scale > 0 and aug.warp_rotate_deg > 0 and aug.taxel_gain_jitter > 0
    assert aug.norm_per == "" and recipe_config("person-norm").norm_per == "subject"
    both = recipe_config("person-norm+aug")
    assert both.norm_per == "subject" and both.rate_jitter == aug.rate_jitter
    assert set(RECIPES["person-norm"]) == {"norm_per"}
