"""Input encoders: features in [0, 1] -> binary input spikes. The card's `encoder` names one.

- `rate`: each input fires in a step with probability equal to its normalised amplitude (the
  paper's coding; 192 inputs).
- `rate+delta`: the rate-coded 192 inputs, then ON and OFF events of the pressure taxels, as
  send-on-delta e-skins emit them: taxel k's ON input fires in step t iff its normalised pressure
  rose by more than `delta_threshold` since step t - 1, OFF iff it fell by more; the window starts
  from no touch (pressure 0 before its first step). 192 + 144 ON + 144 OFF = 480 inputs.
  Deterministic: a touch's onset, release and movement reach the network in the step they happen,
  where rate coding only tells levels, and noisily.

numpy's generator, not torch.bernoulli: it is several times faster at these sizes, and one
generator makes the spikes identical for the numpy and torch inference paths.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools.errors import ModelError
from etouch_tools.snn.features import N_FEATURES, N_PRESSURE, PRESSURE

ENCODERS = ("rate", "rate+delta")
RULES = {
    "rate": "spike iff U[0,1) < feature, per input per step",
    "rate+delta": "inputs 0-191: spike iff U[0,1) < feature, per input per step; 192-335: pressure taxel ON, "
                  "spike iff x[t] - x[t-1] > delta_threshold; 336-479: OFF, spike iff x[t-1] - x[t] > delta_threshold "
                  "(x: normalised pressure, x[-1] = 0 at each window's start)",
}


def check_encoder(kind: str, *, where: str = "") -> str:
    """`kind` if it names an encoder; else ModelError, prefixed with `where` (a model's path)."""
    if kind not in ENCODERS:
        prefix = f"{where}: " if where else ""
        raise ModelError(f"{prefix}unknown input encoder {kind!r} (known: {', '.join(ENCODERS)})")
    return kind


def n_inputs(kind: str) -> int:
    """The network's input count under an encoder."""
    return N_FEATURES + 2 * N_PRESSURE if kind == "rate+delta" else N_FEATURES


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


def encode(windows: np.ndarray, rng: np.random.Generator, *, kind: str = "rate", delta_threshold: float = 0.0) -> np.ndarray:
    """(B, T, 192) features -> (B, T, n_inputs(kind)) bool input spikes (one rate draw per feature)."""
    spikes = rate_encode(windows, rng)
    if check_encoder(kind) == "rate":
        return spikes
    return np.concatenate([spikes, delta_encode(np.asarray(windows)[..., PRESSURE], delta_threshold)], axis=2)


def encoder_card(kind: str, *, seed: int, delta_threshold: float) -> dict[str, Any]:
    """The card's `encoder` section."""
    card: dict[str, Any] = {"kind": kind, "rule": RULES[kind], "generator": "numpy PCG64 (np.random.default_rng)", "seed": seed}
    if kind == "rate+delta":
        card["delta_threshold"] = delta_threshold
    return card
