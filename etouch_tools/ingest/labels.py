"""Label maps: a source dataset's labels -> class names, or null to exclude a label.

The map's targets are the class set (2-16 names, e.g. your gestures); a target spelled like one
of the four emotions is that emotion. Without a map the classes are the four emotions."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from etouch_tools import wellknown as wk
from etouch_tools import jsonio
from etouch_tools.classes import check_class_name, check_class_names, class_set, label_key, shown_name, unify_labels
from etouch_tools.dataset_dir import MAX_CELL_CHARS
from etouch_tools.errors import InvalidDataError

_CLASS_BY_LOWER = {name.lower(): name for name in wk.EMOTIONS}


@dataclass(frozen=True)
class LabelMap:
    """source label -> class name, or None (excluded). Empty: labels must be class names."""

    entries: dict[str, str | None] = field(default_factory=dict)
    path: str = ""
    notes: tuple[str, ...] = ()  # class names the map spells several ways (made one class)

    @classmethod
    def load(cls, path: Path | str) -> LabelMap:
        path = Path(path)
        data = jsonio.load_file(path, what="label map")
        return cls.from_dict(data, path=str(path))

    @classmethod
    def from_dict(cls, data: object, *, path: str = "label map") -> LabelMap:
        if not isinstance(data, dict):
            raise InvalidDataError(f"{path}: a label map is a JSON object of source label -> class or null")
        entries: dict[str, str | None] = {}
        for source, target in data.items():
            if len(source) > MAX_CELL_CHARS:  # no manifest cell is that long: it can match no label
                raise InvalidDataError(f"{path}: source label {shown_name(source)} is over {MAX_CELL_CHARS} characters")
            if target is None:
                entries[str(source)] = None
                continue
            if not isinstance(target, str):
                raise InvalidDataError(f"{path}: {shown_name(source)} maps to a {type(target).__name__}: a class name (string) or null expected")
            name = _CLASS_BY_LOWER.get(label_key(target), " ".join(target.split()))
            entries[str(source)] = check_class_name(name, where=f"{path}: {shown_name(source)}")
        spelling, notes = unify_labels(t for t in entries.values() if t is not None)
        entries = {k: (None if t is None else spelling[t]) for k, t in entries.items()}
        found = cls(entries, path, tuple(f"{path}: {note}" for note in notes))
        if entries:
            check_class_names(found.class_names, where=f"{path}: the label map's classes")
        return found

    @property
    def class_names(self) -> tuple[str, ...]:
        """The class set: the map's targets in order of first appearance; the four emotions without
        a map or when every target is an emotion (a dataset without one emotion keeps all four)."""
        return class_set(t for t in self.entries.values() if t is not None)

    def resolve(self, label: str) -> tuple[str | None, str]:
        """(class name or None when excluded, '' or why the label is unusable)."""
        if label in self.entries:
            return self.entries[label], ""
        by_key = {label_key(source): target for source, target in self.entries.items()}
        if label_key(label) in by_key:  # 'Rest', 'REST', ' rest': one label
            return by_key[label_key(label)], ""
        by_lower = {label_key(name): name for name in self.class_names}
        name = by_lower.get(label_key(label))
        if name is not None:
            return name, ""
        if self.entries:
            return None, f"label {shown_name(label)} has no entry in the label map {self.path}"
        return None, f"label {shown_name(label)} is not one of {', '.join(wk.EMOTIONS)} (give --label-map to map it to your classes)"

    def as_dict(self) -> dict[str, str | None]:
        return dict(self.entries)
