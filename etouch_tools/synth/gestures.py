"""Touch gestures as contacts, and the per-class programs that choose them.

A `Contact` is one hand touching the skin: a few elliptic footprints (fingertips, flat
fingers, palm) that move together along a path, under a force envelope. Every size is in
mm, every pressure in kPa, every time in seconds since the simulator started. The class
programs draw gestures and their parameters from per-class distributions; comfort and
affection share gestures (holds, strokes) with overlapping parameters on purpose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from etouch_tools.synth.subject import Subject

# Footprint semi-axes (mm) for an average hand; a subject's hand_scale multiplies them.
FINGERTIP_MM = (6.5, 5.0)
FLAT_FINGER_MM = (13.0, 6.5)
PALM_MM = (26.0, 22.0)
FINGER_SPACING_MM = 17.0
KNUCKLE_MM = (6.0, 5.0)  # a fist lands on its knuckles
KNUCKLE_SPACING_MM = 10.0
# Median force level (kPa for a weight-1 footprint) per class, before the person's force_scale.
STRESS_KPA, NEUTRAL_KPA, COMFORT_KPA, AFFECTION_KPA = 27.0, 25.0, 27.0, 38.0


@dataclass
class Contact:
    """One hand on the skin: footprints moving together under one force envelope."""

    t_on_s: float  # start of the press (force starts rising)
    t_off_s: float  # start of the release (force starts falling)
    rise_s: float
    fall_s: float
    peak_kpa: float  # peak pressure of a weight-1 footprint at full force
    x_mm: float  # path start (hand centre)
    y_mm: float
    blob_dx_mm: np.ndarray  # (b,) footprint offsets in the hand frame
    blob_dy_mm: np.ndarray
    blob_a_mm: np.ndarray  # (b,) semi-axes along the hand's x
    blob_b_mm: np.ndarray
    blob_weight: np.ndarray  # (b,) relative pressure of each footprint
    angle_rad: float = 0.0  # hand orientation (and stroke direction)
    speed_mm_s: float = 0.0  # stroke speed; 0 = stays put
    span_mm: float = 0.0  # back-and-forth stroke length
    tremor_hz: float = 0.0
    tremor_amp: float = 0.0  # fraction of the force
    pulse_hz: float = 0.0  # squeeze pulses
    pulse_depth: float = 0.0
    wobble: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (k, [hz, amp, phase]) irregular force
    phase: float = 0.0
    temperature_c: float = 33.0  # skin temperature of the touching hand part
    approach_s: float = 0.3  # proximity rises over this before contact
    retreat_s: float = 0.3  # and falls over this after release
    hover_s: float = 0.0  # the hand lingers near the skin this long before and after touching
    hover_level: float = 0.0  # proximity while it lingers (0-1)

    @property
    def t_end_s(self) -> float:
        return self.t_off_s + self.fall_s

    @property
    def reach_mm(self) -> float:
        """Radius around the path that the footprints can cover."""
        return float(np.max(np.hypot(self.blob_dx_mm, self.blob_dy_mm) + np.maximum(self.blob_a_mm, self.blob_b_mm)))

    def envelope(self, t_s: np.ndarray) -> np.ndarray:
        """Force envelope 0..1 (smooth rise, plateau, smooth fall)."""
        up = _smoothstep((t_s - self.t_on_s) / max(self.rise_s, 1e-3))
        down = 1.0 - _smoothstep((t_s - self.t_off_s) / max(self.fall_s, 1e-3))
        return up * down

    def modulation(self, t_s: np.ndarray) -> np.ndarray:
        """Force modulation around 1: tremor, squeeze pulses, irregular wobble."""
        m = np.ones_like(t_s)
        tau = t_s - self.t_on_s
        if self.tremor_amp:
            m += self.tremor_amp * np.sin(2 * np.pi * self.tremor_hz * tau + self.phase)
        if self.pulse_depth:
            m *= 1.0 - self.pulse_depth * 0.5 * (1.0 - np.cos(2 * np.pi * self.pulse_hz * tau))
        for hz, amp, ph in self.wobble:
            m += amp * np.sin(2 * np.pi * hz * tau + ph)
        return np.maximum(m, 0.0)

    def centre(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand centre (mm) over time: back-and-forth along the hand's direction when stroking."""
        if self.speed_mm_s <= 0 or self.span_mm <= 0:
            return np.full_like(t_s, self.x_mm), np.full_like(t_s, self.y_mm)
        travelled = np.maximum(t_s - self.t_on_s, 0.0) * self.speed_mm_s / self.span_mm
        tri = np.abs((travelled + 1.0) % 2.0 - 1.0)  # 1 -> 0 -> 1 ...: starts at one end
        along = (0.5 - tri) * self.span_mm
        return self.x_mm + along * np.cos(self.angle_rad), self.y_mm + along * np.sin(self.angle_rad)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# -- hands --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Patch:
    """The skin patch a gesture lands on (mm)."""

    width_mm: float
    height_mm: float

    def point(self, rng: np.random.Generator, margin: float = 0.2) -> tuple[float, float]:
        return (
            float(rng.uniform(margin, 1 - margin) * self.width_mm),
            float(rng.uniform(margin, 1 - margin) * self.height_mm),
        )


def _hand(kind: str, fingers: int, subject: Subject, rng: np.random.Generator) -> dict[str, Any]:
    """Footprints of a hand part: 'tip' fingertips, 'flat' fingers, 'palm', 'grip' (tips + thumb), 'fist' (knuckles)."""
    s = subject.hand_scale * float(rng.uniform(0.9, 1.1))
    spacing = FINGER_SPACING_MM * s
    offs = (np.arange(fingers) - (fingers - 1) / 2.0) * spacing
    if kind == "tip":
        a, b = FINGERTIP_MM
        dx, dy = np.zeros(fingers), offs
        aa, bb, w = np.full(fingers, a * s), np.full(fingers, b * s), np.ones(fingers)
    elif kind == "flat":
        a, b = FLAT_FINGER_MM
        dx, dy = rng.normal(0, 1.5, fingers), offs * 0.9
        aa, bb, w = np.full(fingers, a * s), np.full(fingers, b * s), np.full(fingers, 0.8)
    elif kind == "palm":
        a, b = PALM_MM
        # palm plus the flat fingers beyond it
        dx = np.concatenate([[0.0], np.full(fingers, a * s + FLAT_FINGER_MM[0] * s * 0.8)])
        dy = np.concatenate([[0.0], offs * 0.8])
        aa = np.concatenate([[a * s], np.full(fingers, FLAT_FINGER_MM[0] * s)])
        bb = np.concatenate([[b * s], np.full(fingers, FLAT_FINGER_MM[1] * s)])
        w = np.concatenate([[0.7], np.full(fingers, 0.9)])
    elif kind == "fist":
        a, b = KNUCKLE_MM
        dx, dy = np.zeros(fingers), (np.arange(fingers) - (fingers - 1) / 2.0) * KNUCKLE_SPACING_MM * s
        aa, bb, w = np.full(fingers, a * s), np.full(fingers, b * s), np.ones(fingers)
    elif kind == "grip":
        # fingertips on one side and the thumb opposite: a grab around a limb
        a, b = FINGERTIP_MM
        thumb_dx = -2.2 * spacing
        dx = np.concatenate([np.zeros(fingers), [thumb_dx]])
        dy = np.concatenate([offs, [float(rng.normal(0, spacing * 0.3))]])
        aa = np.full(fingers + 1, a * s * 1.15)
        bb = np.full(fingers + 1, b * s * 1.15)
        w = np.concatenate([np.ones(fingers), [1.2]])
    else:
        raise ValueError(kind)
    w = w * rng.uniform(0.8, 1.2, len(w))  # uneven load across fingers
    w = w / s**2  # the same force over a bigger hand is a lower pressure
    return {"blob_dx_mm": dx, "blob_dy_mm": dy, "blob_a_mm": aa, "blob_b_mm": bb, "blob_weight": w}


def _lognormal(rng: np.random.Generator, median: float, sigma: float) -> float:
    return float(median * np.exp(rng.normal(0.0, sigma)))


def _intervals(rng: np.random.Generator, n: int, mean_s: float, cv: float) -> np.ndarray:
    """n gaps with the given mean and coefficient of variation (gamma distributed)."""
    if n <= 0:
        return np.zeros(0)
    cv = max(cv, 1e-3)
    shape = 1.0 / cv**2
    return rng.gamma(shape, mean_s / shape, n)


# -- gestures -----------------------------------------------------------------------------------


def _contact(
    rng: np.random.Generator,
    subject: Subject,
    patch: Patch,
    *,
    kind: str,
    fingers: int,
    t_on: float,
    hold_s: float,
    rise_s: float,
    fall_s: float,
    peak_kpa: float,
    approach_s: float,
    retreat_s: float,
    at: tuple[float, float] | None = None,
    **extra: Any,
) -> Contact:
    x, y = at if at is not None else patch.point(rng)
    temp = subject.palm_temperature_c if kind == "palm" else subject.finger_temperature_c
    return Contact(
        t_on_s=t_on,
        t_off_s=t_on + rise_s + hold_s,
        rise_s=rise_s,
        fall_s=fall_s,
        peak_kpa=peak_kpa * subject.force_scale,
        x_mm=x,
        y_mm=y,
        angle_rad=float(rng.uniform(0, 2 * np.pi)),
        phase=float(rng.uniform(0, 2 * np.pi)),
        temperature_c=temp + float(rng.normal(0, 0.3)),
        approach_s=approach_s * subject.approach_scale,
        retreat_s=retreat_s * subject.approach_scale,
        **_hand(kind, fingers, subject, rng),
        **extra,
    )


def _wobble(rng: np.random.Generator, amp: float, k: int = 3) -> np.ndarray:
    return np.column_stack([rng.uniform(0.7, 5.0, k), rng.uniform(0.3, 1.0, k) * amp / k, rng.uniform(0, 2 * np.pi, k)])


def _taps(rng, subject, patch, t0, avail, *, n, mean_gap_s, cv, dur_s, peak, peak_sigma, kind, fingers,
          rise_s, approach_s, retreat_s, same_spot, spot_jitter_mm, tremor=0.0, hover=(0.0, 0.0)) -> list[Contact]:
    """A train of short contacts (taps, pokes, pats)."""
    spot = patch.point(rng)
    gaps = _intervals(rng, n - 1, mean_gap_s / subject.tempo_scale, cv * subject.jitter_scale)
    starts = t0 + np.concatenate([[0.0], np.cumsum(gaps)])
    out = []
    for t in starts:
        d = max(0.03, float(rng.normal(dur_s, dur_s * 0.15 * subject.jitter_scale)))
        rise = min(rise_s, d * 0.45)
        fall = rise * 1.2
        if t + d + fall > t0 + avail:
            break
        at = (spot[0] + rng.normal(0, spot_jitter_mm), spot[1] + rng.normal(0, spot_jitter_mm)) if same_spot else None
        out.append(_contact(rng, subject, patch, kind=kind, fingers=fingers, t_on=float(t), hold_s=max(d - rise, 0.0),
                            rise_s=rise, fall_s=fall, peak_kpa=_lognormal(rng, peak, peak_sigma),
                            approach_s=approach_s, retreat_s=retreat_s, at=at,
                            tremor_hz=float(rng.uniform(8, 12)), tremor_amp=tremor,
                            hover_s=hover[0], hover_level=hover[1]))
    return out


def _hold(rng, subject, patch, t0, avail, *, dur_range, peak, peak_sigma, kind, fingers, rise_range,
          approach_s, retreat_s, speed=0.0, span=0.0, tremor=0.0, pulse=(0.0, 0.0), wobble=0.0,
          hover=(0.0, 0.0)) -> list[Contact]:
    """One sustained contact (press, hold, grab, stroke) fitting in the time available."""
    rise = float(rng.uniform(*rise_range))
    fall = rise * float(rng.uniform(0.8, 1.6))
    dur = min(float(rng.uniform(*dur_range)), avail - rise - fall - 0.02)
    if dur <= 0.05:
        return []
    span_mm = min(span, 0.85 * max(patch.width_mm, patch.height_mm)) if span else 0.0
    c = _contact(rng, subject, patch, kind=kind, fingers=fingers, t_on=t0, hold_s=dur, rise_s=rise, fall_s=fall,
                 peak_kpa=_lognormal(rng, peak, peak_sigma), approach_s=approach_s, retreat_s=retreat_s,
                 speed_mm_s=speed * subject.tempo_scale, span_mm=span_mm,
                 tremor_hz=float(rng.uniform(7, 12)), tremor_amp=tremor,
                 pulse_hz=pulse[0] * subject.tempo_scale, pulse_depth=pulse[1],
                 wobble=_wobble(rng, wobble * subject.jitter_scale) if wobble else np.zeros((0, 3)),
                 hover_s=hover[0] * subject.approach_scale, hover_level=hover[1])
    return [c]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# Class programs, calibrated in generator 2.0 (docs/calibration.md) on real touch relative to
# each person: peak pressures from the emotion-labelled trials (stress 1.1-1.4x, comfort about
# 0.87x a person's median), contact area and durations from the gesture-labelled development
# captures (a punch covers about half the skin a stroke does and ends after about 0.5 s).


def _stress(rng, s, p, t0, avail):
    g = rng.choice(["punch", "grab", "slap"], p=[0.6, 0.25, 0.15])
    ap, rt = _u(rng, 0.04, 0.15), _u(rng, 0.06, 0.2)
    if g == "punch":
        return "punch", _taps(rng, s, p, t0, avail, n=int(rng.integers(1, 3)), mean_gap_s=_u(rng, 0.5, 1.0),
                              cv=_u(rng, 0.3, 0.6), dur_s=_u(rng, 0.2, 0.5), peak=STRESS_KPA, peak_sigma=0.3,
                              kind="fist", fingers=int(rng.integers(2, 4)), rise_s=0.02, approach_s=ap, retreat_s=rt, same_spot=False,
                              spot_jitter_mm=0.0, tremor=0.1)
    if g == "grab":
        return "sudden grab", _hold(rng, s, p, t0, avail, dur_range=(0.3, 0.9), peak=STRESS_KPA, peak_sigma=0.3,
                                    kind="grip", fingers=2, rise_range=(0.02, 0.06), approach_s=ap,
                                    retreat_s=rt, tremor=_u(rng, 0.08, 0.22), wobble=_u(rng, 0.3, 0.6))
    return "slap", _taps(rng, s, p, t0, avail, n=int(rng.integers(1, 3)), mean_gap_s=_u(rng, 0.5, 1.0),
                         cv=_u(rng, 0.3, 0.6), dur_s=_u(rng, 0.1, 0.25), peak=STRESS_KPA * 0.8, peak_sigma=0.3,
                         kind="palm", fingers=2, rise_s=0.012, approach_s=ap * 0.7, retreat_s=rt, same_spot=False,
                         spot_jitter_mm=0.0)


def _neutral(rng, s, p, t0, avail):
    g = rng.choice(["taps", "grab", "press"], p=[0.45, 0.35, 0.2])
    ap, rt = _u(rng, 0.12, 0.3), _u(rng, 0.12, 0.3)
    if g == "taps":
        return "taps", _taps(rng, s, p, t0, avail, n=int(rng.integers(1, 4)), mean_gap_s=_u(rng, 0.6, 1.2),
                             cv=_u(rng, 0.04, 0.12), dur_s=_u(rng, 0.5, 0.9), peak=NEUTRAL_KPA * 0.8, peak_sigma=0.3,
                             kind="flat", fingers=int(rng.integers(2, 5)), rise_s=0.15, approach_s=ap, retreat_s=rt,
                             same_spot=True, spot_jitter_mm=1.5)
    if g == "grab":
        return "grab", _hold(rng, s, p, t0, avail, dur_range=(0.8, 1.8), peak=NEUTRAL_KPA, peak_sigma=0.3, kind="grip",
                             fingers=4, rise_range=(0.15, 0.35), approach_s=ap, retreat_s=rt,
                             wobble=0.1)
    return "press", _hold(rng, s, p, t0, avail, dur_range=(0.4, 1.2), peak=NEUTRAL_KPA, peak_sigma=0.3, kind="flat",
                          fingers=int(rng.integers(2, 4)), rise_range=(0.1, 0.25), approach_s=ap, retreat_s=rt)


def _comfort(rng, s, p, t0, avail):
    g = rng.choice(["slow stroke", "gentle hold"], p=[0.75, 0.25])
    ap, rt = _u(rng, 0.5, 1.2), _u(rng, 0.5, 1.2)
    hov = (_u(rng, 0.2, 0.8), _u(rng, 0.25, 0.55))  # a gentle hand hesitates near the skin
    if g == "slow stroke":
        kind = rng.choice(["flat", "palm"], p=[0.4, 0.6])
        return "slow stroke", _hold(rng, s, p, t0, avail, dur_range=(1.0, 2.4), peak=COMFORT_KPA, peak_sigma=0.3,
                                    kind=str(kind), fingers=int(rng.integers(3, 5)), rise_range=(0.3, 0.6),
                                    approach_s=ap, retreat_s=rt, hover=hov, speed=_u(rng, 15, 50),
                                    span=_u(rng, 25, 60), wobble=0.05)
    return "gentle hold", _hold(rng, s, p, t0, avail, dur_range=(1.0, 2.4), peak=COMFORT_KPA, peak_sigma=0.3,
                                kind=str(rng.choice(["flat", "palm"], p=[0.5, 0.5])), fingers=int(rng.integers(3, 5)),
                                rise_range=(0.3, 0.6), approach_s=ap, retreat_s=rt, hover=hov, wobble=0.05)


def _affection(rng, s, p, t0, avail):
    g = rng.choice(["hug", "tickle", "caress"], p=[0.45, 0.3, 0.25])
    ap, rt = _u(rng, 0.35, 0.8), _u(rng, 0.35, 0.8)
    hov = (_u(rng, 0.15, 0.6), _u(rng, 0.35, 0.7))  # and stays close
    if g == "hug":
        return "hug", _hold(rng, s, p, t0, avail, dur_range=(1.8, 3.2), peak=AFFECTION_KPA, peak_sigma=0.3,
                            kind="palm", fingers=4, rise_range=(0.4, 0.8), approach_s=ap, retreat_s=rt, hover=hov,
                            pulse=(_u(rng, 0.3, 0.8), _u(rng, 0.05, 0.15)), wobble=0.05)
    if g == "tickle":
        return "tickle", _hold(rng, s, p, t0, avail, dur_range=(1.5, 3.0), peak=AFFECTION_KPA * 0.85, peak_sigma=0.3,
                               kind="tip", fingers=int(rng.integers(3, 5)), rise_range=(0.1, 0.3), approach_s=ap,
                               retreat_s=rt, hover=hov, speed=_u(rng, 60, 120), span=_u(rng, 15, 35),
                               wobble=_u(rng, 0.15, 0.3))
    return "caress", _hold(rng, s, p, t0, avail, dur_range=(1.5, 3.0), peak=AFFECTION_KPA, peak_sigma=0.3,
                           kind=str(rng.choice(["palm", "flat"])), fingers=int(rng.integers(3, 5)),
                           rise_range=(0.3, 0.6), approach_s=ap, retreat_s=rt, hover=hov, speed=_u(rng, 25, 70),
                           span=_u(rng, 25, 60), wobble=0.05)


PROGRAMS = {"stress": _stress, "neutral": _neutral, "comfort": _comfort, "affection": _affection}

# Hand temperature shift (degC: mean, sd) with the emotion: stress constricts the skin's vessels
# (colder fingers), closeness and relaxation dilate them (warmer hands).
# Pause between bouts (s): uneven so that every class makes about as many touches per trial
# as real emotional touch does (the same person's count varies 0.8-1.2x across emotions).
PAUSE_S = {"stress": (0.8, 2.0), "neutral": (0.6, 1.6), "comfort": (0.3, 1.0), "affection": (0.3, 1.0)}
HAND_WARMTH_C = {"stress": (-1.5, 0.5), "neutral": (0.0, 0.4), "comfort": (0.3, 0.4), "affection": (1.5, 0.5)}


def sample_interaction(
    class_name: str, *, t0_s: float, duration_s: float, subject: Subject, patch: Patch, rng: np.random.Generator
) -> tuple[str, list[Contact]]:
    """Gestures of one class filling [t0_s, t0_s + duration_s): bouts separated by pauses.

    Returns the gesture text (distinct gestures, in order) and the contacts.
    """
    program = PROGRAMS[class_name]
    warmth_c = float(rng.normal(*HAND_WARMTH_C[class_name]))
    end = t0_s + duration_s
    t = t0_s + float(rng.uniform(0.15, 0.8))
    names: list[str] = []
    contacts: list[Contact] = []
    while end - t > 0.4:
        name, got = program(rng, subject, patch, t, end - t - 0.05)
        if not got:
            break
        if name not in names:
            names.append(name)
        for c in got:
            c.temperature_c += warmth_c
        contacts += got
        t = max(c.t_end_s for c in got) + float(rng.uniform(*PAUSE_S[class_name]))
    return ", ".join(names) or "no touch", contacts
