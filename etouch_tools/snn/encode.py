"""Input encoders: features in [0, 1] -> binary input spikes. The card's `encoder` names one.

- `rate`: each input fires in a step with probability equal to its normalised amplitude (the
  paper's coding; 192 inputs).
- `rate+delta`: the rate-coded 192 inputs, then ON and OFF events of the pressure taxels, as
  send-on-delta e-skins emit them: taxel k's ON input fires in step t iff its normalised pressure
  rose by more than `delta_threshold` since step t - 1, OFF iff it fell by more; the window starts
  from no touch (pressure 0 before its first step). 192 + 144 ON + 144 OFF = 480 inputs.
  Deterministic: a touch's onset, release and movement reach the network in the step they happen,
  where rate coding only tells levels, and noisily.
- `rate+delta+global`: the 480 inputs of rate+delta, then 120 population-coded global channels
  (`global_encode`): per step, the pressure image's total load, contact area, centroid row and
  column (`snn.series`, the touch features' series) and centroid speed, each as 8 inputs, then
  the rises (ON) and falls (OFF) of those five since the step before, 8 inputs each. The numbers
  the feature references classify on, seen by the network step by step. Deterministic too.

numpy's generator, not torch.bernoulli: it is several times faster at these sizes, and one
generator makes the spikes identical for the numpy and torch inference paths.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools.errors import ModelError
from etouch_tools.snn.features import N_FEATURES, N_PRESSURE, PRESSURE
from etouch_tools.snn.series import ROWS, pressure_series

ENCODERS = ("rate", "rate+delta", "rate+delta+global")

# The global channels' population code (a model's card records it; another one is refused at load).
GLOBAL_CONTACT = 0.05  # a taxel is in contact above this normalised pressure (5 sigma of train's noise)
GLOBAL_LEVELS = 8  # inputs per channel
# thermometer ladders, level k fires iff the value >= LADDER[k] (doubling: 8 inputs span 2^7)
AMOUNT_LADDER = tuple(float(2**k) for k in range(GLOBAL_LEVELS))  # load (taxels at full scale), area (taxels)
MOTION_LADDER = tuple(float(2**k) / 16 for k in range(GLOBAL_LEVELS))  # centroid moves and speed (taxels / step)
GLOBAL_SCALARS = ("load", "area", "row", "col", "speed")
N_GLOBAL = 3 * len(GLOBAL_SCALARS) * GLOBAL_LEVELS  # levels, ON, OFF
GLOBAL_RULE = (
    f"per step, from x (normalised pressure, 144 taxels): load = sum(x), area = taxels with x > {GLOBAL_CONTACT:g}, "
    "row, col = load-weighted centroid (taxels), speed = centroid distance moved since the step before "
    "(0 unless in contact, area >= 1, at both); before the window, no touch (all 0). "
    f"Levels: load and area thermometer, input k spikes iff value >= 2^k (k = 0..{GLOBAL_LEVELS - 1}); "
    f"speed thermometer, iff speed >= 2^k / 16; row, col place code: input k spikes iff in contact and "
    f"floor(centroid * {GLOBAL_LEVELS} / {ROWS}) = k. ON / OFF of each of the five: input k spikes iff its "
    "rise / fall since the step before >= the same ladder (load, area: 2^k; row, col, speed: 2^k / 16; "
    "row, col only in contact at both steps). Order: levels of load, area, row, col, speed, then their ON, then their OFF"
)
RULES = {
    "rate": "spike iff U[0,1) < feature, per input per step",
    "rate+delta": "inputs 0-191: spike iff U[0,1) < feature, per input per step; 192-335: pressure taxel ON, "
                  "spike iff x[t] - x[t-1] > delta_threshold; 336-479: OFF, spike iff x[t-1] - x[t] > delta_threshold "
                  "(x: normalised pressure, x[-1] = 0 at each window's start)",
}
RULES["rate+delta+global"] = (RULES["rate+delta"] + f"; {N_FEATURES + 2 * N_PRESSURE}-{N_FEATURES + 2 * N_PRESSURE + N_GLOBAL - 1}: "
                              "global channels: " + GLOBAL_RULE)


def check_encoder(kind: str, *, where: str = "") -> str:
    """`kind` if it names an encoder; else ModelError, prefixed with `where` (a model's path)."""
    if kind not in ENCODERS:
        prefix = f"{where}: " if where else ""
        raise ModelError(f"{prefix}unknown input encoder {kind!r} (known: {', '.join(ENCODERS)})")
    return kind


def has_delta(kind: str) -> bool:
    """Whether an encoder emits the taxels' ON/OFF events (and so reads a delta threshold)."""
    return kind in ("rate+delta", "rate+delta+global")


def n_inputs(kind: str) -> int:
    """The network's input count under an encoder."""
    return N_FEATURES + (2 * N_PRESSURE if has_delta(kind) else 0) + (N_GLOBAL if kind == "rate+delta+global" else 0)


def encoder_inputs(kind: str) -> dict[str, str]:
    """The card's `inputs` entries of what an encoder appends to the 192 rate-coded features."""
    out = {}
    if has_delta(kind):
        out["192-479"] = "pressure ON (192-335) and OFF (336-479) events of the 144 taxels (the encoder's rule)"
    if kind == "rate+delta+global":
        out[f"480-{479 + N_GLOBAL}"] = (f"global channels, {GLOBAL_LEVELS} inputs each: levels (480-519), ON (520-559), "
                                        f"OFF (560-599) of {', '.join(GLOBAL_SCALARS)} (the encoder's rule)")
    return out


def rate_encode(features: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(..., n) features in [0, 1] -> bool spikes of the same shape: spike iff u < feature, u ~ U[0, 1).

    Values outside [0, 1] act as 0 (never fires) and 1 (always fires)."""
    features = np.asarray(features, dtype=np.float32)
    return rng.random(features.shape, dtype=np.float32) < features


def delta_encode(pressure: np.ndarray, threshold: float) -> np.ndarray:
    """(B, T, n) normalised pressure -> (B, T, 2n) bool: ON events, then OFF events (x[-1] = 0)."""
    x = np.asarray(pressure, dtype=np.float32)
    change = np.diff(x, axis=1, prepend=np.zeros_like(x[:, :1]))
    th = np.float32(threshold)
    return np.concatenate([change > th, change < -th], axis=2)


# each scalar's ladder, in GLOBAL_SCALARS order (row and column levels are a place code instead)
_LADDERS = np.array([AMOUNT_LADDER, AMOUNT_LADDER, MOTION_LADDER, MOTION_LADDER, MOTION_LADDER])
_PLACES = np.arange(GLOBAL_LEVELS)


def global_encode(pressure: np.ndarray) -> np.ndarray:
    """(B, T, 144) normalised pressure -> (B, T, N_GLOBAL) bool global channels (GLOBAL_RULE)."""
    x = np.clip(np.asarray(pressure, np.float64), 0.0, None)
    s = pressure_series(x, contact=GLOBAL_CONTACT)
    area = np.rint(s.area * N_PRESSURE)  # taxels in contact
    touching = area >= 1
    both = touching.copy()  # in contact now and at the step before
    both[:, 0] = False
    both[:, 1:] &= touching[:, :-1]
    place = np.where(touching[..., None], np.stack([s.row, s.col], axis=-1), 0.0)  # (B, T, 2)
    moved = np.diff(place, axis=1, prepend=np.zeros_like(place[:, :1]))
    speed = np.where(both, np.hypot(moved[..., 0], moved[..., 1]), 0.0)
    series = np.stack([s.load, area, place[..., 0], place[..., 1], speed], axis=-1)  # (B, T, 5)
    change = np.diff(series, axis=1, prepend=np.zeros_like(series[:, :1]))
    change[..., 2:4] = np.where(both[..., None], change[..., 2:4], 0.0)  # arriving or leaving is not moving
    levels = series[..., None] >= _LADDERS  # (B, T, 5, levels) thermometers
    bins = np.clip(np.floor(place * GLOBAL_LEVELS / ROWS), 0, GLOBAL_LEVELS - 1)
    levels[..., 2:4, :] = touching[..., None, None] & (bins[..., None] == _PLACES)
    out = np.concatenate([levels, change[..., None] >= _LADDERS, -change[..., None] >= _LADDERS], axis=2)
    return out.reshape(*out.shape[:2], N_GLOBAL)


def encode(windows: np.ndarray, rng: np.random.Generator, *, kind: str = "rate", delta_threshold: float = 0.0) -> np.ndarray:
    """(B, T, 192) features -> (B, T, n_inputs(kind)) bool input spikes (one rate draw per feature)."""
    spikes = rate_encode(windows, rng)
    if check_encoder(kind) == "rate":
        return spikes
    pressure = np.asarray(windows)[..., PRESSURE]
    parts = [spikes, delta_encode(pressure, delta_threshold)]
    if kind == "rate+delta+global":
        parts.append(global_encode(pressure))
    return np.concatenate(parts, axis=2)


NOISE_PER_MAD = 1.4826  # a normal distribution's standard deviation per median absolute deviation


def step_change_noise(pressure: list[np.ndarray]) -> float:
    """The noise of normalised pressure from one step to the next: 1.4826 x the median of
    |x[t] - x[t-1]| over every taxel and step of the sessions given ((n_steps, 144) each). The
    median is robust: touch changes few taxels, so on a noisy pad it measures the noise, and on a
    quiet one (taxels at rest sit at 0) it is 0."""
    changes = [np.abs(np.diff(np.asarray(p, np.float32), axis=0)).ravel() for p in pressure if len(p) > 1]
    return float(NOISE_PER_MAD * np.median(np.concatenate(changes))) if changes else 0.0


def noise_delta_threshold(pressure: list[np.ndarray], *, z: float, floor: float) -> float:
    """The ON/OFF threshold for a pad's noise: z x its step-change noise (`step_change_noise`),
    never below `floor` (the configured threshold) and at most 0.95 (a change of the whole scale still fires)."""
    return float(min(max(floor, z * step_change_noise(pressure)), 0.95))


def _global_card() -> dict[str, Any]:
    return {"contact": GLOBAL_CONTACT, "levels": GLOBAL_LEVELS, "amount_ladder": list(AMOUNT_LADDER),
            "motion_ladder": list(MOTION_LADDER), "scalars": list(GLOBAL_SCALARS)}


def encoder_card(kind: str, *, seed: int, delta_threshold: float) -> dict[str, Any]:
    """The card's `encoder` section."""
    card: dict[str, Any] = {"kind": kind, "rule": RULES[kind], "generator": "numpy PCG64 (np.random.default_rng)", "seed": seed}
    if has_delta(kind):
        card["delta_threshold"] = delta_threshold
    if kind == "rate+delta+global":
        card["global"] = _global_card()
    return card


def encoder_options(card: dict[str, Any], *, where: str = "") -> dict[str, Any]:
    """A card's `encoder` section -> the keyword options of `encode` (besides kind). A global code
    other than this tool's (another contact floor or ladder) is refused: it cannot be reproduced."""
    kind = check_encoder(str(card.get("kind", "rate")), where=where)
    if kind == "rate+delta+global" and card.get("global") != _global_card():
        prefix = f"{where}: " if where else ""
        raise ModelError(f"{prefix}the card's global channels {card.get('global')!r} differ from this tool's "
                         f"{_global_card()!r}: a newer or foreign encoder")
    return {"delta_threshold": float(card.get("delta_threshold", 0.0))}
