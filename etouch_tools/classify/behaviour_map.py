"""Behaviour maps: class name -> what the robot does (a JSON file, `classify --behaviour MAP.json`).

A map is a JSON object, one entry per class name:

    {"tap": {"response": "look_at_touch", "grip_force_fraction": 0.2, "touch_gain": 0.0,
             "response_delay_s": 0.2, "interaction_intensity": 0.4}, ...}

`response` names what the robot does (maps of format 1 called it `gesture`: still read; the
human's touch is the gesture). Every field but `response` is optional (missing fields take hold-still's values). A class without
an entry, and a low-confidence estimate, get "hold still" (`HOLD_STILL`). The built-in map for
the four emotions is `behaviour_default.json` beside this module: the one source of truth.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from etouch_tools import jsonio
from etouch_tools.classes import check_class_name, shown_name
from etouch_tools.errors import InvalidDataError
from etouch_tools.notes import RESULT, Note

DEFAULT_MAP_FILE = "behaviour_default.json"
OLD_RESPONSE_KEY = "gesture"  # format 1's name of an entry's `response`
MAX_NAME_CHARS = 128  # a response is written into every decision and command: bounded (class names: classes.py)


@dataclass(frozen=True)
class Response:
    """What the robot does for one class (force as a fraction of the hard limit)."""

    name: str
    grip_force_fraction: float  # of max_grip_force_n at a medium touch (intensity 0.5)
    touch_gain: float  # relative force change per unit of touch intensity above/below 0.5
    response_delay_s: float
    interaction_intensity: float  # 0-1

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        return {"response": d.pop("name"), **d}


_LIMITS = {  # field -> (low, high) inclusive
    "grip_force_fraction": (0.0, 1.0),
    "touch_gain": (-10.0, 10.0),
    "response_delay_s": (0.0, 60.0),
    "interaction_intensity": (0.0, 1.0),
}


def parse_entry(value: object, *, where: str, defaults: Response | None = None) -> Response:
    """One entry; missing numbers come from `defaults` (hold still), or are an error without."""
    if not isinstance(value, Mapping):
        raise InvalidDataError(f"{where}: an entry is a JSON object with response, grip_force_fraction, ... (got a {type(value).__name__})")
    unknown = sorted(set(value) - {"response", OLD_RESPONSE_KEY, *_LIMITS})
    if unknown:
        shown = ", ".join(shown_name(k) for k in unknown[:3] if len(k) <= 64) or shown_name(unknown[0])
        shown += f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
        raise InvalidDataError(f"{where}: unknown field(s) {shown} (response, {', '.join(_LIMITS)})")
    if "response" in value and OLD_RESPONSE_KEY in value:
        raise InvalidDataError(f"{where}: give 'response' or its old name 'gesture', not both")
    key = "response" if "response" in value or OLD_RESPONSE_KEY not in value else OLD_RESPONSE_KEY
    response = value.get(key)
    if not isinstance(response, str) or not response.strip():
        raise InvalidDataError(f"{where}: '{key}' must be a non-empty string")
    _check_name(response.strip(), what=f"'{key}'", where=where)
    numbers = {}
    for key, (lo, hi) in _LIMITS.items():
        if key not in value and defaults is None:
            raise InvalidDataError(f"{where}: {key} is missing")
        x = value.get(key, getattr(defaults, key, None))
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not lo <= x <= hi:
            raise InvalidDataError(f"{where}: {key} must be a number in [{lo:g}, {hi:g}], got {_short(x)}")
        numbers[key] = float(x)
    return Response(response.strip(), **numbers)


def parse_map(data: object, *, where: str = "behaviour map", defaults: Response | None = None) -> dict[str, Response]:
    """A JSON object of class name -> entry -> {class: Response}; InvalidDataError naming the problem."""
    if not isinstance(data, Mapping):
        raise InvalidDataError(f"{where}: a behaviour map is a JSON object of class name -> entry")
    defaults = defaults or HOLD_STILL
    for name in data:
        check_class_name(str(name), where=where)  # the one check of class names (classes.py)
    return {str(name): parse_entry(entry, where=f"{where}: class {name!r}", defaults=defaults) for name, entry in data.items()}


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:80]}... ({len(text):,} characters)"


def _check_name(text: str, *, what: str, where: str) -> None:
    """Names are short printable text: never megabytes copied into every decision, nor control characters."""
    if len(text) > MAX_NAME_CHARS:
        raise InvalidDataError(f"{where}: {what} is {len(text)} characters long; at most {MAX_NAME_CHARS}")
    if not text.isprintable():
        raise InvalidDataError(f"{where}: {what} {shown_name(text)} holds control characters")


def load_map(path: Path | str) -> dict[str, Response]:
    path = Path(path)
    data = jsonio.load_file(path, what="behaviour map")
    return parse_map(data, where=str(path))


def read_map_json(path: Path | str) -> dict[str, Any]:
    """The map file as plain JSON (validated): what `ClassifyOptions.behaviour_map` holds."""
    return {name: g.to_json() for name, g in load_map(path).items()}


@lru_cache(maxsize=1)
def _default_map() -> tuple[tuple[str, Response], ...]:
    text = (resources.files("etouch_tools.classify") / DEFAULT_MAP_FILE).read_text(encoding="utf-8")
    data = json.loads(text)
    return tuple((name, parse_entry(entry, where=f"{DEFAULT_MAP_FILE}: {name}")) for name, entry in data.items())


def default_map() -> dict[str, Response]:
    """The built-in map for the four emotions (a fresh dict: callers may change it)."""
    return dict(_default_map())


def resolve(class_names: Sequence[str], behaviour_map: Mapping[str, Any] | None) -> tuple[dict[str, Response], list[str]]:
    """(class -> Response for every class of the model, notes). None: the built-in map. A class
    without an entry holds still; entries for classes the model lacks are noted, not an error
    (one map may serve several models), but a map none of whose classes is the model's is refused:
    it was made for another model, and every command would hold still."""
    table = default_map() if behaviour_map is None else parse_map(behaviour_map)
    if behaviour_map is not None and table and not set(table) & set(class_names):
        raise InvalidDataError(f"behaviour map: none of its classes ({_listed(table)}) is a class of the model "
                               f"({_listed(class_names)}); it was made for another model")
    out = {name: table.get(name, HOLD_STILL) for name in class_names}
    notes: list[str] = []
    unmapped = [n for n in class_names if n not in table]
    if unmapped:
        notes.append(Note(f"behaviour: no entry for class(es) {', '.join(unmapped)}: hold still", kind=RESULT))
    extra = [n for n in table if n not in class_names]
    if extra and behaviour_map is not None:
        notes.append(Note(f"behaviour: the map's class(es) {', '.join(extra)} are not the model's; ignored", kind=RESULT))
    return out, notes


def _listed(names: Iterable[str], most: int = 8) -> str:
    names = list(names)
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


# The built-in map's `hold_still` entry (neutral's): what a class without an entry, or an unsure estimate, gets.
HOLD_STILL: Response = next(r for _, r in _default_map() if r.name == "hold_still")
