"""Label maps: a source dataset's labels -> the four classes, or null to exclude a label."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError

_CLASS_BY_LOWER = {name.lower(): name for name in wk.EMOTIONS}


@dataclass(frozen=True)
class LabelMap:
    """source label -> class name, or None (excluded). Empty: labels must be class names."""

    entries: dict[str, str | None] = field(default_factory=dict)
    path: str = ""

    @classmethod
    def load(cls, path: Path | str) -> LabelMap:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InvalidDataError(f"{path}: label map not found") from None
        except (UnicodeDecodeError, ValueError) as exc:
            raise InvalidDataError(f"{path}: label map is not JSON ({exc})") from None
        return cls.from_dict(data, path=str(path))

    @classmethod
    def from_dict(cls, data: object, *, path: str = "label map") -> LabelMap:
        if not isinstance(data, dict):
            raise InvalidDataError(f"{path}: a label map is a JSON object of source label -> class or null")
        entries: dict[str, str | None] = {}
        for source, target in data.items():
            if target is None:
                entries[str(source)] = None
                continue
            name = _CLASS_BY_LOWER.get(str(target).lower()) if isinstance(target, str) else None
            if name is None:
                raise InvalidDataError(
                    f"{path}: {source!r} maps to {target!r}, which is not one of {', '.join(wk.EMOTIONS)} or null"
                )
            entries[str(source)] = name
        return cls(entries, path)

    def resolve(self, label: str) -> tuple[str | None, str]:
        """(class name or None when excluded, '' or why the label is unusable)."""
        if label in self.entries:
            return self.entries[label], ""
        name = _CLASS_BY_LOWER.get(label.strip().lower())
        if name is not None:
            return name, ""
        if self.entries:
            return None, f"label {label!r} has no entry in the label map {self.path}"
        return None, f"label {label!r} is not one of {', '.join(wk.EMOTIONS)} (give --label-map to map it)"

    def as_dict(self) -> dict[str, str | None]:
        return dict(self.entries)
