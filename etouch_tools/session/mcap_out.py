"""The one MCAP writer of the package: `SessionWriter` writes through it, and the rewriter (`classify`,
`label`, `recover`) copies chunks verbatim with it.

Records are serialised with the public `mcap.records` classes; messages and chunks with
`struct` (they are hot). Derived or re-chunked messages go into zstd chunks with full message
indexes; an input chunk can be written as-is with its message indexes, re-indexed at its new
offset. `finish()` writes the summary (schemas, channels, statistics, chunk, attachment and
metadata indexes, summary offsets; no empty groups) and the footer.
"""

from __future__ import annotations

import struct
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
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
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from etouch_tools.session.mcap_records import FRAME, MAGIC, MESSAGE_DATA_AT, MESSAGE_HEAD, Op

CHUNK_SIZE_BYTES = 256 * 1024  # ~1.5 s of canonical frames: small loss on a crash, +1.5 % size vs 1 MiB
# zstd level of the chunks classify writes: its derived messages (spike rasters, estimates) are
# 43 % of their size at level 1 and at level 3 alike, level 1 compresses them ~30 % faster.
# Session frames keep level 3 (SessionWriter): 41 % vs 50 % of their size, for ~12 % more time.
DERIVED_ZSTD_LEVEL = 1
SESSION_ZSTD_LEVEL = 3
DERIVED_CHUNK_SPAN_NS = 5_000_000_000  # close a chunk after 5 s of log time: keeps derived messages near their frames


class _ChunkBuilder:
    """Message records of the open chunk, and their per-channel index entries."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.buf = bytearray()
        self.num_messages = 0
        self.message_start_time = 0
        self.message_end_time = 0
        self.message_indices: dict[int, MessageIndex] = {}

    @property
    def count(self) -> int:
        return len(self.buf)

    def add_message(self, m: Message) -> None:
        if self.num_messages == 0 or m.log_time < self.message_start_time:
            self.message_start_time = m.log_time
        self.message_end_time = max(self.message_end_time, m.log_time) if self.num_messages else m.log_time
        index = self.message_indices.setdefault(m.channel_id, MessageIndex(channel_id=m.channel_id, records=[]))
        index.records.append((m.log_time, len(self.buf)))
        self.buf += FRAME.pack(Op.MESSAGE, MESSAGE_HEAD.size + len(m.data))
        self.buf += MESSAGE_HEAD.pack(m.channel_id, m.sequence, m.log_time, m.publish_time)
        self.buf += m.data
        self.num_messages += 1

    def add_run(self, channel_id: int, records: bytes, times: np.ndarray, record_len: int) -> None:
        """Message records of one channel, `record_len` bytes each, already serialised back to back."""
        lo, hi = int(times.min()), int(times.max())
        self.message_start_time = lo if self.num_messages == 0 else min(self.message_start_time, lo)
        self.message_end_time = hi if self.num_messages == 0 else max(self.message_end_time, hi)
        index = self.message_indices.setdefault(channel_id, MessageIndex(channel_id=channel_id, records=[]))
        start = len(self.buf)
        index.records.extend(zip(times.tolist(), range(start, start + len(times) * record_len, record_len)))
        self.buf += records
        self.num_messages += len(times)

    def end(self) -> bytes:
        return bytes(self.buf)


class IndexedWriter:
    """A small MCAP writer that can also take input chunks verbatim."""

    def __init__(self, stream: BinaryIO, *, chunk_size_bytes: int = CHUNK_SIZE_BYTES,
                 chunk_span_ns: int | None = DERIVED_CHUNK_SPAN_NS, zstd_level: int = SESSION_ZSTD_LEVEL) -> None:
        self._out = stream
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)  # one per writer: the bytes of zstandard.compress
        self._chunk_size = chunk_size_bytes
        self._chunk_span_ns = chunk_span_ns  # None: chunks close on size (and `close_chunk`) only
        self._builder = _ChunkBuilder()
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

    def _write(self, record: Any) -> int:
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

    def write_attachment(self, name: str, data: bytes, *, media_type: str, log_time_ns: int) -> None:
        """A new attachment, created now."""
        self.add_attachment(Attachment(create_time=time.time_ns(), log_time=int(log_time_ns), name=name,
                                       data=data, media_type=media_type))

    # -- messages ------------------------------------------------------------------------------

    def add_message(self, message: Message) -> None:
        b = self._builder
        if b.num_messages and (b.count > self._chunk_size or self._past_span(message.log_time)):
            self.close_chunk()
        b.add_message(message)
        self._counted(message.channel_id, 1, message.log_time, message.log_time)

    def _past_span(self, log_time_ns: int) -> bool:
        return self._chunk_span_ns is not None and log_time_ns - self._builder.message_start_time > self._chunk_span_ns

    def close_if_full(self) -> None:
        """Close the open chunk now if it is past its size (rather than when the next message comes):
        a recorder's full chunk then reaches the OS at once."""
        if self._builder.count > self._chunk_size:
            self.close_chunk()

    def add_equal_messages(self, channel_id: int, datas: np.ndarray, log_time_ns: np.ndarray, *, first_sequence: int,
                           after_run: Callable[[], None] | None = None) -> None:
        """`datas` (n, size) uint8 as n messages of one channel (log time = publish time, sequences
        counting up): the bytes n `add_message` calls write, built with numpy in runs that end where
        those calls would close the chunk. `after_run()` is called after each run."""
        n, size = datas.shape
        record = MESSAGE_DATA_AT + size
        dtype = np.dtype({"names": ["op", "length", "channel", "seq", "log", "pub", "data"],
                          "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8", (np.uint8, size)],
                          "offsets": [0, 1, 9, 11, 15, 23, MESSAGE_DATA_AT], "itemsize": record})
        times = np.asarray(log_time_ns, np.int64)
        start = 0
        while start < n:
            b = self._builder
            if b.num_messages and (b.count > self._chunk_size or self._past_span(int(times[start]))):
                self.close_chunk()
            # add_message closes the chunk before the first message that finds it past its size or span
            stop = min(n, start + max(0, self._chunk_size - b.count) // record + 1)
            stop = self._span_stop(times, start, stop)
            run = np.empty(stop - start, dtype)
            run["op"], run["length"], run["channel"] = Op.MESSAGE, record - FRAME.size, channel_id
            run["seq"] = (np.arange(start, stop, dtype=np.int64) + first_sequence) & 0xFFFFFFFF
            run["log"] = run["pub"] = times[start:stop]
            run["data"] = datas[start:stop]
            b.add_run(channel_id, run.tobytes(), times[start:stop], record)
            self._counted(channel_id, stop - start, int(times[start:stop].min()), int(times[start:stop].max()))
            if after_run is not None:
                after_run()
            start = stop

    def _span_stop(self, times: np.ndarray, start: int, stop: int) -> int:
        """The end of the run that stays within the chunk's time span (as message-by-message adds)."""
        if self._chunk_span_ns is None:
            return stop
        b = self._builder
        t = times[start:stop]
        first = b.message_start_time if b.num_messages else int(t[0])
        lows = np.minimum.accumulate(np.concatenate([[first], t[:-1]]))  # chunk start before each message
        past = np.flatnonzero(t - lows > self._chunk_span_ns)
        past = past[past > 0] if not b.num_messages else past  # the first message of an empty chunk always fits
        return start + int(past[0]) if len(past) else stop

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
        compressed = self._zstd.compress(data)
        chunk = Chunk(
            compression="zstd", data=compressed, message_start_time=b.message_start_time,
            message_end_time=b.message_end_time, uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data),
        )
        start = self._write(chunk)
        chunk_length = self._out.tell() - start
        index_offsets: dict[int, int] = {}
        parts: list[bytes] = []
        index_start = self._out.tell()
        for cid, index in b.message_indices.items():
            index_offsets[cid] = index_start + sum(map(len, parts))
            parts.append(_message_index_record(cid, index.records))
        index_bytes = b"".join(parts)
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

    def message_counts(self) -> dict[int, int]:
        """Channel id -> messages written so far (copied chunks included)."""
        return dict(self._counts)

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

        def group(opcode: int, records: Iterable[Any]) -> None:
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
        group(Op.SCHEMA, self._schemas.values())
        group(Op.CHANNEL, self._channels.values())
        group(Op.STATISTICS, [stats])
        group(Op.CHUNK_INDEX, self._chunk_indexes)
        group(Op.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Op.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for off in offsets:
            off.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Op.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._out.write(summary)
        self._write(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc))
        self._out.write(MAGIC)



def _message_index_record(channel_id: int, entries: list[tuple[int, int]]) -> bytes:
    """A MessageIndex record, the bytes `MessageIndex.write` gives, in one pack instead of two per entry."""
    n = len(entries)
    head = struct.pack("<BQHI", Op.MESSAGE_INDEX, 6 + 16 * n, channel_id, 16 * n)
    return head + (np.array(entries, "<u8").tobytes() if n else b"")


def _message_index_counts(buf: memoryview) -> dict[int, int]:
    """channel id -> message count, from consecutive MessageIndex records."""
    counts: dict[int, int] = {}
    pos = 0
    while pos + 15 <= len(buf):
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        if opcode != Op.MESSAGE_INDEX:
            break
        cid, array_len = struct.unpack_from("<HI", buf, pos + 9)
        counts[cid] = counts.get(cid, 0) + array_len // 16
        pos += 9 + length
    return counts


