"""Class sets: the names a model tells apart (the four emotions by default, or your own 2-16).

A class set travels as a label map, `{"0": name, "1": name, ...}` (metadata record `label_map` of
a session file, `label_map` of a model card): the ids are the model's output neurons.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError

MIN_CLASSES = 2
MAX_CLASSES = 16
MAX_NAME_CHARS = 64


def check_class_names(names: Iterable[str], *, where: str = "classes") -> tuple[str, ...]:
    """The names as a tuple, or InvalidDataError naming what is wrong (count, duplicates, blanks)."""
    out = tuple(str(n) for n in names)
    if not MIN_CLASSES <= len(out) <= MAX_CLASSES:
        plain = [n if len(n) <= MAX_NAME_CHARS and n.isprintable() else shown_name(n) for n in out[:MAX_CLASSES]]
        shown = ", ".join(plain) or "none"
        shown += ", ..." if len(out) > MAX_CLASSES else ""
        raise InvalidDataError(f"{where}: {len(out)} class(es) ({shown}); a model tells apart {MIN_CLASSES} to {MAX_CLASSES}")
    for name in out:
        check_class_name(name, where=where)
    dup = sorted({n for n in out if out.count(n) > 1})
    if dup:
        raise InvalidDataError(f"{where}: class name(s) {', '.join(dup)} appear more than once")  # each <= 64 chars
    return out


def check_class_name(name: str, *, where: str = "classes") -> str:
    """The one check of a class or label name (from a map, a CSV, a card, a file): 1-64 printable
    characters. A name from elsewhere may be megabytes: the error shows only its start and length."""
    if not isinstance(name, str):
        raise InvalidDataError(f"{where}: a class name must be a string, got {type(name).__name__}")
    if not name or name != name.strip() or len(name) > MAX_NAME_CHARS or not name.isprintable() or "," in name:
        raise InvalidDataError(
            f"{where}: bad class name {shown_name(name)} (1-{MAX_NAME_CHARS} printable characters, no commas or outer spaces)"
        )
    return name


def check_name_length(name: str, *, where: str, what: str = "label") -> str:
    """The length bound alone, for free-text labels (a segment CSV's: any printable text is shown
    escaped; megabytes are refused): at most MAX_NAME_CHARS, as a class name."""
    if len(name) > MAX_NAME_CHARS:
        raise InvalidDataError(f"{where}: {what} {shown_name(name)} is over {MAX_NAME_CHARS} characters")
    return name


def shown_name(name: object) -> str:
    """A name as an error line may show it: repr'd (control characters escaped), at most ~64 characters."""
    text = str(name)
    if len(text) <= MAX_NAME_CHARS:
        return repr(text)
    return f"{text[:MAX_NAME_CHARS]!r}... ({len(text):,} characters)"


def class_set(labels: Iterable[str]) -> tuple[str, ...]:
    """The class set of `labels`, in the order given (a repeat kept at its first place): the four
    emotions in their ids' order when every label is one of them (a dataset without one emotion
    keeps all four, so a model's outputs mean the same), else the labels themselves. The one rule;
    each caller chooses the order (sorted, a map's order)."""
    names = tuple(dict.fromkeys(labels))
    return wk.EMOTIONS if set(names) <= set(wk.EMOTIONS) else names


def label_map_of(names: Iterable[str]) -> dict[str, str]:
    """('tap', 'pat') -> {'0': 'tap', '1': 'pat'}."""
    return {str(i): name for i, name in enumerate(names)}


def names_of_label_map(mapping: Mapping[str, object], *, where: str = "label_map") -> tuple[str, ...]:
    """{'0': 'tap', '1': 'pat'} -> ('tap', 'pat'); the keys must be exactly '0'..'n-1' (decimal,
    no sign, spaces or leading zeros: '+1' or '01' is no id) and the names strings."""
    if not isinstance(mapping, Mapping):
        raise InvalidDataError(f"{where}: a label map is an object of class id -> name")
    keys = list(mapping)
    bad = [k for k in keys if not (isinstance(k, str) and k.isascii() and k.isdigit() and str(int(k)) == k)]
    if bad:
        shown = ", ".join(repr(k)[:40] for k in bad[:3])
        raise InvalidDataError(f"{where}: label map keys must be class ids 0..n-1 written as plain numbers; got {shown}")
    ids = sorted(int(k) for k in keys)
    if ids != list(range(len(ids))):
        raise InvalidDataError(f"{where}: label map ids must be 0..{len(ids) - 1}, got {ids[:20]}")
    names: list[Any] = [mapping[str(i)] for i in ids]
    if not all(isinstance(n, str) for n in names):
        raise InvalidDataError(f"{where}: label map names must be strings")
    long = next((n for n in names if len(n) > MAX_NAME_CHARS), None)
    if long is not None:
        raise InvalidDataError(f"{where}: label map name {shown_name(long)} is over {MAX_NAME_CHARS} characters")
    return tuple(names)


def union_of_label_maps(maps: Iterable[tuple[str, ...]]) -> tuple[str, ...]:
    """One class set from several sessions' label maps: all equal -> that order; else every name,
    by the lowest id it has anywhere, then by name (so the order does not depend on file order)."""
    maps = [m for m in maps if m]
    if not maps:
        return ()
    if all(m == maps[0] for m in maps):
        return maps[0]
    best: dict[str, int] = {}
    for m in maps:
        for i, name in enumerate(m):
            best[name] = min(i, best.get(name, i))
    return tuple(sorted(best, key=lambda n: (best[n], n)))


def label_key(label: str) -> str:
    """What two label spellings share when they name one class: case and whitespace ignored
    ('Rest', 'REST', ' rest' and 'rest' are one class; 'light  tap' is 'light tap')."""
    return " ".join(str(label).split()).casefold()


def unify_labels(labels: Iterable[str]) -> tuple[dict[str, str], list[str]]:
    """(spelling -> the one spelling of its class, notes). The class keeps its most frequent
    spelling (ties: the first seen), spaces collapsed; one note per class written several ways."""
    counts: dict[str, dict[str, int]] = {}
    for label in labels:
        spellings = counts.setdefault(label_key(label), {})
        spellings[label] = spellings.get(label, 0) + 1
    mapping: dict[str, str] = {}
    notes: list[str] = []
    for spellings in counts.values():
        best = " ".join(max(spellings, key=lambda s: (spellings[s], -list(spellings).index(s))).split())
        mapping.update({spelling: best for spelling in spellings})
        if len(spellings) > 1:
            shown = ", ".join(repr(s) for s in spellings)
            notes.append(f"labels {shown} are one class (case and spaces are ignored): written as {best!r}")
    return mapping, notes


def default_classes() -> tuple[str, ...]:
    return wk.EMOTIONS
