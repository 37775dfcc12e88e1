"""Behaviour generation: mapping, hysteresis, rate limits, the hard force limit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etouch_tools import wellknown as wk
from etouch_tools.classify.behaviour import (
    RESPONSES,
    HOLD_STILL,
    BehaviourConfig,
    BehaviourGenerator,
    touch_intensity,
)
from etouch_tools.errors import InvalidDataError

HOP_NS = 250_000_000


def one_hot(name: str, p: float = 0.97) -> np.ndarray:
    probs = np.full(4, (1 - p) / 3)
    probs[wk.EMOTIONS.index(name)] = p
    return probs


def run(gen: BehaviourGenerator, names: list[str], *, touch: float = 0.5, p: float = 0.97):
    return [gen.decide(i * HOP_NS, one_hot(n, p), touch_intensity=touch) for i, n in enumerate(names)]


def test_every_emotion_reaches_its_response_and_steady_force():
    for name, response in RESPONSES.items():
        gen = BehaviourGenerator(BehaviourConfig(max_grip_force_n=20.0))
        cmds = run(gen, [name] * 80, p=1.0)
        last = cmds[-1]
        assert last.class_name == name and last.response == response.name
        # high confidence: the emotion's own targets (touch 0.5 -> the table's fraction)
        assert last.grip_force_n == pytest.approx(response.grip_force_fraction * 20.0, rel=0.05)
        assert last.response_delay_s == pytest.approx(response.response_delay_s, rel=0.05)
        assert last.interaction_intensity == pytest.approx(response.interaction_intensity, rel=0.05)


def test_vocabulary_is_documented_mapping():
    assert RESPONSES["stress"].name == "soften_grip_and_withdraw"
    assert RESPONSES["neutral"].name == "hold_still"
    assert RESPONSES["comfort"].name == "lean_in"
    assert RESPONSES["affection"].name == "return_hug"
    assert RESPONSES["stress"].grip_force_fraction < RESPONSES["neutral"].grip_force_fraction


def test_one_noisy_window_does_not_flip_the_response():
    gen = BehaviourGenerator()
    cmds = run(gen, ["comfort"] * 10 + ["stress"] + ["comfort"] * 10)
    assert {c.response for c in cmds[3:]} == {"lean_in"}


def test_a_sustained_change_switches_within_a_few_decisions():
    gen = BehaviourGenerator()
    cmds = run(gen, ["comfort"] * 10 + ["affection"] * 10)
    switched_at = next(i for i, c in enumerate(cmds) if i >= 10 and c.class_name == "affection")
    assert 10 < switched_at <= 13  # needs switch_decisions=2, not one window
    assert cmds[10].class_name == "comfort"


def test_alternating_noise_never_settles_on_the_noise():
    gen = BehaviourGenerator()
    names = ["neutral", "stress"] * 20
    cmds = run(gen, ["neutral"] * 5 + names)
    assert all(c.class_name == "neutral" for c in cmds)


def test_force_is_rate_limited_both_ways():
    cfg = BehaviourConfig(max_grip_force_n=30.0, force_rise_n_per_s=4.0, force_fall_n_per_s=12.0)
    gen = BehaviourGenerator(cfg)
    cmds = run(gen, ["affection"] * 60 + ["stress"] * 60, touch=0.9)
    forces = np.array([c.grip_force_n for c in cmds])
    steps = np.diff(forces)
    dt_s = HOP_NS / 1e9
    assert steps.max() <= 4.0 * dt_s + 1e-9
    assert steps.min() >= -12.0 * dt_s - 1e-9
    assert forces[0] == 0.0  # starts not holding; the first decision cannot jump
    assert forces.max() > 10  # it did get to squeeze


def test_hard_force_limit_holds_even_with_extreme_gain():
    cfg = BehaviourConfig(max_grip_force_n=3.0, force_rise_n_per_s=1000.0)
    gen = BehaviourGenerator(cfg)
    cmds = run(gen, ["affection"] * 30, touch=1.0)
    assert max(c.grip_force_n for c in cmds) <= 3.0


def test_stress_softens_more_under_harder_touch():
    soft, hard = BehaviourGenerator(), BehaviourGenerator()
    f_soft = run(soft, ["stress"] * 80, touch=0.1)[-1].grip_force_n
    f_hard = run(hard, ["stress"] * 80, touch=1.0)[-1].grip_force_n
    assert f_hard < f_soft


def test_low_confidence_falls_back_toward_neutral():
    gen = BehaviourGenerator()
    flat = np.array([0.22, 0.26, 0.30, 0.22])  # comfort leads, barely
    cmds = [gen.decide(i * HOP_NS, flat, touch_intensity=0.5) for i in range(60)]
    # comfort leads neutral by 0.04 < margin: stays neutral
    assert cmds[-1].response == "hold_still"
    gen2 = BehaviourGenerator(BehaviourConfig(switch_margin=0.0))
    cmds2 = [gen2.decide(i * HOP_NS, flat, touch_intensity=0.5) for i in range(60)]
    assert cmds2[-1].class_name == "comfort"
    # confidence 0.30 < min_confidence 0.40: neutral's targets
    assert cmds2[-1].grip_force_n == pytest.approx(RESPONSES["neutral"].grip_force_fraction * 20.0, rel=0.05)


def test_decide_class_matches_decide():
    a, b = BehaviourGenerator(), BehaviourGenerator()
    for t in (0, HOP_NS, 2 * HOP_NS):
        ca = a.decide_class(t, "comfort", 0.7, touch_intensity=0.4)
        cb = b.decide(t, [0.1, 0.1, 0.7, 0.1], touch_intensity=0.4)
        assert (ca.class_name, ca.response) == (cb.class_name, cb.response)
        assert ca.grip_force_n == pytest.approx(cb.grip_force_n) and ca.confidence == pytest.approx(cb.confidence)
    assert ca.class_name == "comfort"


def test_bad_inputs_raise_one_clear_error():
    gen = BehaviourGenerator()
    with pytest.raises(InvalidDataError, match="4 finite probabilities"):
        gen.decide(0, [0.5, 0.5], touch_intensity=0.5)
    with pytest.raises(InvalidDataError, match="finite"):
        gen.decide(0, [np.nan, 0.5, 0.2, 0.3], touch_intensity=0.5)
    gen.decide(10, one_hot("neutral"), touch_intensity=0.5)
    with pytest.raises(InvalidDataError, match="time order"):
        gen.decide(5, one_hot("neutral"), touch_intensity=0.5)
    with pytest.raises(InvalidDataError, match="max_grip_force_n"):
        BehaviourConfig(max_grip_force_n=0)
    with pytest.raises(InvalidDataError, match="switch_decisions"):
        BehaviourConfig(switch_decisions=0)
    # a class without an entry in the map is no error: it holds still (and a note says so)
    gen = BehaviourGenerator(class_names=("happy", "neutral"))
    assert gen.table["happy"] == HOLD_STILL and "happy" in gen.notes[0]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 3), st.floats(0.25, 1.0), st.floats(0.0, 1.0), st.integers(1, 2_000_000_000)), min_size=1, max_size=60),
    st.floats(0.5, 50.0),
)
def test_any_stream_stays_within_limits(decisions, limit_n):
    cfg = BehaviourConfig(max_grip_force_n=limit_n)
    gen = BehaviourGenerator(cfg)
    t, prev = 0, cfg.initial_grip_force_n
    for cls, conf, touch, dt in decisions:
        t += dt
        cmd = gen.decide_class(t, wk.EMOTIONS[cls], conf, touch_intensity=touch)
        assert 0.0 <= cmd.grip_force_n <= limit_n
        assert 0.0 <= cmd.interaction_intensity <= 1.0 and 0.0 <= cmd.confidence <= 1.0
        assert cmd.grip_force_n - prev <= cfg.force_rise_n_per_s * dt / 1e9 + 1e-6
        assert prev - cmd.grip_force_n <= cfg.force_fall_n_per_s * dt / 1e9 + 1e-6
        assert cmd.response == RESPONSES[cmd.class_name].name
        prev = cmd.grip_force_n


def test_touch_intensity_ignores_idle_taxels():
    idle = np.zeros((1, 10, 144), np.float32)
    firm = idle.copy()
    firm[0, :, :20] = 0.8  # a palm on 14 % of the skin
    out = touch_intensity(np.concatenate([idle, firm]))
    assert out.shape == (2,)
    assert out[0] == 0.0 and out[1] == pytest.approx(0.8)
