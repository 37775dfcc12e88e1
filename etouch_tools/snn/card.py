"""The model card's schema: every field the tool reads, its type and range, checked at load.

A card travels between labs like any other file, so nothing in it is trusted: a field of the wrong
type or out of range is one ModelError naming the field (`architecture.beta must be a finite number
in [0, 1], got nan`), never a traceback later and never a 715 GiB allocation (`steps_per_window`
10^9). The ranges are documented in docs/training.md ("The model card"); they are wide enough for
every model `train` makes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from etouch_tools.errors import ModelError
from etouch_tools.snn.decision import MAX_SHIFT, TEMPERATURE_RANGE

MAX_STEPS_PER_WINDOW = 4096  # steps of one window (the shipped model: 40); bounds the (B, T, inputs) arrays
MAX_SUB_STEPS = 1000  # sub-steps a step averages (the shipped model: 25)
STEP_NS_RANGE = (1_000_000, 10_000_000_000)  # 1 ms to 10 s a step (the shipped model: 125 ms)
MAX_THRESHOLD = 1e6


def _number(lo: float, hi: float, *, open_lo: bool = False) -> Callable[[Any], str | None]:
    def check(x: Any) -> str | None:
        ok = (not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)
              and (lo < x if open_lo else lo <= x) and x <= hi)
        return None if ok else f"must be a finite number in {'(' if open_lo else '['}{lo:g}, {hi:g}]"

    return check


def _integer(lo: int, hi: int) -> Callable[[Any], str | None]:
    def check(x: Any) -> str | None:
        ok = not isinstance(x, bool) and isinstance(x, int) and lo <= x <= hi
        return None if ok else f"must be an integer in [{lo}, {hi}]"

    return check


def _kind(kind: type, *, name: str) -> Callable[[Any], str | None]:
    def check(x: Any) -> str | None:
        ok = isinstance(x, kind) and (kind is bool or not isinstance(x, bool))
        return None if ok else f"must be {name}"

    return check


def _string_list(x: Any) -> str | None:
    if not isinstance(x, list) or not all(isinstance(n, str) for n in x):
        return "must be a list of strings"
    return None


def _number_list(lo: float, hi: float) -> Callable[[Any], str | None]:
    def check(x: Any) -> str | None:
        ok = isinstance(x, list) and all(_number(lo, hi)(v) is None for v in x)
        return None if ok else f"must be a list of finite numbers in [{lo:g}, {hi:g}]"

    return check


_OBJECT = _kind(dict, name="a JSON object")
_STRING = _kind(str, name="a string")
_BOOL = _kind(bool, name="true or false")

# field path -> (required, check). Paths are dotted; a parent that is absent skips its children.
SCHEMA: dict[str, tuple[bool, Callable[[Any], str | None]]] = {
    "model_id": (True, _STRING),
    "class_names": (True, _string_list),
    "step_ns": (True, _integer(*STEP_NS_RANGE)),
    "sub_steps": (True, _integer(1, MAX_SUB_STEPS)),
    "steps_per_window": (True, _integer(1, MAX_STEPS_PER_WINDOW)),
    "encoder": (True, _OBJECT),
    "encoder.seed": (True, _integer(0, 2**63 - 1)),
    "encoder.kind": (False, _STRING),
    "encoder.delta_threshold": (False, _number(0.0, 1.0)),
    "encoder.global": (False, _OBJECT),  # the global channels' code (snn/encode.py checks it is this tool's)
    "architecture": (True, _OBJECT),
    "architecture.beta": (True, _number(0.0, 1.0)),
    "architecture.threshold": (True, _number(0.0, MAX_THRESHOLD, open_lo=True)),
    "normalisation": (True, _OBJECT),
    "normalisation.pressure_floor_kpa": (True, _number(0.0, 1e6)),
    "normalisation.pressure_scale_kpa": (True, _number(0.0, 1e6, open_lo=True)),
    "normalisation.pressure_knee_kpa": (True, _number(0.0, 1e6)),
    "normalisation.temperature_lo_c": (True, _number(-1e3, 1e3)),
    "normalisation.temperature_hi_c": (True, _number(-1e3, 1e3)),
    "normalisation.electrostatic_lo": (True, _number(-1e6, 1e6)),
    "normalisation.electrostatic_hi": (True, _number(-1e6, 1e6)),
    "normalisation.present_floor": (False, _number(0.0, 1.0)),
    "normalisation.pressure_typical_peak_kpa": (False, _number(0.0, 1e6)),
    "modalities": (False, _OBJECT),
    "modalities.temperature": (False, _BOOL),
    "modalities.electrostatic": (False, _BOOL),
    "modalities.pressure": (False, _BOOL),
    "modalities.absence_trained": (False, _BOOL),
    "modality_dropout": (False, _number(0.0, 1.0)),
    "training": (False, _OBJECT),
    "training.config": (False, _OBJECT),
    "training.config.pressure_only_prob": (False, _number(0.0, 1.0)),
    "data": (False, _OBJECT),
    # the calibrated decision (snn/decision.py); absent: the identity, softmax of the counts
    "decision": (False, _OBJECT),
    "decision.temperature": (False, _number(*TEMPERATURE_RANGE)),
    "decision.log_prior_shift": (False, _number_list(-MAX_SHIFT, MAX_SHIFT)),
    "decision.unsure_margin": (False, _number(0.0, 1.0)),
    "decision.fit": (False, _OBJECT),
}


def _lookup(card: dict[str, Any], path: str) -> tuple[bool, Any]:
    """(present, value) of a dotted path; absent when any parent is absent or not an object."""
    node: Any = card
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def check_card(card: dict[str, Any], *, where: str) -> None:
    """ModelError naming the first field that is missing, of the wrong type or out of range."""
    for path, (required, check) in SCHEMA.items():
        parent = path.rpartition(".")[0]
        if parent and not _lookup(card, parent)[0]:
            continue
        present, value = _lookup(card, path)
        if not present:
            if required:
                raise ModelError(f"{where}: model card field {path} is missing")
            continue
        if value is None and not required:
            continue  # null: as absent (older cards write "training": null)
        problem = check(value)
        if problem:
            raise ModelError(f"{where}: model card field {path} {problem}, got {_shown(value)}")
    _check_relations(card, where=where)


def _check_relations(card: dict[str, Any], *, where: str) -> None:
    if card["step_ns"] % card["sub_steps"]:
        raise ModelError(f"{where}: model card field sub_steps ({card['sub_steps']}) must divide step_ns ({card['step_ns']})")
    norm = card["normalisation"]
    for lo, hi in (("temperature_lo_c", "temperature_hi_c"), ("electrostatic_lo", "electrostatic_hi")):
        if not norm[hi] > norm[lo]:
            raise ModelError(f"{where}: model card field normalisation.{hi} must be above normalisation.{lo}")
    shift = (card.get("decision") or {}).get("log_prior_shift")
    if shift is not None and len(shift) != len(card["class_names"]):
        raise ModelError(f"{where}: model card field decision.log_prior_shift has {len(shift)} values for "
                         f"{len(card['class_names'])} classes")


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
