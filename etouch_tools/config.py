"""How a library config dataclass documents a field that a CLI command shows as an option: the
default lives in the field, the help and bounds in its metadata (the CLI reads them, cli/_options.py).

    @dataclass
    class DatasetConfig:
        per_class: int = option(300, "Interactions (session files) per class.", min=1)
"""

from __future__ import annotations

from dataclasses import field
from typing import Any

OPTION_KEYS = ("help", "min", "max")  # what a field's metadata may give its option


def option(default: Any, help_text: str, **bounds: float) -> Any:
    """A dataclass field with `default` that a command shows as an option with this help (and min/max)."""
    unknown = set(bounds) - set(OPTION_KEYS)
    if unknown:
        raise TypeError(f"an option's bounds are min and max, not {sorted(unknown)}")
    return field(default=default, metadata={"help": help_text, **bounds})
