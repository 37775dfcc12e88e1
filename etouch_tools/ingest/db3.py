"""ROS 2 `.db3` bags that SQLite refuses ("database disk image is malformed": a cut copy, a killed
recorder): their rows read straight from the table pages that are whole.

SQLite keeps each table as a b-tree of fixed-size pages; a cut file loses the pages past the cut,
often an interior page among them, and SQLite then refuses the whole file. Every leaf page of a
table that is still whole holds complete rows, so this reads each whole leaf page and keeps the
rows shaped like rosbag2's `messages` (id, topic_id, timestamp, data), `topics` and
`message_definitions`. A row whose data continues on overflow pages past the cut is dropped.

`SalvageDb3` offers the part of rosbags' reader interface `ForeignSource` uses.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from etouch_tools.errors import InvalidDataError

SQLITE_MAGIC = b"SQLite format 3\x00"
TABLE_LEAF = 0x0D
MAX_ROW_BYTES = 256 << 20  # TODO(limits): etouch_tools/session/limits.py, when it lands


def is_cut(path: Path) -> bool:
    """The file holds fewer pages than its header counts (SQLite would fail on the first row past them)."""
    with path.open("rb") as f:
        head = f.read(100)
        size = f.seek(0, 2)
    if len(head) < 100 or not head.startswith(SQLITE_MAGIC) or head[24:28] != head[92:96]:  # the count is current
        return False
    page_size = struct.unpack(">H", head[16:18])[0]
    page_size = 65536 if page_size == 1 else page_size
    return struct.unpack(">I", head[28:32])[0] * page_size > size


@dataclass
class Db3Connection:
    """One topic, as rosbags' reader names its fields."""

    id: int
    topic: str
    msgtype: str
    msgdef: object  # rosbags MessageDefinition
    msgcount: int = 0


@dataclass
class SalvageDb3:
    path: Path
    connections: list[Db3Connection] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    rows_cut: int = 0
    _messages: list[tuple[int, int, int, int]] = field(default_factory=list)  # (timestamp, id, topic_id, cell offset)
    _data: object = None  # the file, memory-mapped
    _geometry: tuple[int, int, int] = (0, 0, 0)  # page size, usable bytes, whole pages

    def open(self) -> SalvageDb3:
        """Scan every whole page once; message bytes are read again, lazily, by `messages()`."""
        import mmap

        with self.path.open("rb") as f:
            size = f.seek(0, 2)
            self._data = data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        if size < 100 or data[:16] != SQLITE_MAGIC:
            raise InvalidDataError(f"{self.path}: not an SQLite file; nothing to read")
        page_size = struct.unpack(">H", data[16:18])[0]
        page_size = 65536 if page_size == 1 else page_size
        usable = page_size - data[20]
        declared = struct.unpack(">I", data[28:32])[0]
        whole = len(data) // page_size
        self._geometry = (page_size, usable, whole)
        if declared > whole:
            self.problems.append(f"cut: it should hold {declared:,} pages of {page_size:,} bytes but holds {whole:,} "
                                 f"({len(data):,} bytes); the rows on the missing pages are lost")
        found_topics, definitions, seen = {}, {}, set()
        for number in range(1, whole + 1):
            for row_id, values, cell_at in self._page_rows(data, number, page_size, usable, whole):
                kind = _shape(values)
                if kind == "message" and row_id not in seen:
                    seen.add(row_id)
                    self._messages.append((values[2], row_id, values[1], cell_at))
                elif kind == "topic":
                    found_topics[row_id] = (values[1], values[2])
                elif kind == "definition":
                    definitions[values[1]] = (values[2], values[3])
        self._messages.sort()
        self._connections(found_topics, definitions)
        if not self._messages:
            raise InvalidDataError(f"{self.path}: no complete message in this damaged .db3 ({self.damage or 'no rows'})")
        return self

    def close(self) -> None:
        self._messages = []
        if hasattr(self._data, "close"):
            self._data.close()

    @property
    def damage(self) -> str:
        return "; ".join(self.problems)

    @property
    def message_count(self) -> int:
        return len(self._messages)

    def messages(self, connections: list | tuple = ()) -> Iterator[tuple[Db3Connection, int, bytes]]:
        by_id = {c.id: c for c in (connections or self.connections)}
        page_size, usable, whole = self._geometry
        for t, _, topic_id, cell_at in self._messages:
            conn = by_id.get(topic_id)
            if conn is not None:
                page_end = cell_at - (cell_at % page_size) + page_size
                cell = _cell(self._data, cell_at, page_end, usable, page_size, whole)
                assert cell is not None, "the message walk found this cell"
                yield conn, t, cell[1][3]

    def _connections(self, found: dict, definitions: dict) -> None:
        from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat

        counts: dict[int, int] = {}
        for _, _, topic_id, _ in self._messages:
            counts[topic_id] = counts.get(topic_id, 0) + 1
        for topic_id in sorted(found):
            name, msgtype = found[topic_id]
            encoding, text = definitions.get(msgtype, ("", ""))
            fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}.get(
                encoding, MessageDefinitionFormat.NONE)
            self.connections.append(Db3Connection(topic_id, name, msgtype, MessageDefinition(fmt, text if fmt.value else ""),
                                                  counts.get(topic_id, 0)))
        orphans = sum(n for topic_id, n in counts.items() if topic_id not in found)
        if orphans:
            self.problems.append(f"{orphans} message(s) of topics whose description is lost; skipped")

    def _page_rows(self, data, number: int, page_size: int, usable: int, whole: int) -> Iterator[tuple[int, list, int]]:
        start = (number - 1) * page_size
        head = start + (100 if number == 1 else 0)
        if data[head] != TABLE_LEAF:
            return
        cells = struct.unpack(">H", data[head + 3 : head + 5])[0]
        for i in range(cells):
            at = head + 8 + 2 * i
            pointer = struct.unpack(">H", data[at : at + 2])[0]
            try:
                row = _cell(data, start + pointer, start + page_size, usable, page_size, whole)
            except (IndexError, ValueError, struct.error):
                row = None
            if row is None:
                self.rows_cut += 1
                continue
            yield (*row, start + pointer)


def _cell(data, pos: int, page_end: int, usable: int, page_size: int, whole: int) -> tuple[int, list] | None:
    """(rowid, values) of one table-leaf cell, its overflow pages followed; None when they are past the cut."""
    length, pos = _varint(data, pos)
    row_id, pos = _varint(data, pos)
    if length > MAX_ROW_BYTES:
        return None
    most = usable - 35
    if length <= most:
        payload = data[pos : pos + length]
    else:
        least = (usable - 12) * 32 // 255 - 23
        local = least + (length - least) % (usable - 4)
        local = local if local <= most else least
        parts = [data[pos : pos + local]]
        page = struct.unpack(">I", data[pos + local : pos + local + 4])[0]
        remaining = length - local
        while remaining > 0:
            if not 1 <= page <= whole:
                return None
            at = (page - 1) * page_size
            chunk = data[at + 4 : at + 4 + min(remaining, usable - 4)]
            parts.append(chunk)
            remaining -= len(chunk)
            page = struct.unpack(">I", data[at : at + 4])[0]
        payload = b"".join(parts)
    if len(payload) != length or pos > page_end:
        return None
    return row_id, _record(payload)


def _record(payload: bytes) -> list:
    header_len, pos = _varint(payload, 0)
    types = []
    while pos < header_len:
        serial, pos = _varint(payload, pos)
        types.append(serial)
    values: list[int | float | bytes | str | None] = []
    pos = header_len
    for serial in types:
        if serial == 0:
            values.append(None)
        elif serial in (8, 9):
            values.append(serial - 8)
        elif 1 <= serial <= 6:
            size = (1, 2, 3, 4, 6, 8)[serial - 1]
            values.append(int.from_bytes(payload[pos : pos + size], "big", signed=True))
            pos += size
        elif serial == 7:
            values.append(struct.unpack(">d", payload[pos : pos + 8])[0])
            pos += 8
        elif serial >= 12:
            size = (serial - 12) // 2
            value = payload[pos : pos + size]
            values.append(value if serial % 2 == 0 else value.decode("utf-8", "replace"))
            pos += size
        else:
            raise ValueError("reserved serial type")
    if pos > len(payload):
        raise ValueError("record past its payload")
    return values


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value = 0
    for i in range(9):
        byte = data[pos + i]
        if i == 8:
            return (value << 8) | byte, pos + 9
        value = (value << 7) | (byte & 0x7F)
        if byte < 0x80:
            return value, pos + i + 1
    raise ValueError("varint")


def _shape(values: list) -> str:
    """Which rosbag2 table a row belongs to, by its columns."""
    if len(values) == 4 and values[0] is None and isinstance(values[1], int) and isinstance(values[2], int) \
            and isinstance(values[3], bytes):
        return "message"
    texts = len(values) in (5, 6) and values[0] is None and all(isinstance(v, str) for v in values[1:])
    if texts and values[2] in ("ros2msg", "ros2idl", ""):
        return "definition"
    if texts and values[1].startswith("/"):
        return "topic"
    return ""
