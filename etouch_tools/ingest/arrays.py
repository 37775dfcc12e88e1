"""Numeric arrays out of foreign messages, a block of messages at a time.

A `FieldPlan` is made from one decoded message: where the array is (a field path such as `data`
or `sensor.values`), its element type and count, and the grid it forms (`--shape`, a
`*MultiArray`'s layout dims, or a `sensor_msgs/Image`'s height and width). Blocks are then
decoded in bulk: when the array is the message's last field and every message of the block has
the first one's length, the arrays sit at the same byte offset in every message, so the block is
one numpy view of the joined bytes (checked: the element count before the array, and one message
per block decoded in full). Otherwise each message is deserialized and the arrays stacked.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.ingest.msgpaths import (
    ByteLayout,
    Step,
    byte_layout,
    check_path,
    leaf_paths,
    parse_path,
    values_of,
)

IMAGE_ENCODINGS = {"mono8": (np.uint8, 255.0), "8uc1": (np.uint8, 255.0), "mono16": (np.uint16, 65535.0),
                   "16uc1": (np.uint16, 65535.0), "32fc1": (np.float32, 0.0)}
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags' Nodetype values


def is_image(msgtype: str) -> bool:
    return msgtype.endswith("sensor_msgs/msg/Image") or msgtype == "sensor_msgs/Image"


def numeric_fields(fields_of: Callable[[str], list], msgtype: str) -> list[tuple[str, bool]]:
    """Numeric leaf paths of a type: (path, is_array), `[:]` where an array of structs is."""
    return leaf_paths(fields_of, msgtype)


def get_path(msg: Any, path: str) -> Any:
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


@dataclass(frozen=True)
class FieldPlan:
    """How to turn one topic's messages into (n, rows, cols) grids or (n, k) channels."""

    topic: str
    field: str  # path of the array ('' for a scalar topic read by path)
    shape: tuple[int, ...]  # (rows, cols) for grids, (k,) for channels
    count: int  # values per message
    dtype: np.dtype  # element type as stored
    offset_from_end: int  # bytes from the array's start to the message end; 0: no fast path
    prefix_from_end: int = 0  # bytes from the array's element count (uint32) to the message end
    image_step: int = 0  # Image: bytes per row as stored (may exceed width * itemsize)
    full_scale: float = 0.0  # a natural full scale (255 for mono8), 0 when unknown
    steps: tuple[Step, ...] = ()  # the parsed path
    layout: ByteLayout | None = None  # where the values sit in messages of the first one's size

    def values(self, msg: Any) -> np.ndarray:
        """The array of one decoded message, flat, as float32 (checked against the plan)."""
        if self.image_step:
            data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, np.uint8)
            rows, cols = self.shape
            if len(data) != rows * self.image_step:
                raise InvalidDataError(f"{self.topic}: an image of {len(data)} bytes; the first was {rows * self.image_step}")
            pixels = data.reshape(rows, self.image_step)[:, : cols * self.dtype.itemsize]
            return np.ascontiguousarray(pixels).view(self.dtype).reshape(-1).astype(np.float32)
        value = values_of(msg, self.steps)
        if value.size != self.count:
            raise InvalidDataError(
                f"{self.topic}: field {self.field} has {value.size} values in one message; the first had {self.count}"
            )
        return value.reshape(-1).astype(np.float32)

    def decode_block(self, raws: list[bytes], deserialize: Callable[[bytes], Any]) -> np.ndarray:
        """(n, count) float32 for n serialized messages."""
        fast = self._fast(raws)
        if fast is None:
            fast = self._gathered(raws)
        if fast is not None:
            check = self.values(deserialize(raws[-1]))
            if np.array_equal(check, fast[-1], equal_nan=True):
                return fast
        return np.stack([self.values(deserialize(r)) for r in raws])

    def _fast(self, raws: list[bytes]) -> np.ndarray | None:
        if not (self.offset_from_end and self.prefix_from_end):
            return None
        size = len(raws[0])
        if any(len(r) != size for r in raws):
            return None
        table = np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), size)
        at = size - self.prefix_from_end
        prefix = np.ascontiguousarray(table[:, at : at + 4]).view("<u4").reshape(-1)
        if not (prefix == self.stored_count).all():
            return None
        body = table[:, size - self.offset_from_end :]
        if self.image_step:
            rows, cols = self.shape
            body = body.reshape(len(raws), rows, self.image_step)[:, :, : cols * self.dtype.itemsize]
        return np.ascontiguousarray(body).view(self.dtype).reshape(len(raws), -1).astype(np.float32)

    def _gathered(self, raws: list[bytes]) -> np.ndarray | None:
        """Values at the byte offsets of the first message's layout (nested structs, non-last arrays)."""
        layout = self.layout
        if layout is None or any(len(r) != layout.size for r in raws):
            return None
        table = np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), layout.size)
        values = layout.gather(table)
        return None if values is None or values.shape[1] != self.count else values.astype(np.float32)

    @property
    def stored_count(self) -> int:
        """The element count serialized before the array (bytes for an image)."""
        return self.shape[0] * self.image_step if self.image_step else self.count


def make_plan(topic: str, msgtype: str, msg: Any, raw: bytes, *, field: str | None,
              shape: tuple[int, int] | None, fields_of: Callable[[str], list], grid: bool = True,
              ros1: bool = False) -> FieldPlan:
    """The plan for a topic, from its first message; InvalidDataError says what does not fit."""
    if is_image(msgtype) and field in (None, "data"):
        return _image_plan(topic, msg, raw, shape)
    field = field or _only_array(topic, msgtype, fields_of)
    steps = parse_path(field)
    try:
        check_path(fields_of, msgtype, steps, field)
        array = values_of(msg, steps)
    except InvalidDataError as exc:
        raise InvalidDataError(f"{topic}: {exc}") from None
    except (AttributeError, IndexError):
        raise InvalidDataError(f"{topic}: the first message has no {field} (an index past its array?)") from None
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_) or array.dtype.kind == "c":
        raise InvalidDataError(f"{topic}: field {field} of {msgtype} does not hold numbers")
    count = int(array.size)
    if count == 0:
        raise InvalidDataError(f"{topic}: field {field} is empty in the first message")
    layout = byte_layout(fields_of, msgtype, raw, steps, ros1=ros1)
    if layout is not None and len(layout.offsets) != count:
        layout = None
    if not grid:
        return FieldPlan(topic, field, (count,), count, array.dtype, 0, steps=steps, layout=layout)
    shape = shape or _layout_shape(msg, count) or _no_shape(topic, field, count)
    if shape[0] * shape[1] != count:
        raise InvalidDataError(
            f"{topic}: --shape {shape[0]}x{shape[1]} needs {shape[0] * shape[1]} values, but {field} holds {count} "
            f"per message (shapes that fit: {', '.join(fitting_shapes(count))})"
        )
    from_end = _offset_from_end(array, raw, count, msgtype, field, fields_of) if is_simple_path(steps) else 0
    plan = FieldPlan(topic, field, shape, count, array.dtype, from_end, steps=steps, layout=layout)
    return _with_prefix(plan, raw)


def is_simple_path(steps: tuple[Step, ...]) -> bool:
    return all(s.index is None for s in steps)


def _with_prefix(plan: FieldPlan, raw: bytes) -> FieldPlan:
    """The plan with where its count sits (just before the array, or before alignment padding)."""
    if not plan.offset_from_end:
        return plan
    start = len(raw) - plan.offset_from_end
    for gap in (4, 8):
        if start >= gap and int.from_bytes(raw[start - gap : start - gap + 4], "little") == plan.stored_count:
            return dataclasses.replace(plan, prefix_from_end=plan.offset_from_end + gap)
    return dataclasses.replace(plan, offset_from_end=0)


def _image_plan(topic: str, msg: Any, raw: bytes, shape: tuple[int, int] | None) -> FieldPlan:
    encoding = str(msg.encoding).lower()
    if encoding not in IMAGE_ENCODINGS:
        raise InvalidDataError(
            f"{topic}: image encoding {msg.encoding!r} is not supported (use mono8, mono16 or 32FC1)"
        )
    kind, full_scale = IMAGE_ENCODINGS[encoding]
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    rows, cols, step = int(msg.height), int(msg.width), int(msg.step)
    if rows * cols == 0 or step < cols * dtype.itemsize:
        raise InvalidDataError(f"{topic}: an image of {cols}x{rows} pixels with a row step of {step} bytes is not usable")
    if shape is not None and shape != (rows, cols):
        raise InvalidDataError(f"{topic}: --shape {shape[0]}x{shape[1]} differs from the image's {rows}x{cols} pixels")
    data = np.asarray(msg.data)
    offset = _view_offset(data, raw)
    from_end = len(raw) - offset if offset is not None and offset + data.nbytes == len(raw) else 0
    plan = FieldPlan(topic, "data", (rows, cols), rows * cols, dtype, from_end, image_step=step, full_scale=full_scale)
    return _with_prefix(plan, raw)


def _only_array(topic: str, msgtype: str, fields_of: Callable[[str], list]) -> str:
    arrays = [p for p, is_array in numeric_fields(fields_of, msgtype) if is_array]
    plain = [p for p in arrays if "[" not in p]  # a numeric array field, not a leaf of per-element structs
    if len(arrays) == 1 or len(plain) == 1:
        return (plain or arrays)[0]
    if not arrays:
        raise InvalidDataError(f"{topic}: {msgtype} has no numeric array field (not a tactile topic)")
    shown = ", ".join(arrays[:8]) + (f", and {len(arrays) - 8} more" if len(arrays) > 8 else "")
    raise InvalidDataError(f"{topic}: {msgtype} has several numeric arrays; choose one with --field ({shown})")


def _layout_shape(msg: Any, count: int) -> tuple[int, int] | None:
    """(rows, cols) from a *MultiArray's layout dims, size-1 dims dropped; None when it says nothing."""
    dims = getattr(getattr(msg, "layout", None), "dim", None)
    if not dims:
        return None
    sizes = [int(d.size) for d in dims if int(d.size) != 1]
    if len(sizes) == 2 and sizes[0] * sizes[1] == count:
        return sizes[0], sizes[1]
    if len(sizes) == 1 and sizes[0] == count:
        return 1, count
    return None


def _no_shape(topic: str, field: str, count: int) -> tuple[int, int]:
    raise InvalidDataError(
        f"{topic}: {field} holds {count} values per message and nothing says their grid; "
        f"give --shape ROWSxCOLS (shapes that fit: {', '.join(fitting_shapes(count))})"
    )


def fitting_shapes(count: int, *, limit: int = 4) -> list[str]:
    """Grids of exactly `count` taxels, the squarest first."""
    pairs = [(r, count // r) for r in range(1, int(count**0.5) + 1) if count % r == 0]
    return [f"{r}x{c}" for r, c in reversed(pairs)][:limit]


def _offset_from_end(array: np.ndarray, raw: bytes, count: int, msgtype: str, field: str,
                     fields_of: Callable[[str], list]) -> int:
    """Bytes from the array to the message end when the array is the message's last bytes, else 0."""
    if array.dtype == np.bool_ or not _is_last_field(msgtype, field, fields_of):
        return 0
    offset = _view_offset(array, raw)
    if offset is None or offset + count * array.dtype.itemsize != len(raw):
        return 0
    return len(raw) - offset


def _is_last_field(msgtype: str, path: str, fields_of: Callable[[str], list]) -> bool:
    """The path names the type's last field at every level, and ends in a sequence (counted)."""
    typename, parts = msgtype, path.split(".")
    for depth, part in enumerate(parts):
        fields = fields_of(typename)
        if not fields or fields[-1][0] != part:
            return False
        node, spec = fields[-1][1]
        if depth == len(parts) - 1:
            return node == _SEQUENCE  # fixed arrays have no count before them to check
        if node != _NAME:
            return False
        typename = spec
    return False


def _view_offset(array: np.ndarray, raw: bytes) -> int | None:
    """Where a decoded array sits in the serialized message, when rosbags returned a view of it."""
    base = np.frombuffer(raw, np.uint8)
    start = array.__array_interface__["data"][0] - base.__array_interface__["data"][0]
    return start if 0 <= start <= len(raw) else None
