"""Message paths as Foxglove and PlotJuggler write them: `data`, `points[:].point.z`, `points[0].force`.

A path is dotted field names, each optionally followed by `[:]` (every element of an array) or
`[N]` (one element). A path names numeric leaves; one value per selected element (a taxel each).
Three things live here, all driven by rosbags' field definitions (`fields_of(type)`):

- `leaf_paths`: the numeric leaves of a type (what `info` lists), `[:]` where an array of structs is;
- `values_of`: the selected values of one decoded message (the slow, always-right way);
- `byte_layout`: where those values sit in one serialized message (CDR or ROS 1), and every length
  field (string and sequence counts) before them. Messages of the same size whose length fields
  hold the same values have the same layout, so a block of them is read as one numpy gather.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from etouch_tools.errors import InvalidDataError

ALL = -1  # the index of `[:]`
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags' Nodetype values
NUMERIC_TYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}
SKIPPED_STRUCTS = ("/Header", "/Time", "/Duration", "/MultiArrayLayout")  # stamps and layouts, not readings
MAX_LEAVES = 256  # a listing stays bounded whatever a (hostile) definition nests
_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(:|\d+)\])?")

FieldsOf = Callable[[str], list]


@dataclass(frozen=True)
class Step:
    name: str
    index: int | None = None  # None: the field itself; ALL: `[:]`; N: `[N]`


def parse_path(text: str) -> tuple[Step, ...]:
    """'points[:].point.z' -> steps; InvalidDataError on anything else."""
    steps = []
    for part in text.split("."):
        match = _STEP.fullmatch(part.strip())
        if not match:
            raise InvalidDataError(f"--field {text!r} is not a message path (write e.g. data, points[:].force, points[0].point.z)")
        index = match.group(2)
        steps.append(Step(match.group(1), None if index is None else ALL if index == ":" else int(index)))
    return tuple(steps)


# -- what a type holds -----------------------------------------------------------------------------

def leaf_paths(fields_of: FieldsOf, msgtype: str, *, depth: int = 4) -> list[tuple[str, bool]]:
    """Numeric leaves of a type: (path, many) with many = more than one value per message."""
    out: list[tuple[str, bool]] = []

    def walk(typename: str, prefix: str, level: int, many: bool) -> None:
        for name, (node, spec) in fields_of(typename):
            if len(out) >= MAX_LEAVES:
                return
            path = f"{prefix}{name}"
            if node == _BASE and spec[0] in NUMERIC_TYPES:
                out.append((path, many))
            elif node == _NAME and level < depth and not spec.endswith(SKIPPED_STRUCTS):
                walk(spec, f"{path}.", level + 1, many)
            elif node in (_ARRAY, _SEQUENCE):
                (enode, espec), _ = spec
                if enode == _BASE and espec[0] in NUMERIC_TYPES:
                    out.append((path, True))
                elif enode == _NAME and level < depth and not espec.endswith(SKIPPED_STRUCTS):
                    walk(espec, f"{path}[:].", level + 1, True)

    walk(msgtype, "", 0, False)
    return out


def check_path(fields_of: FieldsOf, msgtype: str, steps: tuple[Step, ...], text: str) -> str:
    """The leaf's ROS type name, or InvalidDataError saying what the path names instead."""
    typename = msgtype
    for i, step in enumerate(steps):
        last = i == len(steps) - 1
        fields = dict(fields_of(typename))
        if step.name not in fields:
            raise _no_field(fields_of, msgtype, text)
        node, spec = fields[step.name]
        where = ".".join(s.name for s in steps[: i + 1])
        if node in (_ARRAY, _SEQUENCE):
            (node, spec), _ = spec
            if node == _NAME and last:
                raise InvalidDataError(f"field {text} of {msgtype} holds an array of {spec} "
                                       f"messages, not numbers (numeric paths: {_listing(fields_of, msgtype)})")
            if node == _NAME and step.index is None:
                rest = "." + ".".join(_fmt(s) for s in steps[i + 1:])
                raise InvalidDataError(
                    f"field {where} of {typename} is an array of {spec}: write "
                    f"{_prefix(steps, i)}[:]{rest} (a value per element) or {_prefix(steps, i)}[0]{rest} (one element)"
                )
        elif step.index is not None:
            raise InvalidDataError(f"field {where} of {typename} is not an array; drop the [{_idx(step)}]")
        if node == _BASE:
            if not last or spec[0] not in NUMERIC_TYPES:
                what = "a string" if spec[0] in ("string", "wstring") else spec[0]
                raise InvalidDataError(f"field {where} of {msgtype} holds {what}, not numbers "
                                       f"(numeric paths: {_listing(fields_of, msgtype)})")
            return spec[0]
        if last:
            raise InvalidDataError(f"field {text} of {msgtype} holds {spec} messages, not numbers "
                                   f"(numeric paths: {_listing(fields_of, msgtype)})")
        typename = spec
    raise _no_field(fields_of, msgtype, text)


def _no_field(fields_of: FieldsOf, msgtype: str, text: str) -> InvalidDataError:
    return InvalidDataError(f"{msgtype} has no field {text!r} (numeric paths: {_listing(fields_of, msgtype)})")


def _listing(fields_of: FieldsOf, msgtype: str, *, shown: int = 8) -> str:
    paths = [p for p, _ in leaf_paths(fields_of, msgtype)]
    return ", ".join(paths[:shown]) + (f", and {len(paths) - shown} more" if len(paths) > shown else "") or "none"


def _fmt(step: Step) -> str:
    return step.name if step.index is None else f"{step.name}[{_idx(step)}]"


def _idx(step: Step) -> str:
    return ":" if step.index == ALL else str(step.index)


def _prefix(steps: tuple[Step, ...], i: int) -> str:
    return ".".join([*(_fmt(s) for s in steps[:i]), steps[i].name])


# -- values of a decoded message --------------------------------------------------------------------

def values_of(msg: object, steps: tuple[Step, ...]) -> np.ndarray:
    """The path's values in one decoded message, flat (AttributeError/IndexError when absent)."""
    found: list = []

    def walk(obj: object, i: int) -> None:
        if i == len(steps):
            found.append(obj)
            return
        step = steps[i]
        value = getattr(obj, step.name)
        if step.index is None:
            walk(value, i + 1)
        elif step.index == ALL:
            if isinstance(value, np.ndarray) and i + 1 == len(steps):
                found.append(value)
            else:
                for element in value:
                    walk(element, i + 1)
        else:
            walk(value[step.index], i + 1)

    walk(msg, 0)
    if len(found) == 1:
        return np.asarray(found[0])
    if found and all(np.isscalar(v) or isinstance(v, (bool, int, float)) for v in found):
        return np.asarray(found)
    return np.concatenate([np.asarray(v).reshape(-1) for v in found]) if found else np.zeros(0, np.float32)


# -- where the values sit in the serialized bytes ---------------------------------------------------

@dataclass(frozen=True)
class ByteLayout:
    """Byte offsets of a path's values in messages of one size, and the length fields that fix them."""

    size: int
    offsets: np.ndarray  # int64, the first byte of each value
    dtype: np.dtype  # as stored (byte order included)
    length_at: np.ndarray  # int64, offsets of every 4-byte string/sequence count
    length_bytes: np.ndarray  # (len(length_at), 4) uint8, what those counts hold in the first message

    def gather(self, table: np.ndarray) -> np.ndarray | None:
        """(n, count) values of an (n, size) uint8 table of messages, or None when one differs in layout."""
        if len(self.length_at):
            counts = table[:, self.length_at[:, None] + np.arange(4)]
            if not (counts == self.length_bytes).all():
                return None
        width = self.dtype.itemsize
        start = int(self.offsets[0])
        if len(self.offsets) == 1 or (np.diff(self.offsets) == width).all():  # one run: a slice
            body = table[:, start : start + width * len(self.offsets)]
        else:
            body = table[:, (self.offsets[:, None] + np.arange(width)).reshape(-1)]
        return np.ascontiguousarray(body).view(self.dtype).reshape(len(table), -1)


class _Unsupported(Exception):
    """A field the walker does not lay out (wstring); the per-message path is used."""


def byte_layout(fields_of: FieldsOf, msgtype: str, raw: bytes, steps: tuple[Step, ...], *, ros1: bool) -> ByteLayout | None:
    """The layout of one serialized message, or None when it cannot be worked out (then decode each)."""
    try:
        walker = _Walker(fields_of, raw, ros1=ros1)
        end = walker.message(msgtype, walker.start, steps)
    except (_Unsupported, IndexError, ValueError, KeyError):
        return None
    if not walker.hits or walker.dtype is None or end > len(raw) or len(raw) - end > 8:  # CDR may pad the end
        return None
    at = np.asarray(walker.lengths, np.int64)
    table = np.frombuffer(raw, np.uint8)
    return ByteLayout(len(raw), np.asarray(walker.hits, np.int64), walker.dtype, at,
                      table[at[:, None] + np.arange(4)] if len(at) else np.zeros((0, 4), np.uint8))


class _Walker:
    """Walks a serialized message by its type, noting value offsets on the path and every count."""

    def __init__(self, fields_of: FieldsOf, raw: bytes, *, ros1: bool) -> None:
        self.fields_of, self.raw, self.ros1 = fields_of, raw, ros1
        self.start = 0 if ros1 else 4  # CDR: a 4-byte encapsulation header, alignment counts after it
        self.order: Literal["<", ">"] = "<" if ros1 or raw[1] == 1 else ">"
        self.hits: list[int] = []
        self.lengths: list[int] = []
        self.dtype: np.dtype | None = None
        self.budget = 1 << 20  # fields visited: bounded whatever a definition or count says

    def align(self, pos: int, size: int) -> int:
        if self.ros1 or size == 1:
            return pos
        return pos + (-(pos - self.start)) % size

    def count(self, pos: int) -> tuple[int, int]:
        pos = self.align(pos, 4)
        if pos + 4 > len(self.raw):
            raise IndexError("count past the end")
        self.lengths.append(pos)
        return pos + 4, int.from_bytes(self.raw[pos : pos + 4], "little" if self.order == "<" else "big")

    def message(self, typename: str, pos: int, sel: tuple[Step, ...] | None) -> int:
        for name, (node, spec) in self.fields_of(typename):
            self.budget -= 1
            if self.budget < 0:
                raise _Unsupported("too many fields")
            step = sel[0] if sel and sel[0].name == name else None
            pos = self.field(node, spec, pos, step, sel[1:] if sel and step is not None else None)
        return pos

    def field(self, node: int, spec, pos: int, step: Step | None, rest: tuple[Step, ...] | None) -> int:
        if node == _BASE:
            return self.base(spec[0], pos, step is not None and not rest)
        if node == _NAME:
            return self.message(spec, pos, rest if step is not None else None)
        (enode, espec), length = spec
        if node == _SEQUENCE:
            pos, n = self.count(pos)
        else:
            n = length
        if n > len(self.raw):
            raise IndexError("count larger than the message")
        chosen = None
        if step is not None:
            chosen = range(n) if step.index in (None, ALL) else range(step.index, step.index + 1)
            if step.index not in (None, ALL) and step.index >= n:
                raise IndexError("index past the array")
        if enode == _BASE and espec[0] in NUMERIC_TYPES:
            size = np.dtype(NUMERIC_TYPES[espec[0]]).itemsize
            pos = self.align(pos, size)
            if chosen is not None and not rest:
                self._leaf(espec[0])
                self.hits.extend(pos + i * size for i in chosen)
            return pos + n * size
        for i in range(n):
            picked = chosen is not None and i in chosen
            pos = self.field(enode, espec, pos, Step("", None) if picked else None, rest if picked else None)
        return pos

    def base(self, typename: str, pos: int, hit: bool) -> int:
        if typename == "string":
            pos, n = self.count(pos)
            return pos + n
        if typename not in NUMERIC_TYPES:
            raise _Unsupported(typename)
        size = np.dtype(NUMERIC_TYPES[typename]).itemsize
        pos = self.align(pos, size)
        if hit:
            self._leaf(typename)
            self.hits.append(pos)
        return pos + size

    def _leaf(self, typename: str) -> None:
        dtype = np.dtype(NUMERIC_TYPES[typename]).newbyteorder(self.order)
        if typename == "bool":
            raise _Unsupported("bool")  # any non-zero byte is true: not a plain view
        if self.dtype is not None and self.dtype != dtype:
            raise _Unsupported("mixed leaf types")
        self.dtype = dtype
