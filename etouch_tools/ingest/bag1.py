"""ROS 1 bags read record by record in file order, as `rosbag reindex` does: for bags whose index
is missing or damaged (a killed recorder, a cut copy).

rosbags' reader needs the index at the end of the file; this one walks the records from the start
(bag header, chunks, connections, message data) and keeps every complete message it finds. A chunk
cut by the end of the file is read up to the cut (uncompressed), or as far as its lz4/bz2 stream
decompresses. Decompression is bounded by the chunk's declared size and the chunk limit (`session.limits`).

`SalvageReader` offers the part of rosbags' reader interface `ForeignSource` uses (`connections`,
`messages(connections=...)`, `close()`); `damage` says in words what could not be read.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any
from pathlib import Path

from etouch_tools.errors import InvalidDataError
from etouch_tools.ingest.bounds import max_chunk_bytes

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAG_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
RECORD_NAMES = {OP_MSG: "a message", OP_BAG_HEADER: "the bag header", OP_INDEX: "an index",
                OP_CHUNK_INFO: "a chunk-info (index)", OP_CONNECTION: "a connection"}
MAX_HEADER_BYTES = 16 << 20  # a record header (a connection's message definition is in its data)


@dataclass
class Connection:
    """One connection, as rosbags' reader names its fields."""

    id: int
    topic: str
    msgtype: str  # pkg/msg/Type
    msgdef: Any  # rosbags MessageDefinition
    md5sum: str
    callerid: str | None = None
    latching: int | None = None
    msgcount: int = 0


@dataclass
class _Chunk:
    at: int  # file offset of the chunk's data
    stored: int  # bytes of data present in the file
    compression: str
    size: int  # declared uncompressed size
    cut: bool  # the file ends inside it


@dataclass
class SalvageReader:
    """A ROS 1 bag walked in file order. `open()` scans it once; `messages()` reads chunk by chunk."""

    path: Path
    connections: list[Connection] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    messages_cut: int = 0  # messages begun but cut by the end of the data
    _chunks: list[_Chunk] = field(default_factory=list)
    _by_id: dict[int, Connection] = field(default_factory=dict)
    _loose: list[tuple[int, int, int, int]] = field(default_factory=list)  # (offset, length, conn, time) outside chunks

    def open(self) -> SalvageReader:
        with self.path.open("rb") as f:
            head = f.read(len(MAGIC))
            if head != MAGIC:
                what = f"cut at byte {len(head)}, inside its first line" if MAGIC.startswith(head) else "not a ROS 1 bag (version 2.0)"
                raise InvalidDataError(f"{self.path}: {what}; nothing to read")
            self._scan(f, self.path.stat().st_size)
        if not self._chunks and not self._loose and not self.connections:
            reason = "; ".join(self.problems) or "no records after the bag header"
            raise InvalidDataError(f"{self.path}: nothing readable in this ROS 1 bag ({reason})")
        for chunk in self._chunks:  # counts per connection (a second pass reads the messages)
            for conn_id, _, _ in self._records(chunk, count_only=True):
                self._count(conn_id)
        for _, _, conn_id, _ in self._loose:
            self._count(conn_id)
        return self

    def close(self) -> None:
        pass

    @property
    def damage(self) -> str:
        return "; ".join(self.problems)

    @property
    def message_count(self) -> int:
        return sum(c.msgcount for c in self.connections)

    # -- the scan --------------------------------------------------------------------------------

    def _scan(self, f, size: int) -> None:
        pos = len(MAGIC)
        index_pos = None
        while pos < size:
            record = _read_record_head(f, pos, size)
            if record is None:
                self.problems.append(f"cut at byte {size:,} inside the header of a record begun at byte {pos:,}")
                break
            header, data_at, data_len = record
            op = header.get("op", b"\0")[0]
            stored = min(data_len, size - data_at)
            if op == OP_BAG_HEADER:
                index_pos = _u64(header.get("index_pos", b""))
            elif op == OP_CHUNK:
                self._chunk(f, header, data_at, data_len, stored, size)
            elif op == OP_CONNECTION and stored == data_len:
                f.seek(data_at)
                self._connection(header, f.read(data_len))
            elif op == OP_MSG and stored == data_len:
                self._loose.append((data_at, data_len, _u32(header.get("conn", b"")), _time(header.get("time", b""))))
            if stored < data_len:
                if op != OP_CHUNK:
                    what = RECORD_NAMES.get(op, f"op {op}")
                    self.problems.append(f"cut at byte {size:,} inside {what} record begun at byte {pos:,}")
                break
            pos = data_at + data_len
        self._index_problem(index_pos, size)

    def _index_problem(self, index_pos: int | None, size: int) -> None:
        if index_pos is None:
            self.problems.insert(0, "no bag header record")
        elif index_pos == 0:
            self.problems.insert(0, "no index (the recorder did not finish)")
        elif index_pos >= size:
            self.problems.insert(0, f"cut: its index should start at byte {index_pos:,} but the file has {size:,} bytes")

    def _chunk(self, f, header: dict, data_at: int, data_len: int, stored: int, size: int) -> None:
        compression = header.get("compression", b"none").decode("ascii", "replace")
        declared = _u32(header.get("size", b""))
        cut = stored < data_len
        if compression not in ("none", "lz4", "bz2"):
            self.problems.append(f"chunk at byte {data_at:,}: compression {compression!r} is not supported; skipped")
        elif max(declared, data_len) > (limit := max_chunk_bytes()):
            self.problems.append(f"chunk at byte {data_at:,} declares {max(declared, data_len) / 2**20:.0f} MiB, "
                                 f"over the {limit >> 20} MiB limit; skipped")
        else:
            self._chunks.append(_Chunk(data_at, stored, compression, declared, cut))
        if cut:
            self.problems.append(f"cut at byte {size:,} inside a chunk ({stored:,} of its {data_len:,} bytes): "
                                 "everything recorded after the cut is lost")

    def _connection(self, header: dict, data: bytes) -> None:
        from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat

        conn_id = _u32(header.get("conn", b""))
        if conn_id in self._by_id:
            return
        fields = _fields(data, 0, len(data)) or {}
        text = {k: v.decode("utf-8", "replace") for k, v in fields.items()}
        topic = header.get("topic", b"").decode("utf-8", "replace") or text.get("topic", "")
        conn = Connection(
            conn_id, topic, _normalized_type(text.get("type", "")),
            MessageDefinition(MessageDefinitionFormat.MSG, text.get("message_definition", "")),
            text.get("md5sum", ""), text.get("callerid"),
            int(text["latching"]) if text.get("latching", "").isdigit() else None,
        )
        self._by_id[conn_id] = conn
        self.connections.append(conn)

    def _count(self, conn_id: int) -> None:
        if conn_id in self._by_id:
            self._by_id[conn_id].msgcount += 1

    # -- reading ---------------------------------------------------------------------------------

    def messages(self, connections: list | tuple = ()) -> Iterator[tuple[Connection, int, bytes]]:
        """(connection, log time ns, message bytes) in file order (by time within a chunk)."""
        wanted = {c.id for c in connections} if connections else set(self._by_id)
        with self.path.open("rb") as f:
            for at, length, conn_id, t in self._loose:
                if conn_id in wanted and conn_id in self._by_id:
                    f.seek(at)
                    yield self._by_id[conn_id], t, f.read(length)
        for chunk in self._chunks:
            found = [(t, conn_id, data) for conn_id, t, data in self._records(chunk) if conn_id in wanted]
            found.sort(key=lambda m: m[0])
            for t, conn_id, data in found:
                yield self._by_id[conn_id], t, data

    def _records(self, chunk: _Chunk, *, count_only: bool = False) -> Iterator[tuple[int, int, bytes]]:
        """(conn, time, data) of each complete message record of a chunk; connections on the way are added."""
        data = self._chunk_data(chunk)
        pos, end = 0, len(data)
        while pos + 4 <= end:
            header_len = _u32(data[pos : pos + 4])
            if header_len > MAX_HEADER_BYTES or pos + 8 + header_len > end:
                break
            header = _fields(data, pos + 4, pos + 4 + header_len)
            data_at = pos + 8 + header_len
            data_len = _u32(data[data_at - 4 : data_at])
            if header is None or data_at + data_len > end:
                break
            op = header.get("op", b"\0")[0]
            if op == OP_CONNECTION:
                self._connection(header, bytes(data[data_at : data_at + data_len]))
            elif op == OP_MSG:
                conn_id, t = _u32(header.get("conn", b"")), _time(header.get("time", b""))
                yield conn_id, t, b"" if count_only else bytes(data[data_at : data_at + data_len])
            pos = data_at + data_len
        if pos < end and count_only:
            self.messages_cut += 1

    def _chunk_data(self, chunk: _Chunk) -> memoryview:
        with self.path.open("rb") as f:
            f.seek(chunk.at)
            stored = f.read(chunk.stored)
        if chunk.compression == "none":
            return memoryview(stored)[: chunk.size]
        try:
            if chunk.compression == "lz4":
                import lz4.frame

                out = lz4.frame.LZ4FrameDecompressor().decompress(stored, max_length=chunk.size)
            else:
                out = bz2.BZ2Decompressor().decompress(stored, max_length=chunk.size)
        except Exception:  # noqa: BLE001 - a damaged stream: what decoded before it is lost too
            if not chunk.cut:
                self.problems.append(f"chunk at byte {chunk.at:,}: its {chunk.compression} data do not decompress; skipped")
            return memoryview(b"")
        return memoryview(out)


def check_chunk_sizes(path: Path, chunk_positions: list[int]) -> None:
    """Refuse an indexed bag one of whose chunks is over the limit before rosbags inflates it whole:
    by its declared size, and for lz4/bz2 chunks by what the stream really gives (decompressed here
    with an output cap, in pieces: a stream may lie about its size)."""
    size, limit = path.stat().st_size, max_chunk_bytes()
    with path.open("rb") as f:
        for pos in chunk_positions:
            record = _read_record_head(f, pos, size)
            if record is None:
                continue  # rosbags says what is wrong with it
            header, data_at, data_len = record
            declared = max(_u32(header.get("size", b"")), data_len)
            if declared > limit:
                raise InvalidDataError(f"{path}: the chunk at byte {pos:,} declares {declared / 2**20:,.0f} MiB, "
                                       f"over the {limit >> 20} MiB limit; not read")
            compression = header.get("compression", b"none").decode("ascii", "replace")
            if compression in ("lz4", "bz2") and _inflated_size(f, data_at, min(data_len, size - data_at), compression, limit) > limit:
                raise InvalidDataError(f"{path}: the chunk at byte {pos:,} inflates to more than {limit >> 20} MiB "
                                       f"(it declares {declared / 2**20:,.1f} MiB), over the limit; not read")


def _inflated_size(f, data_at: int, data_len: int, compression: str, limit: int) -> int:
    """Bytes a chunk's stream decompresses to, counted up to just past the limit (never held whole)."""
    import lz4.frame

    d = lz4.frame.LZ4FrameDecompressor() if compression == "lz4" else bz2.BZ2Decompressor()
    f.seek(data_at)
    total, left, piece = 0, data_len, 1 << 20
    try:
        while total <= limit and not d.eof:
            data = b""
            if d.needs_input:  # else the last call stopped at max_length: more output is waiting
                data = f.read(min(piece, left))
                left -= len(data)
                if not data:
                    break
            total += len(d.decompress(data, max_length=piece))
    except Exception:  # noqa: BLE001 - a damaged stream: rosbags says what is wrong with it
        return 0
    return total


def _read_record_head(f, pos: int, size: int) -> tuple[dict, int, int] | None:
    """(header fields, data offset, declared data length) of the record at `pos`, or None when cut."""
    if pos + 4 > size:
        return None
    f.seek(pos)
    header_len = _u32(f.read(4))
    if header_len > MAX_HEADER_BYTES or pos + 8 + header_len > size:
        return None
    raw = f.read(header_len + 4)
    header = _fields(raw, 0, header_len)
    if header is None:
        return None
    return header, pos + 8 + header_len, _u32(raw[header_len:])


def _fields(buf, start: int, end: int) -> dict[str, bytes] | None:
    """`len name=value` fields of a record header (or a connection's data); None when malformed."""
    out: dict[str, bytes] = {}
    pos = start
    while pos + 4 <= end:
        n = _u32(buf[pos : pos + 4])
        if pos + 4 + n > end:
            return None
        item = bytes(buf[pos + 4 : pos + 4 + n])
        name, sep, value = item.partition(b"=")
        if not sep:
            return None
        out[name.decode("ascii", "replace")] = value
        pos += 4 + n
    return out if pos == end else None


def _u32(b) -> int:
    return struct.unpack("<I", b)[0] if len(b) == 4 else 0


def _u64(b) -> int:
    return struct.unpack("<Q", b)[0] if len(b) == 8 else 0


def _time(b) -> int:
    if len(b) != 8:
        return 0
    sec, nsec = struct.unpack("<II", b)
    return sec * 1_000_000_000 + nsec


def _normalized_type(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


# -- recover: an indexed copy ------------------------------------------------------------------------

@dataclass
class Bag1RecoverReport:
    source: Path
    output: Path
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages kept
    problems: list[str] = field(default_factory=list)

    @property
    def data_lost(self) -> bool:
        return bool(self.problems)

    @property
    def messages_kept(self) -> int:
        return sum(self.messages.values())


def recover_bag1(source: Path | str, output: Path | str, *, overwrite: bool = False) -> Bag1RecoverReport:
    """Write every complete message of a (cut) ROS 1 bag into a fresh, indexed ROS 1 bag (atomically)."""
    from rosbags.rosbag1 import Writer

    from etouch_tools.outpath import RECOVERED_TAG, derived_output, is_input, output_file
    from etouch_tools.session.atomic import atomic_path, check_new_output

    source = Path(source)
    output = output_file(output, derived_output(source, RECOVERED_TAG, suffix=".bag").name)
    if is_input(source, output):
        raise InvalidDataError(f"{output}: is the input; write the recovered bag elsewhere")
    check_new_output(output, overwrite=overwrite)
    reader = SalvageReader(source).open()
    if not reader.message_count:
        raise InvalidDataError(f"{source}: nothing to recover: no complete message before the cut "
                               f"({reader.damage or 'no messages'})")
    report = Bag1RecoverReport(source, output, problems=list(reader.problems))
    with atomic_path(output, overwrite=overwrite) as tmp:
        with Writer(tmp) as writer:
            out = {}
            for conn in reader.connections:
                out[conn.id] = writer.add_connection(conn.topic, conn.msgtype, msgdef=conn.msgdef.data,
                                                     md5sum=conn.md5sum, callerid=conn.callerid, latching=conn.latching)
            for conn, t, data in reader.messages():
                writer.write(out[conn.id], t, data)
                report.messages[conn.topic] = report.messages.get(conn.topic, 0) + 1
    if reader.messages_cut:
        report.problems.append(f"{reader.messages_cut} message(s) cut by the end of the data")
    return report
