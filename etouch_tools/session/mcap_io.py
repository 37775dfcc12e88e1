"""The one MCAP reader of the package: `McapFile` walks a file once; `iter_in_log_time` merges its messages.

Everything that reads MCAP (the session reader, `recover`, classify's rewriter) goes through
`McapFile`. Opening a file walks the framing of its data section once (9 bytes per record, no
decompression), so chunks, top-level messages, metadata and attachments are known whatever the
file carries: a summary or not, repeated schemas/channels or not, chunked or not, an index or
not, cut off or not. The summary, when present, adds the schemas/channels it repeats and the
statistics. Records are parsed in `session.mcap_records`.
"""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap import records as R

from etouch_tools.session import limits
from etouch_tools.session.mcap_records import (  # noqa: F401 - re-exported: the reader's vocabulary
    _U16, COMPRESSIONS, FRAME, MAGIC, MESSAGE_DATA_AT, MESSAGE_HEAD, ChunkRef,
    FileBytes, McapDamage, Msg, Op, OverLimit, _unpack, chunk_ref, decompress, index_entries, index_fits, parse,
    parse_message, records,
)
from etouch_tools.session.mcap_scan import keep_definition, summary_records, summary_start

_LIMITED = {Op.SCHEMA: "schema", Op.CHANNEL: "schema", Op.METADATA: "schema", Op.HEADER: "schema",
            Op.MESSAGE: "message", Op.ATTACHMENT: "attachment"}  # record -> the limit its length is held to
_DEFINITIONS = (Op.HEADER, Op.SCHEMA, Op.CHANNEL, Op.METADATA)  # parsed during the walk


class McapFile:
    """One MCAP file, mapped read-only and walked once. The file itself is never written.

    `complete`: the data section ended (DataEnd or Footer) and the file closes with footer and
    magic. `summary`: the footer points at a summary section that parsed. A walk that meets
    damaged framing stops there (`stopped_at`, `problem`); with `resync=True` (recover) it
    skips forward to the next well-formed chunk instead, counting the bytes skipped. A record
    whose framing holds but whose fields do not (or that is over a `session.limits` limit) is
    skipped with a note in `skipped`; a chunk cut by the end of the file is kept as `partial`.
    """

    def __init__(self, path: Path | str, *, resync: bool = False) -> None:
        self.path = Path(path)
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        self.size = os.fstat(self._file.fileno()).st_size
        # read with pread, not mapped: a map's page faults pull in (and count in RSS) most of the file
        self.buf = FileBytes(self._file.fileno(), self.size)
        self.header: R.Header | None = None
        self.schemas: dict[int, R.Schema] = {}
        self.channels: dict[int, R.Channel] = {}
        self.chunks: list[ChunkRef] = []
        self.loose: list[tuple[int, int]] = []  # top-level messages: (offset, body length)
        self.metadata: list[R.Metadata] = []
        self.attachments: list[tuple[int, int]] = []
        self.statistics: R.Statistics | None = None
        self.summary = False
        self.data_ended = False
        self.complete = False
        self.stopped_at: int | None = None
        self.problem = ""
        self.resyncs = 0
        self.bytes_skipped = 0
        self.problems: list[str] = []
        self.skipped: list[str] = []  # records skipped whole: over a limit, or fields that do not parse
        self._chunk_defs_loaded = False
        self.order: list[tuple[int, int, int]] = []  # (opcode, offset, body length) of data records, file order
        self._chunk_at: dict[int, ChunkRef] = {}
        self._metadata_at: dict[int, R.Metadata] = {}
        self.chunks_opened: set[int] = set()  # offsets of chunks that decompressed and checked out
        self.limits = limits.current()
        self._walk(resync)
        self._read_footer()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the walk ----------------------------------------------------------------------------

    def _walk(self, resync: bool) -> None:
        buf, size, pos = self.buf, self.size, len(MAGIC)
        while pos < size:
            if size - pos < FRAME.size:
                self._stop(pos, "cut inside a record header")
                return
            head = buf[pos : pos + 64]  # framing and, for a chunk, its header: one read per record
            opcode, length = FRAME.unpack_from(head, 0)
            end = pos + FRAME.size + length
            if end > size:
                if resync and not self._is_chunk_start(pos, whole=False):
                    pos = self._resync(pos)
                    continue
                self._stop(pos, self._cut_at(opcode, pos, length, head))
                return
            try:
                self._take(opcode, pos, length, head)
            except (ValueError, struct.error, EOFError, UnicodeDecodeError) as exc:
                if resync and opcode == Op.CHUNK:
                    pos = self._resync(pos)
                    continue
                self._skip(f"unreadable record (opcode {opcode}) at byte {pos}, skipped ({exc})")
            pos = end
            if opcode in (Op.DATA_END, Op.FOOTER):
                self.data_ended = True
                return
        self._stop(pos, "no footer: the writer did not finish (killed, or the file was cut)")

    def _stop(self, pos: int, why: str) -> None:
        self.stopped_at, self.problem = pos, why
        self.bytes_skipped += self.size - pos
        self.problems.append(why)

    def _skip(self, note: str) -> None:
        self.skipped.append(note)
        self.problems.append(note)

    def _cut_at(self, opcode: int, pos: int, length: int, head: bytes) -> str:
        """What the end of the file cut; a chunk whose header is there is kept as partial."""
        why = f"cut inside a record (opcode {opcode}) at byte {pos}"
        if opcode != Op.CHUNK:
            return why
        try:
            ref = chunk_ref(head, 0, length, file_pos=pos)
        except (ValueError, struct.error):
            return why
        if ref.data_at >= self.size:
            return why
        ref.partial, ref.data_len, ref.length = True, min(ref.data_len, self.size - ref.data_at), self.size - pos
        self.chunks.append(ref)
        self._chunk_at[pos] = ref
        self.order.append((Op.CHUNK, pos, length))
        return (f"the file ends inside the chunk at byte {pos} ({self.size - pos} of its {FRAME.size + length} bytes "
                f"are there): its complete messages are read, the rest of it is lost")

    def _take(self, opcode: int, pos: int, length: int, head: bytes) -> None:
        kind = _LIMITED.get(opcode)
        if kind is not None and length > (cap := getattr(self.limits, f"{kind}_bytes")):
            self._skip(f"{_NAMES.get(opcode, 'record')} record at byte {pos} {limits.over(kind, length, cap)}; skipped")
            return
        body = self.buf[pos + FRAME.size : pos + FRAME.size + length] if opcode in _DEFINITIONS else b""
        if opcode == Op.CHUNK:
            self.chunks.append(chunk_ref(head, 0, length, file_pos=pos))
            self._chunk_at[pos] = self.chunks[-1]
        elif opcode == Op.MESSAGE_INDEX and self.chunks and self.chunks[-1].end <= pos:
            if length < 6:
                raise ValueError("message index record too short")
            (cid,) = _unpack(_U16, head, FRAME.size)
            last = self.chunks[-1]
            last.index[cid] = (pos, FRAME.size + length)
            last.index_end = pos + FRAME.size + length
        elif opcode == Op.MESSAGE:
            if length < MESSAGE_HEAD.size:
                raise ValueError("message record too short")
            self.loose.append((pos, length))
        elif opcode == Op.HEADER:
            self.header = parse(opcode, body)
        elif opcode == Op.SCHEMA:
            rec = parse(opcode, body)
            self.schemas.setdefault(rec.id, rec)
        elif opcode == Op.CHANNEL:
            rec = parse(opcode, body)
            self.channels.setdefault(rec.id, rec)
        elif opcode == Op.METADATA:
            self.metadata.append(parse(opcode, body))
            self._metadata_at[pos] = self.metadata[-1]
        elif opcode == Op.ATTACHMENT:
            self.attachment(pos, length)  # parsed once here (bounded by its limit): later reads cannot fail
            self.attachments.append((pos, length))
        if opcode in (Op.CHUNK, Op.MESSAGE, Op.METADATA, Op.ATTACHMENT):  # after parsing: a skipped record is not copied
            self.order.append((opcode, pos, length))
        # indexes, statistics and summary offsets in the data section are not needed: the walk sees it all

    def _is_chunk_start(self, pos: int, *, whole: bool = True) -> bool:
        if self.buf[pos] != Op.CHUNK or pos + FRAME.size > self.size:
            return False
        _op, length = _unpack(FRAME, self.buf, pos)
        if whole and pos + FRAME.size + length > self.size:
            return False
        try:
            ref = chunk_ref(self.buf[pos : pos + 64], 0, length, file_pos=pos)
        except (ValueError, struct.error):
            return False
        return ref.compression in COMPRESSIONS and ref.data_at + ref.data_len == pos + FRAME.size + length

    def _resync(self, pos: int) -> int:
        """The next offset after `pos` where a well-formed, complete chunk starts (or the end)."""
        self.resyncs += 1
        probe = pos + 1
        while (probe := self.buf.find(b"\x06", probe)) >= 0:
            if self._is_chunk_start(probe):
                self.bytes_skipped += probe - pos
                self.problems.append(f"damaged records at bytes {pos}-{probe}, skipped")
                return probe
            probe += 1
        self.bytes_skipped += self.size - pos
        self.problems.append(f"damaged records from byte {pos} to the end")
        self.stopped_at = pos
        return self.size

    def _read_footer(self) -> None:
        start, problem = summary_start(self.buf, self.size)
        if start is None:
            self.problem = self.problem or problem
            return
        self.complete = self.data_ended and self.stopped_at is None
        if not start:
            return
        try:
            for op, body in summary_records(self.buf, start, self.size):
                self._summary_record(op, body)
        except (McapDamage, ValueError, struct.error, EOFError) as exc:
            self.complete = False
            self.problem = self.problem or f"summary unreadable: {exc}"
            return
        self.summary = True

    def _summary_record(self, op: int, body: Any) -> None:
        if len(body) > (cap := self.limits.schema_bytes):
            note = f"a {_NAMES[op]} record {limits.over('schema', len(body), cap)}; skipped"
            if note not in self.skipped:
                self._skip(note)
            return
        stats = keep_definition(parse(op, body), self.schemas, self.channels)
        if stats is not None:
            self.statistics = stats

    # -- chunks ----------------------------------------------------------------------------

    def chunk_records(self, ref: ChunkRef, raw: bytes | None = None) -> bytes | bytearray:
        """A chunk's uncompressed records; `raw` = the file's bytes from the chunk's start, if read already."""
        data = decompress(ref, raw if raw is not None else self.raw(ref.offset, ref.end), base=ref.offset)
        self.chunks_opened.add(ref.offset)
        return data

    def raw(self, start: int, end: int) -> bytes:
        """Bytes of the file, read (not through the map: a whole-file pass would otherwise keep
        every page it touched in this process's RSS)."""
        end = min(end, self.size)
        return os.pread(self._file.fileno(), end - start, start) if end > start else b""

    def load_chunk_definitions(self) -> list[str]:
        """Schemas and channels that only chunks define (no summary repeats them). Returns problems."""
        if self._chunk_defs_loaded:
            return []
        self._chunk_defs_loaded = True
        missing = [c for c in self.chunks if not c.index or set(c.index) - set(self.channels)]
        known_schemas = all(ch.schema_id == 0 or ch.schema_id in self.schemas for ch in self.channels.values())
        if not missing and known_schemas:
            return []
        problems = []
        for ref in self.chunks:
            schemas_known = all(ch.schema_id == 0 or ch.schema_id in self.schemas for ch in self.channels.values())
            if ref.index and not set(ref.index) - set(self.channels) and schemas_known:
                continue
            try:
                self.learn_definitions(self.chunk_records(ref))
            except (McapDamage, ValueError, struct.error, EOFError) as exc:
                problems.append(str(exc))
        return problems

    def learn_definitions(self, data: bytes | bytearray) -> None:
        """Schemas and channels defined inside one chunk's uncompressed records."""
        for op, pos, length in records(data, 0, len(data)):
            if op in (Op.SCHEMA, Op.CHANNEL):
                self._summary_record(op, data[pos + FRAME.size : pos + FRAME.size + length])

    def chunk_messages(self, ref: ChunkRef, data: bytes | bytearray, wanted: set[int] | None) -> list[Msg]:
        indexed = self._indexed_messages(ref, data, wanted) if wanted is not None and ref.index else None
        if indexed is not None:
            return indexed
        out = []
        for op, pos, length in records(data, 0, len(data)):
            if op == Op.MESSAGE:
                (cid,) = struct.unpack_from("<H", data, pos + FRAME.size)
                if wanted is None or cid in wanted:
                    out.append(parse_message(data, pos, length))
        return out

    def _indexed_messages(self, ref: ChunkRef, data: bytes | bytearray, wanted: set[int]) -> list[Msg] | None:
        """The wanted messages at their MessageIndex offsets, in file order: a few labels need not
        walk a chunk of ~300 frames. None when an entry does not point at a message of its channel."""
        found: list[tuple[int, int]] = []
        for cid in wanted & set(ref.index):
            offsets = self.index_offsets(ref, cid)
            lengths = None if offsets is None else index_fits(data, offsets, cid)
            if offsets is None or lengths is None:
                self.note_bad_index(ref)
                return None
            found += zip(offsets.tolist(), lengths.tolist())
        return [parse_message(data, off, length) for off, length in sorted(found)]

    def index_offsets(self, ref: ChunkRef, cid: int) -> np.ndarray | None:
        """The chunk offsets one channel's MessageIndex lists (None when the record does not parse)."""
        try:
            return index_entries(self.buf, *ref.index[cid])[:, 1]
        except (McapDamage, ValueError):
            return None

    def note_bad_index(self, ref: ChunkRef) -> None:
        """A MessageIndex that does not match its chunk: the chunk's own records are read instead."""
        note = f"the message index of the chunk at byte {ref.offset} does not match the chunk; its records were read instead"
        if note not in self.skipped:
            self._skip(note)

    def loose_messages(self, wanted: set[int] | None) -> list[Msg]:
        msgs = (self.message_at(pos, length) for pos, length in self.loose)
        return [m for m in msgs if wanted is None or m.channel_id in wanted]

    def chunk_at(self, pos: int) -> ChunkRef:
        return self._chunk_at[pos]

    def metadata_at(self, pos: int) -> R.Metadata:
        return self._metadata_at[pos]

    def message_at(self, pos: int, length: int) -> Msg:
        return parse_message(self.buf[pos : pos + FRAME.size + length], 0, length)

    def attachment(self, pos: int, length: int) -> R.Attachment:
        return parse(Op.ATTACHMENT, self.buf[pos + FRAME.size : pos + FRAME.size + length])

    def chunks_with(self, wanted: set[int] | None) -> list[ChunkRef]:
        """Chunks that may hold messages of `wanted` (all when None; a chunk without indexes always)."""
        return [c for c in self.chunks if wanted is None or not c.index or wanted & set(c.index)]


_NAMES = {Op.HEADER: "header", Op.SCHEMA: "schema", Op.CHANNEL: "channel", Op.MESSAGE: "message",
          Op.METADATA: "metadata", Op.ATTACHMENT: "attachment", Op.STATISTICS: "statistics"}


def iter_in_log_time(f: McapFile, wanted: set[int] | None, *, on_damage: Any) -> Iterator[Msg]:
    """Messages of `wanted` channels in log-time order; ties in file order (as mcap's indexed reader).

    Chunks are opened lazily, in order of their start time, only once the merge reaches it.
    `on_damage(ref, exc)` decides what a damaged chunk does (raise, or count and skip).
    """
    sources: list[tuple[int, int, Iterable[Msg] | ChunkRef]] = []
    loose = f.loose_messages(wanted)
    if loose:
        sources.append((min(m.log_time for m in loose), 0, loose))
    sources += [(c.start_ns, c.offset, c) for c in f.chunks_with(wanted)]
    sources.sort(key=lambda s: (s[0], s[1]))
    heap: list[tuple[int, int, int, Msg]] = []
    order = 0
    for start_ns, _offset, src in sources:
        while heap and heap[0][0] < start_ns:
            yield heapq.heappop(heap)[3]
        msgs: Iterable[Msg]
        if isinstance(src, ChunkRef):
            try:
                msgs = f.chunk_messages(src, f.chunk_records(src), wanted)
            except McapDamage as exc:
                on_damage(src, exc)
                continue
        else:
            msgs = src
        for m in msgs:
            heapq.heappush(heap, (m.log_time, order, 0, m))
            order += 1
    while heap:
        yield heapq.heappop(heap)[3]
