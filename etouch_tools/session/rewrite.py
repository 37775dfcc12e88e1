"""Rewrite an MCAP file record by record: every input record kept, the replaced ones out, new ones in.

The one rewriter of the package: `classify` (annotations out, new ones in), `label` (the truth
channel replaced) and `recover` (`salvage`: every chunk opened and checked, the damaged skipped)
all copy a file through it; what each leaves out is its `RewriteRules`.

Why a record-level copy and not an append or a decode-and-rewrite (research/mcap.md section 5):
- the input is never opened for writing, so it stays byte-identical;
- chunks of the input are copied verbatim (compressed bytes and their message indexes), which
  costs little more than reading the file;
- the derived messages go into their own chunks, interleaved in file order right after the input
  chunks they describe, with full message indexes, so indexed readers and file-order stream
  readers both see a normal file; re-classifying drops those chunks whole;
- a chunk that mixes old annotated channels with others, a chunk without message indexes, and
  the unindexed tail of a truncated file are opened and their kept messages re-chunked, so the
  output always has a complete, valid index.

All MCAP parsing is the session reader's (`session.mcap_io`), all writing `session.mcap_out`:
the file is walked once, by the reader that also decides the frame order.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import BinaryIO, Protocol

from mcap.records import Channel, ChunkIndex, Message, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.errors import CorruptRecordingError
from etouch_tools.session import codec
from etouch_tools.session.mcap_io import ChunkRef, McapDamage, McapFile, Msg, Op, OverLimit
from etouch_tools.session.mcap_out import DERIVED_ZSTD_LEVEL, IndexedWriter
from etouch_tools.session.model import FrameBlock
from etouch_tools.session.reader import SessionReader


@dataclass(frozen=True)
class RewriteRules:
    """What one kind of rewrite replaces, and the tool it names in the output."""

    tool: str  # the header's library is "etouch-tools VERSION TOOL"; new channels say `derived_by` it
    drop_topics: frozenset[str] = frozenset()  # channels left out, with all their messages
    drop_metadata: frozenset[str] = frozenset()  # metadata records (by name) left out
    drop_attachments: frozenset[str] = frozenset()  # attachments (by name) left out
    salvage: bool = False  # recover: every chunk opened, checked and re-chunked; damage skipped and counted
    profile: str = "ros2"  # the header's profile when the input has no header
    zstd_level: int = DERIVED_ZSTD_LEVEL  # of the chunks written anew (derived messages); frames re-chunked: mcap_out.SESSION_ZSTD_LEVEL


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
    orphan_messages: int = 0  # on channels whose definition (or its schema) was lost
    metadata_copied: int = 0
    attachments_copied: int = 0
    problems: list[str] = field(default_factory=list)  # damaged chunks skipped, one note each
    truncated: bool = False
    stopped_at_byte: int | None = None
    derived_counts: dict[str, int] = field(default_factory=dict)


class FrameSink(Protocol):
    """Takes the input's frames in log-time order, returns derived messages (a classifier stream)."""

    def push(self, block: FrameBlock) -> Iterable[DerivedMessage]: ...

    def finish(self) -> Iterable[DerivedMessage]: ...


class Rewriter:
    """One rewrite of the file `source` has open into `out`, derived messages merged in by log time.

    `source` is a SessionReader, or a bare McapFile (recover: any MCAP). With a `sink` and frames
    whose chunks do not overlap in time (decided up front from the index,
    `reader.frame_chunks_in_time_order()`), the sink is fed each chunk's frames as the copy passes
    it: one read of the file. Otherwise the derived messages come from an iterator (`derived`),
    pulled as the copy passes their log time.
    """

    def __init__(self, source: SessionReader | McapFile, out: BinaryIO, *, rules: RewriteRules,
                 sink: FrameSink | None = None, derived: Iterator[DerivedMessage] | None = None,
                 frames_per_push: int = 1) -> None:
        reader = source if isinstance(source, SessionReader) else None
        self.reader: SessionReader | None = reader
        self.mcap: McapFile = source.mcap if isinstance(source, SessionReader) else source
        self.rules = rules
        # trusted: a whole file whose summary reads; damage in it is an error (salvage: never)
        self._trusted = not rules.salvage and self.mcap.complete and self.mcap.summary
        self.stats = RewriteStats(truncated=not self.mcap.complete, stopped_at_byte=self.mcap.stopped_at)
        self._out = IndexedWriter(out, zstd_level=rules.zstd_level)
        frame_chunks = reader.frame_chunks_in_time_order() if sink is not None and reader is not None else None
        self._sink = sink if frame_chunks is not None else None
        self._frame_entries = {ref.offset: entries for ref, entries in frame_chunks or ()}
        # frames go to the sink `frames_per_push` at a time; one chunk (~300 frames) measured fastest:
        # bigger blocks fall out of the CPU cache in the preprocessing
        self._held: list[FrameBlock] = []
        self._held_frames, self._frames_per_push = 0, frames_per_push
        self._derived: Iterator[DerivedMessage] = derived if derived is not None else iter(())
        self._pending: DerivedMessage | None = None
        self._derived_done = False
        channels = self.mcap.channels.values()
        self._dropped = {c.id for c in channels if c.topic in rules.drop_topics}
        schemas = self.mcap.schemas
        self._kept = {c.id for c in channels if c.id not in self._dropped and (c.schema_id == 0 or c.schema_id in schemas)}
        self._next_channel: int = max([c.id for c in channels] + [0]) + 1
        self._next_schema: int = max(list(self.mcap.schemas) + [0]) + 1
        self._derived_channels: dict[str, int] = {}
        self._derived_schemas: dict[str, int] = {}
        self._sequence: dict[str, int] = defaultdict(int)
        self._time_done_ns = -1  # derived messages up to this log time may be written

    @property
    def one_pass(self) -> bool:
        return self._sink is not None

    def run(self, finish: Callable[[IndexedWriter], None]) -> RewriteStats:
        """Copy everything, merge the derived stream, then `finish(out)` adds metadata/attachments."""
        header = self.mcap.header
        self._out.start(header.profile if header else self.rules.profile, f"etouch-tools {__version__} {self.rules.tool}")
        self._write_definitions()
        for opcode, pos, length in self.mcap.order:
            self._copy_record(opcode, pos, length)
        if self._sink is not None:
            self._push_held(self._sink)
            self._write_all(self._sink.finish())
        self._drain(None)
        finish(self._out)
        self._out.finish()
        return self.stats

    def kept_counts(self) -> dict[int, int]:
        """Input channel id -> messages written, after `run`."""
        return {cid: n for cid, n in self._out.message_counts().items() if cid in self._kept}

    def _write_definitions(self) -> None:
        """Every kept schema and channel at the top, whichever chunk or summary defined it."""
        f = self.mcap
        kept = [f.channels[cid] for cid in sorted(self._kept)]
        for sid in sorted({c.schema_id for c in kept} - {0}):
            self._out.add_schema(f.schemas[sid])
        for channel in kept:
            self._out.add_channel(channel)

    def _copy_record(self, opcode: int, pos: int, length: int) -> None:
        f = self.mcap
        if opcode == Op.CHUNK:
            self._copy_chunk(f.chunk_at(pos))
        elif opcode == Op.MESSAGE:
            msg = f.message_at(pos, length)
            self._add_message(msg)
            self._drain(msg.log_time)
        elif opcode == Op.METADATA:
            meta = f.metadata_at(pos)
            if meta.name not in self.rules.drop_metadata:  # e.g. classify's provenance: it describes what is replaced
                self._out.add_metadata(meta.name, meta.metadata, f.raw(pos, pos + 9 + length))
                self.stats.metadata_copied += 1
        elif opcode == Op.ATTACHMENT:
            att = f.attachment(pos, length)
            if att.name not in self.rules.drop_attachments:
                self._out.add_attachment(att, f.raw(pos, pos + 9 + length))
                self.stats.attachments_copied += 1
        # schemas and channels went to the top; indexes and statistics are rebuilt

    # -- chunks ----------------------------------------------------------------------------------

    def _copy_chunk(self, ref: ChunkRef) -> None:
        channels = set(ref.index)
        if channels and channels <= self._dropped:
            self.stats.chunks_dropped += 1
            self.stats.messages_dropped += sum(len(o) for cid in ref.index if (o := self.mcap.index_offsets(ref, cid)) is not None)
            return
        frames_here = ref.offset in self._frame_entries
        verbatim = bool(channels) and not channels & self._dropped and channels <= self._kept and not self.rules.salvage
        raw = self.mcap.raw(ref.offset, ref.index_end if verbatim else ref.end)
        data: bytes | bytearray | None = None
        messages: list[Msg] = []  # verbatim: none opened
        if frames_here or not verbatim:
            try:
                data = self.mcap.chunk_records(ref, raw)
                if not verbatim:
                    messages = self.mcap.chunk_messages(ref, data, None)
            except (McapDamage, ValueError) as exc:
                if self._trusted and not isinstance(exc, OverLimit):  # over a limit: skipped and counted
                    raise CorruptRecordingError(f"{self.mcap.path}: {exc}; try `etouch-tools recover`") from None
                self.stats.chunks_damaged += 1
                self.stats.problems.append(f"chunk {ref.start_ns}-{ref.end_ns} ns damaged, skipped ({exc})")
                return
        if verbatim:
            self._out.copy_chunk(raw, _chunk_index(ref))
            self.stats.chunks_copied += 1
        else:
            self._rebuild(messages)
        if frames_here and self._sink is not None:
            assert self.reader is not None and data is not None, "frame chunks come from the reader, and were opened above"
            block = self.reader.chunk_frames(data, self._frame_entries[ref.offset], ref)
            self._held += [block] if len(block) else []  # a chunk whose lying index hid no frame at all
            self._held_frames += len(block)
            if self._held_frames >= self._frames_per_push:
                self._push_held(self._sink)
        self._drain(ref.end_ns)

    def _push_held(self, sink: FrameSink) -> None:
        if self._held:
            block = self._held[0] if len(self._held) == 1 else FrameBlock.concat(self._held)
            self._held, self._held_frames = [], 0
            self._write_all(sink.push(block))

    def _rebuild(self, messages: list[Msg]) -> None:
        self.stats.chunks_rebuilt += 1
        for m in messages:
            self._add_message(m)

    def _add_message(self, m: Msg) -> None:
        if m.channel_id in self._kept:
            self._out.add_message(_message(m))
        elif m.channel_id in self._dropped:
            self.stats.messages_dropped += 1
        else:
            self.stats.orphan_messages += 1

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
            known = self.mcap.schemas.items()
            sid = next((i for i, sc in known if sc.name == msgtype and bytes(sc.data) == data and i in self._used_schemas()), None)
            if sid is None:
                sid, self._next_schema = self._next_schema, self._next_schema + 1
                self._out.add_schema(Schema(id=sid, name=msgtype, encoding=SchemaEncoding.ROS2, data=data))
            self._derived_schemas[msgtype] = sid
        cid, self._next_channel = self._next_channel, self._next_channel + 1
        self._out.add_channel(Channel(id=cid, topic=topic, message_encoding=MessageEncoding.CDR, schema_id=sid,
                                      metadata={"derived_by": f"etouch-tools {self.rules.tool}"}))
        self._derived_channels[topic] = cid
        return cid

    def _used_schemas(self) -> set[int]:
        """Input schemas written to the output (those of kept channels)."""
        return {self.mcap.channels[cid].schema_id for cid in self._kept}


def _message(m: Msg) -> Message:
    return Message(channel_id=m.channel_id, sequence=m.sequence, log_time=m.log_time, publish_time=m.publish_time, data=bytes(m.data))


def _chunk_index(ref: ChunkRef) -> ChunkIndex:
    return ChunkIndex(
        message_start_time=ref.start_ns, message_end_time=ref.end_ns, chunk_start_offset=ref.offset,
        chunk_length=ref.length, message_index_offsets={cid: off for cid, (off, _l) in ref.index.items()},
        message_index_length=ref.index_end - ref.end, compression=ref.compression,
        compressed_size=ref.data_len, uncompressed_size=ref.uncompressed_size,
    )


__all__ = ["DerivedMessage", "FrameSink", "RewriteRules", "RewriteStats", "Rewriter"]
