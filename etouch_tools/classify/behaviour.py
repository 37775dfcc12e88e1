"""Behaviour generation: the class stream becomes robot commands.

Each decision takes the SNN's estimate for one window (class probabilities, hence the class and its
confidence) and the intensity of the human's touch in that window, and returns a command: grip
force (N), response delay (s), interaction intensity (0-1) and a response (what the robot does,
say "lean_in"; the human's touch is the gesture).

Safety and smoothness, in this order:
- hysteresis: the probabilities are smoothed (exponential average) and the answered class only
  changes when another class has led the smoothed estimate by `switch_margin` for
  `switch_decisions` decisions in a row, so one noisy window never flips the response;
- low confidence blends the targets toward hold still's (neutral's entry in the built-in map);
- at rest, before any estimate, the answered class is the rest class: the first class the map
  gives an entry whose response is `hold_still` (neutral in the built-in map), else the first
  estimate's leader;
- an unsure window (the model's decision: top-1 minus top-2 probability below its margin,
  snn/decision.py) is held still through the same rule: it switches no class, its confidence is
  taken as at most `min_confidence` (so the targets are hold still's) and its command says so
  (confidence <= min_confidence, response hold still's);
- grip force moves at most `force_rise_n_per_s` up and `force_fall_n_per_s` down (letting go is
  allowed to be faster than squeezing), and never exceeds `max_grip_force_n`.

The class -> response table is a behaviour map (`behaviour_map`; the built-in one for the four
emotions is `behaviour_default.json`, documented in docs/classes-and-behaviour.md); a class without
an entry holds still.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.classify.behaviour_map import HOLD_STILL, Response, default_map, resolve
from etouch_tools.errors import InvalidDataError

__all__ = ["HOLD_STILL", "LIMIT_CEILINGS", "RESPONSES", "BehaviourCommand", "BehaviourConfig", "BehaviourGenerator", "Response",
           "check_command", "check_limit", "touch_intensity"]


# class -> response, from behaviour_default.json. Stress: hold less the harder the person presses
# (negative gain) and back off at once; affection: mirror the hug.
RESPONSES: dict[str, Response] = default_map()


# Ceilings of the configurable limits: a limit must be a finite, positive number no larger than
# these (1e308 N is not a limit; it overflows the force arithmetic). Documented in docs/classify.md.
LIMIT_CEILINGS = {
    "max_grip_force_n": 1000.0,
    "force_rise_n_per_s": 10000.0,
    "force_fall_n_per_s": 10000.0,
}
MAX_RESPONSE_DELAY_S = 60.0  # the behaviour map's own bound on response_delay_s


def check_limit(name: str, value: object) -> float:
    """`value` as a limit named `name` (a BehaviourConfig field); InvalidDataError in one line when
    it is not a finite number in (0, ceiling]."""
    ceiling = LIMIT_CEILINGS[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and 0 < value <= ceiling):
        raise InvalidDataError(f"behaviour limit {name} must be a finite number in (0, {ceiling:g}], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class BehaviourConfig:
    max_grip_force_n: float = field(default=20.0, metadata={"help": "Hard limit on the commanded grip force, in newtons."})  # never exceeded
    force_rise_n_per_s: float = 5.0  # rate limit when squeezing harder
    force_fall_n_per_s: float = 20.0  # rate limit when letting go
    initial_grip_force_n: float = 0.0  # the robot starts not holding
    smoothing: float = 0.5  # weight of the newest estimate in the running average (0-1]
    switch_margin: float = 0.10  # a new class must lead the current one by this much ...
    switch_decisions: int = 2  # ... in this many consecutive decisions
    min_confidence: float = 0.40  # at or below this smoothed confidence the targets are hold still's

    def __post_init__(self) -> None:
        for name in LIMIT_CEILINGS:
            check_limit(name, getattr(self, name))
        numbers = ("initial_grip_force_n", "smoothing", "switch_margin", "min_confidence")
        for name in numbers:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InvalidDataError(f"behaviour config: {name} must be a finite number, got {value!r}")
        checks = {
            "initial_grip_force_n must be within [0, max_grip_force_n]": 0 <= self.initial_grip_force_n <= self.max_grip_force_n,
            "smoothing must be in (0, 1]": 0 < self.smoothing <= 1,
            "switch_margin must be >= 0": self.switch_margin >= 0,
            "switch_decisions must be an integer >= 1": isinstance(self.switch_decisions, int) and self.switch_decisions >= 1,
            "min_confidence must be in [0, 1)": 0 <= self.min_confidence < 1,
        }
        for message, ok in checks.items():
            if not ok:
                raise InvalidDataError(f"behaviour config: {message}")


def check_command(values: Mapping[str, Any], config: BehaviourConfig) -> str | None:
    """Why a command's values break the configured limits (None: within them). The last check
    before a command is written or sent: every number finite, the grip force in
    [0, max_grip_force_n], the delay in [0, 60] s, the intensity and confidence in [0, 1]."""
    bounds = {
        "grip_force_n": (0.0, config.max_grip_force_n),
        "response_delay_s": (0.0, MAX_RESPONSE_DELAY_S),
        "interaction_intensity": (0.0, 1.0),
        "confidence": (0.0, 1.0),
    }
    for name, (lo, hi) in bounds.items():
        if name not in values:
            continue
        x = values[name]
        if isinstance(x, bool) or not isinstance(x, (int, float, np.floating)) or not math.isfinite(x) or not lo <= x <= hi:
            return f"{name} {x!r} outside [{lo:g}, {hi:g}]"
    return None


@dataclass(frozen=True)
class BehaviourCommand:
    time_ns: int
    class_name: str
    confidence: float
    grip_force_n: float
    response_delay_s: float
    interaction_intensity: float
    response: str

    def fields(self) -> dict:
        """The BehaviourCommand message fields (header excluded)."""
        return {
            "class_name": self.class_name,
            "confidence": float(self.confidence),
            "grip_force_n": float(self.grip_force_n),
            "response_delay_s": float(self.response_delay_s),
            "interaction_intensity": float(self.interaction_intensity),
            "response": self.response,
        }


class BehaviourGenerator:
    """Stateful: feed decisions in time order with `decide`."""

    def __init__(self, config: BehaviourConfig | None = None, *, class_names: Sequence[str] = wk.EMOTIONS,
                 behaviour_map: dict | None = None) -> None:
        self.config = config or BehaviourConfig()
        self.class_names = tuple(class_names)
        # class -> Response for every class (unmapped: hold still); None: the built-in map
        self.table, self.notes = resolve(self.class_names, behaviour_map)
        self._smoothed: np.ndarray | None = None
        self._current = rest_class(self.class_names, default_map() if behaviour_map is None else behaviour_map, self.table)
        self._challenger = -1
        self._challenger_run = 0
        self._force_n = self.config.initial_grip_force_n
        self._last_time_ns: int | None = None

    def table_json(self) -> dict[str, dict]:
        """The resolved map (every class of the model), for provenance."""
        return {name: g.to_json() for name, g in self.table.items()}

    @property
    def current_class(self) -> str:
        """The class the commands answer (after hysteresis)."""
        return self.class_names[self._current]

    def decide(
        self,
        time_ns: int,
        probabilities: Sequence[float] | np.ndarray,
        *,
        touch_intensity: float,
        unsure: bool = False,
    ) -> BehaviourCommand:
        """One decision from the estimate of the window ending at `time_ns` (`unsure`: the model's
        decision found no clear leader: hold still, no class switch)."""
        probs = np.asarray(probabilities, np.float64)
        if probs.shape != (len(self.class_names),) or not np.isfinite(probs).all():
            raise InvalidDataError(f"behaviour: need {len(self.class_names)} finite probabilities, got {probs.tolist()}")
        if self._last_time_ns is not None and time_ns < self._last_time_ns:
            raise InvalidDataError("behaviour: decisions must come in time order")
        if not np.isfinite(touch_intensity):
            raise InvalidDataError(f"behaviour: touch intensity {touch_intensity!r} is not a finite number")
        self._update_class(probs, switch=not unsure)
        assert self._smoothed is not None, "set by _update_class"
        confidence = float(self._smoothed[self._current])
        if unsure:  # the low-confidence rule does the holding: weight 0 at min_confidence
            confidence = min(confidence, self.config.min_confidence)
        cmd = self._targets(confidence, float(np.clip(touch_intensity, 0.0, 1.0)))
        dt_s = 0.0 if self._last_time_ns is None else (time_ns - self._last_time_ns) / 1e9
        self._force_n = self._rate_limited(cmd[0], dt_s)
        self._last_time_ns = int(time_ns)
        command = BehaviourCommand(
            time_ns=int(time_ns),
            class_name=self.current_class,
            confidence=confidence,
            grip_force_n=self._force_n,
            response_delay_s=cmd[1],
            interaction_intensity=cmd[2],
            response=HOLD_STILL.name if unsure else self.table[self.current_class].name,
        )
        return self.checked(command)

    def checked(self, command: BehaviourCommand) -> BehaviourCommand:
        """The command, after the last check against the configured limits: a command outside
        them (a NaN among them) is never written; InvalidDataError instead."""
        problem = check_command(command.fields(), self.config)
        if problem:
            raise InvalidDataError(f"behaviour: a command outside the limits was refused ({problem}) at {command.time_ns} ns")
        return command

    def decide_class(self, time_ns: int, class_name: str, confidence: float, *, touch_intensity: float) -> BehaviourCommand:
        """As `decide`, from a class and its confidence (the rest spread evenly over the others)."""
        k = len(self.class_names)
        conf = float(np.clip(confidence, 0.0, 1.0))
        probs = np.full(k, (1.0 - conf) / (k - 1))
        probs[self.class_names.index(class_name)] = conf
        return self.decide(time_ns, probs, touch_intensity=touch_intensity)

    # -- internals -------------------------------------------------------------------------------

    def _update_class(self, probs: np.ndarray, *, switch: bool = True) -> None:
        a = self.config.smoothing
        self._smoothed = probs.copy() if self._smoothed is None else a * probs + (1 - a) * self._smoothed
        leader = int(np.argmax(self._smoothed))
        if self._current < 0:  # no resting class: the first estimate sets the class
            self._current = leader
            return
        if not switch:  # an unsure window neither advances nor resets a challenger
            return
        leads = leader != self._current and (
            self._smoothed[leader] - self._smoothed[self._current] >= self.config.switch_margin
        )
        if not leads:
            self._challenger, self._challenger_run = -1, 0
            return
        self._challenger_run = self._challenger_run + 1 if leader == self._challenger else 1
        self._challenger = leader
        if self._challenger_run >= self.config.switch_decisions:
            self._current, self._challenger, self._challenger_run = leader, -1, 0

    def _targets(self, confidence: float, touch: float) -> tuple[float, float, float]:
        """(grip force N, delay s, intensity) for the current class, blended toward hold still."""
        cfg = self.config
        weight = float(np.clip((confidence - cfg.min_confidence) / (1.0 - cfg.min_confidence), 0.0, 1.0))
        mine, rest = self.table[self.current_class], HOLD_STILL

        def force(g: Response) -> float:
            return g.grip_force_fraction * cfg.max_grip_force_n * max(0.0, 1.0 + g.touch_gain * (touch - 0.5))

        def blend(a: float, b: float) -> float:
            return weight * a + (1.0 - weight) * b

        grip = min(blend(force(mine), force(rest)), cfg.max_grip_force_n)
        return (
            grip,
            blend(mine.response_delay_s, rest.response_delay_s),
            float(np.clip(blend(mine.interaction_intensity, rest.interaction_intensity), 0.0, 1.0)),
        )

    def _rate_limited(self, target_n: float, dt_s: float) -> float:
        cfg = self.config
        step = target_n - self._force_n
        step = min(step, cfg.force_rise_n_per_s * dt_s) if step > 0 else max(step, -cfg.force_fall_n_per_s * dt_s)
        return float(np.clip(self._force_n + step, 0.0, cfg.max_grip_force_n))


def rest_class(class_names: Sequence[str], behaviour_map: Mapping[str, Any], table: Mapping[str, Response]) -> int:
    """Index of the class answered before any estimate: the first class with an entry in the map
    whose response is hold still's (`hold_still`: neutral, in the built-in map); -1 when none has
    (the first estimate's leader is answered)."""
    return next((k for k, name in enumerate(class_names) if name in behaviour_map and table[name].name == HOLD_STILL.name), -1)


def touch_intensity(pressure_features: np.ndarray) -> np.ndarray:
    """Touch intensity 0-1 per window from normalised pressure features (windows, steps, taxels).

    The mean over steps of the 90th percentile across taxels: a firm touch on part of the skin
    counts as firm, the idle noise of untouched taxels does not dilute it.
    """
    x = np.asarray(pressure_features, np.float32)
    if x.shape[-1] == 0 or x.shape[-2] == 0:
        return np.zeros(x.shape[:-2], np.float32)
    k = int(round(0.9 * (x.shape[-1] - 1)))
    per_step = np.partition(x, k, axis=-1)[..., k]
    return np.clip(per_step.mean(axis=-1), 0.0, 1.0)
