"""Rewrite a session file record by record: every input record kept, old annotations out, new ones in.

Why a record-level copy and not an append or a decode-and-rewrite (research/mcap.md section 5):
- the input is never opened for writing, so it stays byte-identical;
- chunks of the input are copied verbatim (compressed bytes and their message indexes, no
  decompression), which costs little more than reading the file;
- the derived messages go into their own chunks, interleaved in file order right after the input
  chunks they describe, with full message indexes, so indexed readers (mcap, rosbags, Rerun) and
  file-order stream readers both see a normal file; re-classifying drops those chunks whole;
- a chunk that mixes old annotated channels with others, a chunk without message indexes, and
  every chunk of a file without a summary (truncated) are opened and their kept messages
  re-chunked, so the output always has a complete, valid index.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Protocol

import zstandard
from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.errors import CorruptRecordingError, SchemaMismatchError
from etouch_tools.session import codec

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE_BYTES = 256 * 1024
DERIVED_CHUNK_SPAN_NS = 5_000_000_000  # close a derived chunk after 5 s of log time: keeps it near its frames
MODEL_CARD_ATTACHMENT = "model.json"
_FALLBACK_ID_BASE = 0x8000  # derived ids when a damaged input cannot tell which ids it uses


@dataclass
class DerivedMessage:
    topic: str
    log_time_ns: int
    data: bytes


@dataclass
class RewriteStats:
    chunks_copied: int = 0  # verbatim
    chunks_rebuilt: int = 0  # opened and re-chunked
    chunks_dropped: int = 0  # held only old annotations
    chunks_damaged: int = 0  # CRC or decompression failure (truncated inputs)
    messages_dropped: int = 0  # old annotations
    truncated: bool = False
    stopped_at_byte: int | None = None
    derived_counts: dict[str, int] = field(default_factory=dict)


class McapOutput:
    """A small MCAP writer that can also take input chunks verbatim."""

    def __init__(self, stream: BinaryIO, *, chunk_size_bytes: int = CHUNK_SIZE_BYTES) -> None:
        self._out = stream
        self._chunk_size = chunk_size_bytes
        self._builder = ChunkBuilder()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._start_ns: int | None = None
        self._end_ns = 0

    def start(self, profile: str, library: str) -> None:
        self._out.write(MAGIC)
        self._write(Header(profile=profile, library=library))

    # -- records outside chunks --------------------------------------------------------------

    def _write(self, record) -> int:
        rb = RecordBuilder()
        record.write(rb)
        offset = self._out.tell()
        self._out.write(rb.end())
        return offset

    def declare_schema(self, schema: Schema) -> None:
        """List a schema in the summary (its record is elsewhere in the data section)."""
        self._schemas[schema.id] = schema

    def declare_channel(self, channel: Channel) -> None:
        self._channels[channel.id] = channel

    def add_schema(self, schema: Schema, raw: bytes | None = None) -> None:
        self.declare_schema(schema)
        self._out.write(raw) if raw is not None else self._write(schema)

    def add_channel(self, channel: Channel, raw: bytes | None = None) -> None:
        self.declare_channel(channel)
        self._out.write(raw) if raw is not None else self._write(channel)

    def add_metadata(self, name: str, values: dict[str, str], raw: bytes | None = None) -> None:
        offset = self._out.tell()
        if raw is None:
            rb = RecordBuilder()
            Metadata(name=name, metadata=values).write(rb)
            raw = rb.end()
        self._out.write(raw)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(raw), name=name))

    def add_attachment(self, att: Attachment, raw: bytes | None = None) -> None:
        offset = self._out.tell()
        if raw is None:
            rb = RecordBuilder()
            att.write(rb)
            raw = rb.end()
        self._out.write(raw)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset, length=len(raw), log_time=att.log_time, create_time=att.create_time,
                data_size=len(att.data), name=att.name, media_type=att.media_type,
            )
        )

    # -- messages ------------------------------------------------------------------------------

    def add_message(self, message: Message) -> None:
        b = self._builder
        if b.num_messages and (b.count > self._chunk_size or message.log_time - b.message_start_time > DERIVED_CHUNK_SPAN_NS):
            self.close_chunk()
        b.add_message(message)
        self._counted(message.channel_id, 1, message.log_time, message.log_time)

    def copy_chunk(self, chunk_and_indexes: bytes, old: ChunkIndex) -> None:
        """Write an input chunk and its message index records verbatim, re-indexed at the new offset."""
        new_start = self._out.tell()
        self._out.write(chunk_and_indexes)
        shift = new_start - old.chunk_start_offset
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=old.message_start_time,
                message_end_time=old.message_end_time,
                chunk_start_offset=new_start,
                chunk_length=old.chunk_length,
                message_index_offsets={cid: off + shift for cid, off in old.message_index_offsets.items()},
                message_index_length=old.message_index_length,
                compression=old.compression,
                compressed_size=old.compressed_size,
                uncompressed_size=old.uncompressed_size,
            )
        )
        for cid, n in _message_index_counts(memoryview(chunk_and_indexes)[old.chunk_length :]).items():
            self._counted(cid, n, old.message_start_time, old.message_end_time)

    def close_chunk(self) -> None:
        b = self._builder
        if b.num_messages == 0:
            return
        data = b.end()
        compressed = zstandard.compress(data)
        chunk = Chunk(
            compression="zstd", data=compressed, message_start_time=b.message_start_time,
            message_end_time=b.message_end_time, uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data),
        )
        start = self._write(chunk)
        chunk_length = self._out.tell() - start
        index_offsets, rb = {}, RecordBuilder()
        index_start = self._out.tell()
        for cid, index in b.message_indices.items():
            index_offsets[cid] = index_start + rb.count
            index.write(rb)
        index_bytes = rb.end()
        self._out.write(index_bytes)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                chunk_start_offset=start, chunk_length=chunk_length, message_index_offsets=index_offsets,
                message_index_length=len(index_bytes), compression="zstd", compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        b.reset()

    def _counted(self, channel_id: int, n: int, start_ns: int, end_ns: int) -> None:
        self._counts[channel_id] += n
        self._start_ns = start_ns if self._start_ns is None else min(self._start_ns, start_ns)
        self._end_ns = max(self._end_ns, end_ns)

    # -- the end -------------------------------------------------------------------------------

    def finish(self) -> None:
        self.close_chunk()
        self._write(DataEnd(data_section_crc=0))
        summary_start = self._out.tell()
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Iterable) -> None:
            begin = rb.count
            for rec in records:
                rec.write(rb)
            if rb.count > begin:  # no empty groups (pymcap-cli doctor flags them)
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin, group_length=rb.count - begin))

        stats = Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes), metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes), message_start_time=self._start_ns or 0, message_end_time=self._end_ns,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for off in offsets:
            off.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._out.write(summary)
        self._write(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc))
        self._out.write(MAGIC)


# -- reading the input ---------------------------------------------------------------------------


def _message_index_counts(buf: memoryview) -> dict[int, int]:
    """channel id -> message count, from consecutive MessageIndex records."""
    counts: dict[int, int] = {}
    pos = 0
    while pos + 15 <= len(buf):
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        if opcode != Opcode.MESSAGE_INDEX:
            break
        cid, array_len = struct.unpack_from("<HI", buf, pos + 9)
        counts[cid] = counts.get(cid, 0) + array_len // 16
        pos += 9 + length
    return counts


def _chunk_messages(raw: memoryview, channel_ids: set[int]) -> list[tuple[int, bytes]]:
    """(log_time, data) of the messages of `channel_ids` in one Chunk record (opcode and length included).

    A struct walk over the decompressed records: several times faster than building a Python
    record object per message (mcap's breakup_chunk)."""
    pos = 9
    _start, _end, size, crc = struct.unpack_from("<QQQI", raw, pos)
    pos += 28
    (name_len,) = struct.unpack_from("<I", raw, pos)
    compression = bytes(raw[pos + 4 : pos + 4 + name_len]).decode()
    pos += 4 + name_len
    (records_len,) = struct.unpack_from("<Q", raw, pos)
    data = raw[pos + 8 : pos + 8 + records_len]
    if compression == "zstd":
        buf = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        buf = lz4.frame.decompress(bytes(data))
    elif compression == "":
        buf = bytes(data)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(buf) != size or (crc and zlib.crc32(buf) != crc):
        raise ValueError("chunk CRC or size mismatch")
    out, pos, end = [], 0, len(buf)
    unpack = struct.unpack_from
    while pos + 9 <= end:
        opcode, length = unpack("<BQ", buf, pos)
        if opcode == Opcode.MESSAGE:
            channel_id, _seq, log_time = unpack("<HIQ", buf, pos + 9)
            if channel_id in channel_ids:
                out.append((log_time, buf[pos + 31 : pos + 9 + length]))
        pos += 9 + length
    return out


def _in_time_order(messages: list[tuple[int, bytes]]) -> tuple[list[bytes], int, int]:
    """(data in log-time order, first and last log time); ties keep file order (as the session reader)."""
    if not messages:
        return [], 0, 0
    if any(b[0] < a[0] for a, b in zip(messages, messages[1:])):
        messages = sorted(messages, key=lambda m: m[0])
    return [data for _t, data in messages], messages[0][0], messages[-1][0]


class FramesOutOfOrder(Exception):
    """File order is not log-time order for the frames: the one-pass mode cannot be used."""


def _iter_records(f: BinaryIO, size: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, offset, body length) of each complete top-level record of the data section."""
    pos = len(MAGIC)
    while pos + 9 <= size:
        f.seek(pos)
        opcode, length = struct.unpack("<BQ", f.read(9))
        if pos + 9 + length > size:
            return
        yield opcode, pos, length
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            return
        pos += 9 + length


def _parse(cls, body: bytes):
    return cls.read(ReadDataStream(io.BytesIO(body)))


def _read_summary(f: BinaryIO):
    try:
        f.seek(0)
        return make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - no usable summary: every chunk is opened instead
        return None


class FrameSink(Protocol):
    """Takes the input's encoded TactileFrame messages in log-time order, returns derived messages."""

    def feed(self, datas: list[bytes]) -> Iterable[DerivedMessage]: ...

    def close(self) -> Iterable[DerivedMessage]: ...


class Rewriter:
    """One rewrite of `src` into `out`, derived messages merged in by log time.

    The derived messages come either from an iterator (`derived`, pulled as the copy passes their
    log time) or from a `FrameSink` fed the frames of each chunk as the copy passes it: one read
    of the file for both, possible when the frame chunks do not overlap in time (so file order is
    log-time order, as the session reader would yield them) -- see `frames_in_file_order`.
    """

    def __init__(self, src: Path, out: BinaryIO, derived: Iterator[DerivedMessage] | None = None) -> None:
        self.src = Path(src)
        self.stats = RewriteStats()
        self._f = open(self.src, "rb")  # noqa: SIM115 - closed in run()
        self._size = self.src.stat().st_size
        self._out = McapOutput(out)
        self._derived: Iterator[DerivedMessage] = derived if derived is not None else iter(())
        self._sink: FrameSink | None = None
        self._pending: DerivedMessage | None = None
        self._derived_done = False
        summary = _read_summary(self._f)
        self._frame_ids: set[int] = set()
        self._last_frame_ns = -1
        self.frames_in_file_order = summary is None  # a scan reads in file order anyway
        self._chunk_index = {ci.chunk_start_offset: ci for ci in summary.chunk_indexes} if summary else {}
        self._dropped: set[int] = set()  # channel ids of old annotated topics
        self._dropped_schemas: set[int] = set()  # schemas only those channels used
        self._known_schemas: dict[int, Schema] = {}  # kept input schemas
        self._written: set[tuple[str, int]] = set()  # ("schema"|"channel", id) written top-level here
        if summary:
            self._declare_input(summary)
            self._frame_ids = {c.id for c in summary.channels.values() if c.topic == wk.TOPIC_FRAME}
            frame_chunks = sorted((c for c in summary.chunk_indexes if self._frame_ids & set(c.message_index_offsets)),
                                  key=lambda c: c.chunk_start_offset)
            # chunk time ranges may overlap for other reasons (a label written late); the frames'
            # own order is checked as they pass (FramesOutOfOrder)
            self.frames_in_file_order = bool(frame_chunks)
        else:
            self._next_channel = self._next_schema = _FALLBACK_ID_BASE
        self._derived_channels: dict[str, int] = {}
        self._derived_schemas: dict[str, int] = {}
        self._sequence: dict[str, int] = defaultdict(int)
        self._time_done_ns = -1  # derived messages up to this log time may be written

    def _declare_input(self, summary) -> None:
        """The input's kept schemas and channels go into the output summary whatever chunk holds them."""
        channels = summary.channels.values()
        self._dropped = {c.id for c in channels if c.topic in wk.ANNOTATED_TOPICS}
        kept = {c.schema_id for c in channels if c.id not in self._dropped}
        self._dropped_schemas = {c.schema_id for c in channels if c.id in self._dropped} - kept
        for schema in summary.schemas.values():
            if schema.id not in self._dropped_schemas:
                self._known_schemas[schema.id] = schema
                self._out.declare_schema(schema)
        for channel in channels:
            if channel.id not in self._dropped:
                self._out.declare_channel(channel)
        self._next_channel = max([c.id for c in channels] + [0]) + 1
        self._next_schema = max(list(summary.schemas) + [0]) + 1

    # -- driving ---------------------------------------------------------------------------------

    @property
    def one_pass(self) -> bool:
        return self._sink is not None

    def set_derived(self, derived: Iterator[DerivedMessage]) -> None:
        self._derived = derived

    def attach_frames(self, sink: FrameSink) -> None:
        if not self.frames_in_file_order:
            raise ValueError("frame chunks overlap in time: use a derived-message iterator")
        self._sink = sink

    def run(self, finish: Callable[[McapOutput], None]) -> RewriteStats:
        """Copy everything, merge the derived stream, then `finish(out)` adds metadata/attachments."""
        try:
            self._copy_data_section()
            if self._sink is not None:
                self._write_all(self._sink.close())
            self._drain(None)
            finish(self._out)
            self._out.finish()
        finally:
            self._f.close()
        return self.stats

    def _copy_data_section(self) -> None:
        f, profile_written, reached_end = self._f, False, False
        for opcode, offset, length in _iter_records(f, self._size):
            if opcode == Opcode.HEADER:
                header = _parse(Header, self._body(offset, length))
                self._out.start(header.profile, f"etouch-tools {__version__} classify")
                profile_written = True
                continue
            if not profile_written:
                self._out.start("ros2", f"etouch-tools {__version__} classify")
                profile_written = True
            if opcode == Opcode.DATA_END or opcode == Opcode.FOOTER:
                reached_end = True
                break
            self._copy_record(opcode, offset, length)
        if not profile_written:
            self._out.start("ros2", f"etouch-tools {__version__} classify")
        if not reached_end:
            self.stats.truncated = True
            self.stats.stopped_at_byte = self._last_end

    _last_end = len(MAGIC)

    def _body(self, offset: int, length: int) -> bytes:
        self._f.seek(offset + 9)
        return self._f.read(length)

    def _raw(self, offset: int, length: int) -> bytes:
        self._f.seek(offset)
        return self._f.read(9 + length)

    def _copy_record(self, opcode: int, offset: int, length: int) -> None:
        self._last_end = offset + 9 + length
        if opcode == Opcode.CHUNK:
            self._copy_chunk(offset, length)
        elif opcode == Opcode.SCHEMA:
            raw = self._raw(offset, length)
            self._keep_schema(_parse(Schema, raw[9:]), raw)
        elif opcode == Opcode.CHANNEL:
            raw = self._raw(offset, length)
            self._keep_channel(_parse(Channel, raw[9:]), raw)
        elif opcode == Opcode.MESSAGE:
            msg = Message.read(ReadDataStream(io.BytesIO(self._body(offset, length))), length)
            self._keep_message(msg)
            if self._sink is not None and msg.channel_id in self._frame_ids:
                self._write_all(self._sink.feed(self._ordered([(msg.log_time, msg.data)])))
            self._drain(msg.log_time)
        elif opcode == Opcode.METADATA:
            raw = self._raw(offset, length)
            meta = _parse(Metadata, raw[9:])
            if meta.name != wk.METADATA_PROVENANCE:  # describes the annotations being replaced
                self._out.add_metadata(meta.name, meta.metadata, raw)
        elif opcode == Opcode.ATTACHMENT:
            raw = self._raw(offset, length)
            att = _parse(Attachment, raw[9:])
            if att.name != MODEL_CARD_ATTACHMENT:
                self._out.add_attachment(att, raw)
        # message indexes are copied with their chunk or rebuilt; other records are summary-only

    # -- chunks ----------------------------------------------------------------------------------

    def _copy_chunk(self, offset: int, length: int) -> None:
        index = self._chunk_index.get(offset)
        channels = set(index.message_index_offsets) if index else set()
        if index and channels and index.chunk_length == 9 + length:
            if channels <= self._dropped:
                self._f.seek(offset + index.chunk_length)
                counts = _message_index_counts(memoryview(self._f.read(index.message_index_length)))
                self.stats.chunks_dropped += 1
                self.stats.messages_dropped += sum(counts.values())
                return
            if not channels & self._dropped:
                self._f.seek(offset)
                raw = self._f.read(index.chunk_length + index.message_index_length)
                self._out.copy_chunk(raw, index)
                self.stats.chunks_copied += 1
                if self._sink is not None and channels & self._frame_ids:
                    self._write_all(self._sink.feed(self._frames_of(raw, offset)))
                self._drain(index.message_end_time)
                return
        self._rebuild_chunk(self._body(offset, length))

    def _rebuild_chunk(self, body: bytes) -> None:
        try:
            chunk = _parse(Chunk, body)
            records = breakup_chunk(chunk, validate_crc=True)
        except Exception:  # noqa: BLE001 - a damaged chunk is lost, the rest goes on
            self.stats.chunks_damaged += 1
            return
        self.stats.chunks_rebuilt += 1
        frames: list[tuple[int, bytes]] = []
        for rec in records:
            if isinstance(rec, Schema):
                self._keep_schema(rec, None)
            elif isinstance(rec, Channel):
                self._keep_channel(rec, None)
            elif isinstance(rec, Message):
                self._keep_message(rec)
                if rec.channel_id in self._frame_ids:
                    frames.append((rec.log_time, rec.data))
        if self._sink is not None and frames:
            self._write_all(self._sink.feed(self._ordered(frames)))
        self._drain(chunk.message_end_time)

    def _frames_of(self, raw: bytes, offset: int) -> list[bytes]:
        """The frame messages of a verbatim chunk record, decompressed and CRC-checked here."""
        try:
            frames = _chunk_messages(memoryview(raw), self._frame_ids)
        except Exception as exc:  # noqa: BLE001 - zstd, lz4, struct: all mean a damaged chunk
            raise CorruptRecordingError(
                f"{self.src}: damaged chunk at byte {offset} ({type(exc).__name__}: {exc}); try `etouch-tools recover`"
            ) from None
        return self._ordered(frames)

    def _ordered(self, frames: list[tuple[int, bytes]]) -> list[bytes]:
        """One chunk's frames in log-time order, which must continue the previous chunks' order."""
        datas, first_ns, last_ns = _in_time_order(frames)
        if datas:
            if first_ns < self._last_frame_ns:
                raise FramesOutOfOrder(f"{self.src}: frames at {first_ns} ns come after {self._last_frame_ns} ns in file order")
            self._last_frame_ns = last_ns
        return datas

    def _keep_schema(self, schema: Schema, raw: bytes | None) -> None:
        if schema.id in self._dropped_schemas or ("schema", schema.id) in self._written:
            return
        if schema.id in self._derived_schemas.values() and schema.id not in self._known_schemas:
            raise SchemaMismatchError(f"{self.src}: schema id {schema.id} collides with a derived schema")
        self._written.add(("schema", schema.id))
        self._known_schemas.setdefault(schema.id, schema)
        self._out.add_schema(schema, raw)

    def _keep_channel(self, channel: Channel, raw: bytes | None) -> None:
        if channel.topic in wk.ANNOTATED_TOPICS:
            self._dropped.add(channel.id)
            return
        if channel.topic == wk.TOPIC_FRAME:
            self._frame_ids.add(channel.id)
        if ("channel", channel.id) in self._written:
            return
        if channel.id in self._derived_channels.values():
            raise SchemaMismatchError(f"{self.src}: channel id {channel.id} collides with a derived channel")
        self._written.add(("channel", channel.id))
        self._out.add_channel(channel, raw)

    def _keep_message(self, msg: Message) -> None:
        if msg.channel_id in self._dropped:
            self.stats.messages_dropped += 1
        else:
            self._out.add_message(msg)

    # -- derived stream --------------------------------------------------------------------------

    def _drain(self, up_to_ns: int | None) -> None:
        """Write derived messages with log time <= up_to_ns (all when None)."""
        if up_to_ns is not None:
            self._time_done_ns = max(self._time_done_ns, up_to_ns)
        while not self._derived_done:
            if self._pending is None:
                self._pending = next(self._derived, None)
                if self._pending is None:
                    self._derived_done = True
                    return
            msg = self._pending
            if up_to_ns is not None and msg.log_time_ns > self._time_done_ns:
                return
            self._pending = None
            self._write_derived(msg)

    def _write_all(self, messages: Iterable[DerivedMessage]) -> None:
        for msg in messages:
            self._write_derived(msg)

    def _write_derived(self, msg: DerivedMessage) -> None:
        cid = self._derived_channels.get(msg.topic) or self._register(msg.topic)
        seq = self._sequence[msg.topic]
        self._sequence[msg.topic] = seq + 1
        self._out.add_message(Message(channel_id=cid, log_time=msg.log_time_ns, publish_time=msg.log_time_ns, sequence=seq, data=msg.data))
        self.stats.derived_counts[msg.topic] = self.stats.derived_counts.get(msg.topic, 0) + 1

    def _register(self, topic: str) -> int:
        msgtype = wk.TOPIC_TYPES[topic]
        sid = self._derived_schemas.get(msgtype)
        if sid is None:
            data = codec.msgdef(msgtype).encode()
            sid = next((i for i, sc in self._known_schemas.items() if sc.name == msgtype and bytes(sc.data) == data), None)
            if sid is None:
                sid, self._next_schema = self._next_schema, self._next_schema + 1
                self._out.add_schema(Schema(id=sid, name=msgtype, encoding=SchemaEncoding.ROS2, data=data))
            self._derived_schemas[msgtype] = sid
        cid, self._next_channel = self._next_channel, self._next_channel + 1
        self._out.add_channel(
            Channel(id=cid, topic=topic, message_encoding=MessageEncoding.CDR, schema_id=sid, metadata={"derived_by": "etouch-tools classify"})
        )
        self._derived_channels[topic] = cid
        return cid

