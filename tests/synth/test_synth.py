"""The synthetic e-skin: determinism, physics per class, sensor model, other layouts."""

from __future__ import annotations

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import SkinLayout
from etouch_tools.synth import SkinSimulator, Subject, parse_script, synthesize_session
from etouch_tools.synth.gestures import Contact, _hand


def _sessions(class_name: str, seeds=range(10)):
    return [SkinSimulator(seed=1000 + s).generate(class_name, 5.0)[0] for s in seeds]


def _touched(block):
    p = block.pressure_kpa.reshape(len(block), -1)
    rest = np.median(p[:10], axis=0)
    return (p - rest) > 5.0


# -- scripts ------------------------------------------------------------------------------------


def test_parse_script():
    assert parse_script("neutral:5,stress:5") == [("neutral", 5.0), ("stress", 5.0)]
    assert parse_script(" Comfort : 2.5 , affection:10") == [("comfort", 2.5), ("affection", 10.0)]


@pytest.mark.parametrize("bad", ["", "neutral", "joy:5", "neutral:x", "neutral:-1", "neutral:0", "neutral:nan", "stress:5,"])
def test_parse_script_rejects_bad_text(bad):
    with pytest.raises(InvalidDataError):
        parse_script(bad)


def test_scripted_session_labels_are_contiguous_segments():
    block, labels = synthesize_session("neutral:2,stress:3,comfort:1.5", seed=4, start_time_ns=10**18)
    assert [lab.class_name for lab in labels] == ["neutral", "stress", "comfort"]
    assert [lab.class_id for lab in labels] == [1, 0, 2]
    assert labels[0].start_time_ns == 10**18 == int(block.log_time_ns[0])
    for a, b in zip(labels, labels[1:]):
        assert a.end_time_ns == b.start_time_ns
    assert labels[-1].end_time_ns == 10**18 + 6_500_000_000
    assert len(block) == 1300
    assert np.all(np.diff(block.log_time_ns) == 5_000_000)
    assert np.array_equal(block.sequence, np.arange(1300, dtype=np.uint64))
    assert all(lab.source == wk.LABEL_SOURCE_SYNTHETIC and lab.gesture for lab in labels)


# -- determinism ---------------------------------------------------------------------------------


def test_same_seed_same_frames_bit_for_bit():
    a, la = synthesize_session("affection:3,stress:2", seed=11)
    b, lb = synthesize_session("affection:3,stress:2", seed=11)
    for field in ("log_time_ns", "sequence", "pressure_kpa", "temperature_c", "electrostatic"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
    assert la == lb


def test_other_seed_other_frames():
    a, _ = synthesize_session("comfort:3", seed=1)
    b, _ = synthesize_session("comfort:3", seed=2)
    assert not np.array_equal(a.pressure_kpa, b.pressure_kpa)


def test_subject_from_seed():
    assert Subject.from_seed(5) == Subject.from_seed(5)
    people = [Subject.from_seed(s) for s in range(30)]
    assert len({p.subject_id for p in people}) == 30
    scales = np.array([p.force_scale for p in people])
    assert scales.std() > 0.1  # people differ
    assert all(p.palm_temperature_c > p.finger_temperature_c for p in people)


def test_subject_changes_the_touch():
    strong = Subject("strong", 0, force_scale=2.0)
    weak = Subject("weak", 0, force_scale=0.5)
    hi = SkinSimulator(seed=3, subject=strong).generate("neutral")[0].pressure_kpa
    lo = SkinSimulator(seed=3, subject=weak).generate("neutral")[0].pressure_kpa
    assert hi.max() > 2.5 * lo.max()


# -- physics per class ---------------------------------------------------------------------------


@pytest.mark.slow
def test_class_force_area_duration_make_sense():
    peak = {c: np.mean([b.pressure_kpa.max() for b in _sessions(c)]) for c in wk.EMOTIONS}
    contact_s = {c: np.mean([_touched(b).any(1).mean() * 5 for b in _sessions(c)]) for c in wk.EMOTIONS}
    area = {c: np.mean([_touched(b).sum(1)[_touched(b).any(1)].mean() for b in _sessions(c) if _touched(b).any()])
            for c in wk.EMOTIONS}
    # generator 2.0, calibrated on real touch: stress peaks only a little higher than comfort
    # (real: 1.1-1.4x vs 0.87x of a person's median) and covers less skin (a punch vs a stroke)
    assert peak["comfort"] < peak["stress"] < 1.6 * peak["comfort"]
    assert area["stress"] < area["comfort"]
    assert contact_s["stress"] < contact_s["neutral"] < contact_s["comfort"]  # brief vs sustained
    assert area["affection"] > area["neutral"]  # broad vs fingertip


def test_stress_is_sudden_comfort_is_gentle():
    def rise_s(block):
        total = block.pressure_kpa.sum(axis=(1, 2))
        total = total - np.median(total[:10])
        first = np.flatnonzero(total > 0.1 * total.max())[0]
        peak = first + np.argmax(total[first:first + 200] > 0.8 * total.max())
        return (peak - first) / 200.0

    assert np.median([rise_s(b) for b in _sessions("stress")]) < np.median([rise_s(b) for b in _sessions("comfort")])


def test_strokes_move():
    sim = SkinSimulator(seed=9)
    t = np.linspace(0, 4, 400)
    c = Contact(t_on_s=0.1, t_off_s=3.5, rise_s=0.2, fall_s=0.3, peak_kpa=10, x_mm=24, y_mm=24,
                speed_mm_s=30, span_mm=30, **_hand("tip", 1, sim.subject, np.random.default_rng(0)))
    sim._contacts = [c]
    block = sim.render(800)
    p = block.pressure_kpa[:700].astype(float) - np.median(block.pressure_kpa[:10], axis=0)
    p = np.clip(p, 0, None)
    w = p.sum(axis=(1, 2))
    on = w > 0.3 * w.max()
    xs = (p.sum(axis=1) * np.arange(12)).sum(axis=1)[on] / w[on]
    ys = (p.sum(axis=2) * np.arange(12)).sum(axis=1)[on] / w[on]
    travel_mm = np.hypot(xs.max() - xs.min(), ys.max() - ys.min()) * 4.0
    assert 20 < travel_mm < 40
    del t


def test_temperature_rises_under_sustained_contact_and_decays_after():
    sim = SkinSimulator(seed=21, subject=Subject("warm", 0, palm_temperature_c=35.0))
    c = Contact(t_on_s=0.5, t_off_s=4.5, rise_s=0.3, fall_s=0.3, peak_kpa=12, x_mm=24, y_mm=24,
                temperature_c=35.0, **_hand("palm", 4, sim.subject, np.random.default_rng(0)))
    sim._contacts = [c]
    block = sim.render(1000)  # 5 s: touch from 0.5 to 4.8 s
    after = sim.render(2000)  # 10 s untouched
    temp = block.temperature_c.mean(1)
    assert 30 <= temp[:50].mean() <= 32.5  # resting skin surface
    assert temp[-20:].mean() > temp[:50].mean() + 1.5  # warmed by the palm
    cooled = after.temperature_c.mean(1)
    assert cooled[-20:].mean() < temp[-20:].mean() - 1.0  # and cools again
    assert cooled[-20:].mean() > temp[:50].mean() - 0.3


def test_proximity_rises_before_contact_and_falls_after_release():
    sim = SkinSimulator(seed=4)
    c = Contact(t_on_s=1.0, t_off_s=2.0, rise_s=0.2, fall_s=0.2, peak_kpa=10, x_mm=24, y_mm=24,
                approach_s=0.6, retreat_s=0.6, **_hand("flat", 3, sim.subject, np.random.default_rng(0)))
    sim._contacts = [c]
    prox = sim.render(800).electrostatic.max(1)  # 4 s
    base = np.median(prox[:20])
    assert prox[200] > 0.8  # at the touch (t = 1.0 s, 200 Hz)
    assert base + 0.05 < prox[190] < prox[200]  # 50 ms before: already sensed, still rising
    assert prox[160] < prox[190]  # 200 ms before: less
    assert prox[400] > 0.8 > prox[540] > base  # released at 2.2 s: fades over the retreat
    # and in real gestures: the hand is sensed before the pressure rises
    for seed in range(5):
        sim = SkinSimulator(seed=seed)
        block, _ = sim.generate("comfort", 5.0)
        onset = int(np.ceil(min(c.t_on_s for c in sim._contacts) * 200))
        prox = block.electrostatic.max(1)
        assert prox[max(onset - 10, 0)] > prox.min() + 0.1  # 50 ms before it, the hand is sensed


def test_affection_is_warmer_than_neutral():
    def rise(b):
        t = b.temperature_c.mean(1)
        return t[-100:].mean() - t[:20].mean()

    assert np.mean([rise(b) for b in _sessions("affection")]) > np.mean([rise(b) for b in _sessions("neutral")]) + 0.3


# -- sensor ------------------------------------------------------------------------------------


def test_sensor_defects_noise_and_quantisation():
    sims = [SkinSimulator(seed=s) for s in range(40)]
    assert sum(len(s.dead_taxels) for s in sims) > 0 and sum(len(s.stuck_taxels) for s in sims) > 0
    sim = next(s for s in sims if len(s.dead_taxels) and len(s.stuck_taxels))
    block, _ = sim.generate("stress", 3.0)
    p = block.pressure_kpa.reshape(len(block), -1)
    assert np.all(p[:, sim.dead_taxels] == 0)
    assert np.all(p[:, sim.stuck_taxels] == p[:1, sim.stuck_taxels])
    steps = p / sim.pressure_step_kpa
    assert np.allclose(steps, np.round(steps), atol=1e-2)
    assert p.min() >= 0 and p.max() <= sim.full_scale_kpa
    healthy = np.setdiff1d(np.arange(144), np.concatenate([sim.dead_taxels, sim.stuck_taxels]))
    untouched = SkinSimulator(seed=sim.seed).render(400).pressure_kpa.reshape(400, -1)[:, healthy]
    assert 0.1 < untouched.std(axis=0).mean() < 1.5  # noise, kPa
    assert 0.2 < untouched.mean() < 3.0  # offset and drift
    t = block.temperature_c / (1 / 64)
    assert np.allclose(t, np.round(t))
    assert 0 <= block.electrostatic.min() and block.electrostatic.max() <= 1


def test_crosstalk_reaches_neighbours():
    sim = SkinSimulator(seed=2)
    sim.noise_kpa[:] = 0
    sim.offset_kpa[:] = 0
    sim._drift[:, 0] = 0
    sim.dead_taxels = sim.stuck_taxels = np.zeros(0, int)
    grid = np.zeros((2000, 144), np.float32)
    grid[:, 5 * 12 + 5] = 100.0
    out = sim._pressure_sensor(grid, np.zeros(2000)).reshape(2000, 12, 12).mean(0)  # mean: signal-dependent noise
    assert out[5, 5] == pytest.approx(100, abs=0.5)
    assert out[5, 6] == pytest.approx(100 * sim.crosstalk, abs=0.2)
    assert out[4, 5] == pytest.approx(out[5, 6], abs=0.2)
    assert out[7, 7] == 0 and out[4, 4] == 0


# -- layouts -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "rows,cols,pitch,k,m,rate",
    [(5, 7, 6.0, 3, 0, 100.0), (64, 64, 2.0, 24, 24, 1000.0), (1, 16, 5.0, 0, 2, 50.0), (12, 12, 4.0, 200, 1, 200.0)],
)
@pytest.mark.slow
def test_other_layouts(rows, cols, pitch, k, m, rate):
    layout = SkinLayout(rows=rows, cols=cols, sample_rate_hz=rate, sensor_model="test", taxel_pitch_mm=pitch,
                        temperature_names=tuple(f"T{i}" for i in range(k)),
                        electrostatic_names=tuple(f"E{i}" for i in range(m)))
    block, labels = synthesize_session("stress:2,affection:1.5", seed=3, layout=layout)
    n = int(round(2 * rate)) + int(round(1.5 * rate))
    assert block.pressure_kpa.shape == (n, rows, cols)
    assert block.temperature_c.shape == (n, k) and block.electrostatic.shape == (n, m)
    layout.check_block(block)
    assert len(block.nonfinite_rows()) == 0
    assert np.all(np.diff(block.log_time_ns) > 0)
    assert block.pressure_kpa.max() > 10  # the touch landed on the grid
    assert labels[1].end_time_ns == int(round(3.5e9))


def test_footprints_are_in_mm_not_taxels():
    """The same touch covers about 4x the taxels at half the pitch."""
    def taxels_touched(pitch, size):
        lay = SkinLayout(rows=size, cols=size, sample_rate_hz=200, sensor_model="t", taxel_pitch_mm=pitch)
        sim = SkinSimulator(seed=1, layout=lay, subject=Subject("s", 0))
        c = Contact(t_on_s=0.0, t_off_s=1.0, rise_s=0.05, fall_s=0.05, peak_kpa=30,
                    x_mm=size * pitch / 2, y_mm=size * pitch / 2,
                    **_hand("palm", 4, sim.subject, np.random.default_rng(0)))
        sim._contacts = [c]
        p = sim.render(100).pressure_kpa[50]
        return (p > 8).sum()

    coarse, fine = taxels_touched(4.0, 30), taxels_touched(2.0, 60)
    assert 3.0 < fine / coarse < 5.0


def test_irregular_taxel_positions():
    xs = tuple(float(v) for v in np.random.default_rng(0).uniform(0, 40, 20))
    ys = tuple(float(v) for v in np.random.default_rng(1).uniform(0, 40, 20))
    layout = SkinLayout(rows=4, cols=5, sample_rate_hz=200, sensor_model="irregular", taxel_pitch_mm=0.0,
                        taxel_x_mm=xs, taxel_y_mm=ys, temperature_names=("T0",), electrostatic_names=("E0", "E1"))
    block, _ = synthesize_session("comfort:3", seed=5, layout=layout)
    assert block.pressure_kpa.shape == (600, 4, 5) and block.pressure_kpa.max() > 2


def test_generate_rejects_bad_requests():
    sim = SkinSimulator(seed=0)
    with pytest.raises(InvalidDataError):
        sim.generate("joy")
    with pytest.raises(InvalidDataError):
        sim.generate("stress", duration_s=0)


def test_generate_continues_time_and_state():
    sim = SkinSimulator(seed=8, start_time_ns=5_000)
    a, la = sim.generate("affection", 2.0)
    b, lb = sim.generate("neutral", 1.0)
    assert int(b.log_time_ns[0]) == int(a.log_time_ns[-1]) + 5_000_000
    assert int(b.sequence[0]) == int(a.sequence[-1]) + 1
    assert la.end_time_ns == lb.start_time_ns
    # temperature carries over: no jump at the boundary beyond a few sensor steps
    assert np.abs(b.temperature_c[0] - a.temperature_c[-1]).max() < 0.2
