"""The model's decision rule: how output spike counts become class probabilities and when an
estimate is "unsure". Stored in the model card (`decision`), applied in one place (`SNNModel.infer`
calls `Decision.probabilities`), so classify (file, batch and live), evaluate and study all see
the same calibrated estimate.

    p = softmax(counts / temperature + log_prior_shift)
    unsure  iff  top-1 p - top-2 p < unsure_margin

The identity (temperature 1, no shift, margin 0) is what every model without a `decision` in its
card gets: p = softmax(counts), never unsure, the probabilities of models made before it.

Fitting (`fit_decision`), on held-out windows the model was not trained on:
1. temperature: the one that minimises the mean negative log-likelihood of the true classes
   (a log-spaced grid, then a finer grid around the best point: deterministic, no optimiser state);
2. prior shift: with that temperature, the per-class log shift that makes the mean predicted
   probability of every class equal to its share in a balanced set (1 / classes), found by fixed-point
   iteration (b_k -= log(K * mean p_k)), centred to sum 0 (a common shift changes nothing);
3. margin: the quantile of the top-1 - top-2 gaps of the wrong answers at `unsure_wrong_share`,
   so that share of the held-out wrong answers becomes unsure (0 when nothing is wrong).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from etouch_tools.errors import InvalidDataError, ModelError

TEMPERATURE_RANGE = (0.01, 100.0)  # counts span 0-40 at 40 steps a window: 0.01 and 100 are ample bounds
MAX_SHIFT = 20.0  # a log prior shift beyond e^20 is no calibration
# log of a probability that underflowed: float32's smallest normal, so that the logs of float32
# probabilities recover count gaps up to 87 exactly enough (a 40-step window's gaps are <= 40)
PROB_FLOOR = float(np.finfo(np.float32).tiny)
NLL_FLOOR = 1e-12  # a true class given probability 0 costs -log(1e-12) = 27.6, not infinity


@dataclass(frozen=True)
class Decision:
    temperature: float = 1.0
    log_prior_shift: tuple[float, ...] | None = None  # one per class (card order), None: no shift
    unsure_margin: float = 0.0  # top-1 minus top-2 probability below this: unsure (0: never)

    def __post_init__(self) -> None:
        t = self.temperature
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) \
                or not TEMPERATURE_RANGE[0] <= t <= TEMPERATURE_RANGE[1]:
            raise InvalidDataError(f"decision temperature must be a finite number in [{TEMPERATURE_RANGE[0]:g}, "
                                   f"{TEMPERATURE_RANGE[1]:g}], got {t!r}")
        m = self.unsure_margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or not 0.0 <= m <= 1.0:
            raise InvalidDataError(f"decision unsure_margin must be a finite number in [0, 1], got {m!r}")
        if self.log_prior_shift is not None:
            shift = tuple(self.log_prior_shift)
            if not shift or not all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
                                    and abs(v) <= MAX_SHIFT for v in shift):
                raise InvalidDataError(f"decision log_prior_shift must be finite numbers in [-{MAX_SHIFT:g}, {MAX_SHIFT:g}]")
            object.__setattr__(self, "log_prior_shift", tuple(float(v) for v in shift))

    @property
    def is_identity(self) -> bool:
        return self.temperature == 1.0 and not any(self.log_prior_shift or ()) and self.unsure_margin == 0.0

    def probabilities(self, logits: np.ndarray) -> np.ndarray:
        """(..., classes) logits (output spike counts) -> float32 probabilities."""
        z = np.asarray(logits, np.float64)
        if self.temperature != 1.0:
            z = z / self.temperature
        if self.log_prior_shift is not None:
            if len(self.log_prior_shift) != z.shape[-1]:
                raise ModelError(f"decision log_prior_shift has {len(self.log_prior_shift)} values for {z.shape[-1]} classes")
            z = z + np.asarray(self.log_prior_shift)
        z = np.exp(z - z.max(axis=-1, keepdims=True))
        return (z / z.sum(axis=-1, keepdims=True)).astype(np.float32)

    def from_probabilities(self, probabilities: np.ndarray) -> np.ndarray:
        """The same rule applied to uncalibrated probabilities (softmax of the counts): their logs
        are the counts up to a constant per row, which softmax ignores."""
        return self.probabilities(np.log(np.maximum(np.asarray(probabilities, np.float64), PROB_FLOOR)))

    def unsure(self, probabilities: np.ndarray) -> np.ndarray:
        """(...,) bool: top-1 minus top-2 probability below the margin (never when the margin is 0)."""
        p = np.asarray(probabilities, np.float64)
        if self.unsure_margin <= 0 or p.shape[-1] < 2:
            return np.zeros(p.shape[:-1], bool)
        top2 = np.sort(p, axis=-1)[..., -2:]
        return (top2[..., 1] - top2[..., 0]) < self.unsure_margin

    def to_json(self) -> dict[str, Any]:
        return {"temperature": float(self.temperature),
                "log_prior_shift": None if self.log_prior_shift is None else [float(v) for v in self.log_prior_shift],
                "unsure_margin": float(self.unsure_margin)}

    @classmethod
    def from_card(cls, card: Mapping[str, Any], *, where: str = "model") -> Decision:
        """The card's `decision` (absent or null: the identity); ModelError naming the field."""
        d = card.get("decision")
        if d is None:
            return cls()
        try:
            shift = d.get("log_prior_shift")
            decision = cls(temperature=d.get("temperature", 1.0), log_prior_shift=None if shift is None else tuple(shift),
                           unsure_margin=d.get("unsure_margin", 0.0))
        except (InvalidDataError, TypeError, AttributeError) as exc:
            raise ModelError(f"{where}: model card field decision: {exc}") from None
        n = len(card.get("class_names") or ())
        if decision.log_prior_shift is not None and len(decision.log_prior_shift) != n:
            raise ModelError(f"{where}: model card field decision.log_prior_shift has {len(decision.log_prior_shift)} "
                             f"values for {n} classes")
        return decision


def fit_decision(logits: np.ndarray, y: Sequence[int] | np.ndarray, *, from_probabilities: bool = False,
                 unsure_wrong_share: float = 0.5, prior_iterations: int = 200) -> tuple[Decision, dict[str, Any]]:
    """Fit the decision on held-out windows: (N, classes) logits (or probabilities with
    `from_probabilities`) and their true classes. Returns (decision, report): the report holds
    the NLL, the mean predicted shares and the unsure shares before and after, for the card."""
    z = np.asarray(logits, np.float64)
    if from_probabilities:
        z = np.log(np.maximum(z, PROB_FLOOR))
    labels = np.asarray(y, np.int64)
    if z.ndim != 2 or z.shape[1] < 2 or len(z) != len(labels) or not len(labels):
        raise InvalidDataError(f"fit_decision: need (N, classes >= 2) scores and N labels, got {z.shape} and {labels.shape}")
    if not np.isfinite(z).all() or labels.min() < 0 or labels.max() >= z.shape[1]:
        raise InvalidDataError("fit_decision: scores must be finite and labels class ids")
    if not 0.0 <= unsure_wrong_share < 1.0:
        raise InvalidDataError(f"fit_decision: unsure_wrong_share must be in [0, 1), got {unsure_wrong_share}")
    k = z.shape[1]
    temperature = _fit_temperature(z, labels)
    shift = _fit_prior_shift(z / temperature, prior_iterations)
    probs = Decision(temperature, tuple(shift)).probabilities(z)
    top2 = np.sort(probs, axis=1)[:, -2:]
    gap = top2[:, 1] - top2[:, 0]
    wrong = probs.argmax(1) != labels
    margin = float(np.quantile(gap[wrong], unsure_wrong_share)) if wrong.any() and unsure_wrong_share > 0 else 0.0
    margin = float(np.clip(round(margin, 6), 0.0, 1.0))
    decision = Decision(round(temperature, 6), tuple(round(float(v), 6) for v in shift), margin)
    identity = Decision().probabilities(z)
    unsure = decision.unsure(probs)
    report = {
        "windows": int(len(labels)), "classes": int(k),
        "nll_before": _nll(identity, labels), "nll_after": _nll(probs, labels),
        "mean_share_before": identity.mean(0).round(4).tolist(), "mean_share_after": probs.mean(0).round(4).tolist(),
        "accuracy_before": float((identity.argmax(1) == labels).mean()), "accuracy_after": float((~wrong).mean()),
        "unsure_wrong_share": float(unsure[wrong].mean()) if wrong.any() else 0.0,
        "unsure_right_share": float(unsure[~wrong].mean()) if (~wrong).any() else 0.0,
        "rule": f"temperature by NLL; log prior shift: mean predicted shares 1/{k}; "
                f"margin: {unsure_wrong_share:g} quantile of the wrong answers' top-1 - top-2 gaps",
    }
    return decision, report


def _nll(probs: np.ndarray, y: np.ndarray) -> float:
    return float(-np.log(np.maximum(probs[np.arange(len(y)), y], NLL_FLOOR)).mean())


def _fit_temperature(z: np.ndarray, y: np.ndarray) -> float:
    def nll(t: float) -> float:
        return _nll(Decision(t).probabilities(z), y)

    lo, hi = (math.log(v) for v in TEMPERATURE_RANGE)
    grid = np.clip(np.exp(np.linspace(lo, hi, 81)), *TEMPERATURE_RANGE)
    best = int(np.argmin([nll(float(t)) for t in grid]))
    fine = np.clip(np.exp(np.linspace(math.log(grid[max(0, best - 1)]), math.log(grid[min(len(grid) - 1, best + 1)]), 41)),
                   *TEMPERATURE_RANGE)
    return float(fine[int(np.argmin([nll(float(t)) for t in fine]))])


def _fit_prior_shift(scaled: np.ndarray, iterations: int) -> np.ndarray:
    k = scaled.shape[1]
    shift = np.zeros(k)
    for _ in range(iterations):
        zz = scaled + shift
        p = np.exp(zz - zz.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        step = np.log(np.maximum(k * p.mean(0), PROB_FLOOR))
        shift = np.clip(shift - step, -MAX_SHIFT, MAX_SHIFT)
        if np.abs(step).max() < 1e-9:
            break
    return np.clip(shift - shift.mean(), -MAX_SHIFT, MAX_SHIFT)
