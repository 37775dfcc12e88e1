"""Rewrite a session file record by record: every input record kept, old annotations out, new ones in.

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
from etouch_tools.session.mcap_io import ChunkRef, McapDamage, Op, OverLimit
from etouch_tools.session.mcap_out import DERIVED_ZSTD_LEVEL, IndexedWriter
from etouch_tools.session.model import FrameBlock
from etouch_tools.session.reader import SessionReader

MODEL_CARD_ATTACHMENT = "model.json"
OLD_MODEL_CARD_ATTACHMENTS = frozenset({MODEL_CARD_ATTACHMENT, "model_card.json"})  # replaced on re-classify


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


class FrameSink(Protocol):
    """Takes the input's frames in log-time order, returns derived messages (a classifier stream)."""

    def push(self, block: FrameBlock) -> Iterable[DerivedMessage]: ...

    def finish(self) -> Iterable[DerivedMessage]: ...


class Rewriter:
    """One rewrite of the file `reader` has open into `out`, derived messages merged in by log time.

    With a `sink` and frames whose chunks do not overlap in time (decided up front from the
    index, `reader.frame_chunks_in_time_order()`), the sink is fed each chunk's frames as the
    copy passes it: one read of the file. Otherwise the derived messages come from an iterator
    (`derived`), pulled as the copy passes their log time.
    """

    def __init__(self, reader: SessionReader, out: BinaryIO, *, sink: FrameSink | None = None,
                 derived: Iterator[DerivedMessage] | None = None, frames_per_push: int = 1) -> None:
        self.reader, self.mcap = reader, reader.mcap
        self.stats = RewriteStats(truncated=reader.truncated, stopped_at_byte=self.mcap.stopped_at)
        self._out = IndexedWriter(out, zstd_level=DERIVED_ZSTD_LEVEL)
        frame_chunks = reader.frame_chunks_in_time_order() if sink is not None else None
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
        self._dropped = {c.id for c in channels if wk.LEGACY_TOPICS.get(c.topic, c.topic) in wk.ANNOTATED_TOPICS}
        self._next_channel = max([c.id for c in channels] + [0]) + 1
        self._next_schema = max(list(self.mcap.schemas) + [0]) + 1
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
        self._out.start(header.profile if header else "ros2", f"etouch-tools {__version__} classify")
        self._write_definitions()
        for opcode, pos, length in self.mcap.order:
            self._copy_record(opcode, pos, length)
        if self._sink is not None:
            self._push_held()
            self._write_all(self._sink.finish())
        self._drain(None)
        finish(self._out)
        self._out.finish()
        return self.stats

    def _write_definitions(self) -> None:
        """Every kept schema and channel at the top, whichever chunk or summary defined it."""
        f = self.mcap
        kept = [c for c in f.channels.values() if c.id not in self._dropped]
        for sid in sorted({c.schema_id for c in kept} - {0}):
            if sid in f.schemas:
                self._out.add_schema(f.schemas[sid])
        for channel in sorted(kept, key=lambda c: c.id):
            if channel.schema_id == 0 or channel.schema_id in f.schemas:
                self._out.add_channel(channel)

    def _copy_record(self, opcode: int, pos: int, length: int) -> None:
        f = self.mcap
        if opcode == Op.CHUNK:
            self._copy_chunk(f.chunk_at(pos))
        elif opcode == Op.MESSAGE:
            msg = f.message_at(pos, length)
            if msg.channel_id in self._dropped:
                self.stats.messages_dropped += 1
            elif msg.channel_id in f.channels:
                self._out.add_message(_message(msg))
            self._drain(msg.log_time)
        elif opcode == Op.METADATA:
            meta = f.metadata_at(pos)
            if meta.name != wk.METADATA_PROVENANCE:  # describes the annotations being replaced
                self._out.add_metadata(meta.name, meta.metadata, f.raw(pos, pos + 9 + length))
        elif opcode == Op.ATTACHMENT:
            att = f.attachment(pos, length)
            if att.name not in OLD_MODEL_CARD_ATTACHMENTS:
                self._out.add_attachment(att, f.raw(pos, pos + 9 + length))
        # schemas and channels went to the top; indexes and statistics are rebuilt

    # -- chunks ----------------------------------------------------------------------------------

    def _copy_chunk(self, ref: ChunkRef) -> None:
        channels = set(ref.index)
        if channels and channels <= self._dropped:
            self.stats.chunks_dropped += 1
            self.stats.messages_dropped += sum(len(o) for cid in ref.index if (o := self.mcap.index_offsets(ref, cid)) is not None)
            return
        frames_here = ref.offset in self._frame_entries
        verbatim = bool(channels) and not channels & self._dropped
        raw = self.mcap.raw(ref.offset, ref.index_end if verbatim else ref.end)
        data = None
        if frames_here or not verbatim:
            try:
                data = self.mcap.chunk_records(ref, raw)
            except McapDamage as exc:
                if self.reader.indexed and not isinstance(exc, OverLimit):  # over a limit: skipped and counted
                    raise CorruptRecordingError(f"{self.reader.path}: {exc}; try `etouch-tools recover`") from None
                self.stats.chunks_damaged += 1
                return
        if verbatim:
            self._out.copy_chunk(raw, _chunk_index(ref))
            self.stats.chunks_copied += 1
        else:
            self._rebuild(ref, data)
        if frames_here and self._sink is not None:
            block = self.reader.chunk_frames(data, self._frame_entries[ref.offset], ref)
            self._held += [block] if len(block) else []  # a chunk whose lying index hid no frame at all
            self._held_frames += len(block)
            if self._held_frames >= self._frames_per_push:
                self._push_held()
        self._drain(ref.end_ns)

    def _push_held(self) -> None:
        if self._held:
            block = self._held[0] if len(self._held) == 1 else FrameBlock.concat(self._held)
            self._held, self._held_frames = [], 0
            self._write_all(self._sink.push(block))

    def _rebuild(self, ref: ChunkRef, data: bytes) -> None:
        self.stats.chunks_rebuilt += 1
        for m in self.mcap.chunk_messages(ref, data, None):
            if m.channel_id in self._dropped:
                self.stats.messages_dropped += 1
            elif m.channel_id in self.mcap.channels:
                self._out.add_message(_message(m))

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
        self._out.add_channel(
            Channel(id=cid, topic=topic, message_encoding=MessageEncoding.CDR, schema_id=sid, metadata={"derived_by": "etouch-tools classify"})
        )
        self._derived_channels[topic] = cid
        return cid

    def _used_schemas(self) -> set[int]:
        """Input schemas written to the output (those of kept channels)."""
        return {c.schema_id for c in self.mcap.channels.values() if c.id not in self._dropped}


def _message(m) -> Message:
    return Message(channel_id=m.channel_id, sequence=m.sequence, log_time=m.log_time, publish_time=m.publish_time, data=bytes(m.data))


def _chunk_index(ref: ChunkRef) -> ChunkIndex:
    return ChunkIndex(
        message_start_time=ref.start_ns, message_end_time=ref.end_ns, chunk_start_offset=ref.offset,
        chunk_length=ref.length, message_index_offsets={cid: off for cid, (off, _l) in ref.index.items()},
        message_index_length=ref.index_end - ref.end, compression=ref.compression,
        compressed_size=ref.data_len, uncompressed_size=ref.uncompressed_size,
    )


__all__ = ["DerivedMessage", "FrameSink", "MODEL_CARD_ATTACHMENT", "RewriteStats", "Rewriter"]
