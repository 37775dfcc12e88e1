"""Reading session files, whole or truncated, into numpy.

A whole file is read through its index (log-time order, chunk CRCs checked). A file
without a valid summary (a killed recorder, a cut download) is read chunk by chunk in
file order: every complete chunk is yielded, and `truncated` says data may be missing.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.data_stream import ReadDataStream
from mcap.stream_reader import StreamReader, breakup_chunk

from etouch_tools import wellknown as wk
from etouch_tools.errors import CorruptRecordingError, InvalidDataError, SchemaMismatchError
from etouch_tools.session import codec
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class ScanStats:
    """What a file-order scan of a damaged file saw."""

    chunks_read: int = 0
    chunks_damaged: int = 0
    stopped_at_byte: int | None = None
    reason: str = ""


@dataclass
class _ScanContents:
    """What one file-order scan found besides the messages (kept: rescanning costs a full pass)."""

    channels: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic -> (message type, encoding)
    counts: dict[str, int] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)


class SessionReader:
    """Read one session file. Raises CorruptRecordingError for files that are not MCAP."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.scan = ScanStats()
        self._summary_problem = ""  # why a file ending in the magic still has no usable summary
        self._file: BinaryIO = _open_checked(self.path)
        complete = _ends_with_magic(self._file)
        self._summary = self._read_summary() if complete else None
        # A readable footer without a summary section: a whole file that a writer left unindexed.
        # It is scanned like a truncated one, but nothing is missing.
        whole_unindexed = complete and self._summary is None and not self._summary_problem
        self.truncated = self._summary is None and not whole_unindexed
        self._scanned = self._scan_contents() if self._summary is None else None
        self._check_schemas()

    @property
    def data_lost(self) -> bool:
        """Data may be missing: the file is truncated, or a scan of it (so far) met damage."""
        return self.truncated or self.scan.chunks_damaged > 0 or self.scan.stopped_at_byte is not None

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what is in the file ------------------------------------------------------------------

    def channels(self) -> dict[str, tuple[str, int]]:
        """topic -> (message type, message count)."""
        if self._summary is not None:
            counts = self._summary.statistics.channel_message_counts if self._summary.statistics else {}
            return {
                ch.topic: (self._summary.schemas[ch.schema_id].name if ch.schema_id else "", counts.get(cid, 0))
                for cid, ch in self._summary.channels.items()
            }
        return {t: (ty, self._scanned.counts.get(t, 0)) for t, (ty, _) in self._scanned.channels.items()}

    def metadata(self) -> dict[str, dict[str, str]]:
        if self._summary is not None:
            self._file.seek(0)
            return {m.name: dict(m.metadata) for m in make_reader(self._file).iter_metadata()}
        return self._scanned.metadata

    def metadata_json(self, name: str) -> dict[str, Any]:
        """A metadata record with JSON-encoded values decoded back."""
        out: dict[str, Any] = {}
        for key, value in self.metadata().get(name, {}).items():
            try:
                out[key] = json.loads(value)
            except ValueError:
                out[key] = value
        return out

    def attachments(self) -> dict[str, bytes]:
        if self._summary is not None:
            self._file.seek(0)
            return {a.name: a.data for a in make_reader(self._file).iter_attachments()}
        return self._scanned.attachments

    # -- messages -----------------------------------------------------------------------------

    def iter_raw(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Messages of the given topics (all when None), as undecoded bytes."""
        wanted = None if topics is None else set(topics)
        if self._summary is not None:
            yield from self._iter_indexed(wanted)
        else:
            yield from self._iter_scanned(wanted)

    def layout(self) -> SkinLayout:
        for msg in self.iter_raw([wk.TOPIC_LAYOUT]):
            return self._decoded(codec.decode_layout, msg)
        raise SchemaMismatchError(f"{self.path}: no skin layout ({wk.TOPIC_LAYOUT}); not an etouch session file")

    def labels(self, topic: str = wk.TOPIC_LABEL_TRUTH) -> list[TouchLabel]:
        return [self._decoded(codec.decode_label, m) for m in self.iter_raw([topic])]

    def decoded(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log_time_ns, rosbags message) for every message of one topic."""
        for msg in self.iter_raw([topic]):
            yield msg.log_time_ns, self._decoded(lambda raw: codec.decode(msg.msgtype, raw), msg)

    def iter_frame_blocks(self, *, frames_per_block: int = 4096, check_finite: bool = True) -> Iterator[FrameBlock]:
        """Tactile frames in log-time order, in blocks of `frames_per_block` (the last may be shorter)."""
        pending: list[bytes] = []
        for datas in self._frame_data_runs():
            pending.extend(datas)
            while len(pending) >= frames_per_block:
                yield self._frame_block(pending[:frames_per_block], check_finite)
                del pending[:frames_per_block]
        if pending:
            yield self._frame_block(pending, check_finite)

    def _frame_data_runs(self) -> Iterator[list[bytes]]:
        """Encoded frames in log-time order, a run (one chunk, or one message) at a time.

        When the chunks holding frames do not overlap in time (every file this tool writes),
        chunks are read in file order and each is sorted on its own: the same order as the
        index's merge, without its per-message heap.
        """
        chunks = self._frame_chunks_in_time_order()
        if chunks is None:
            for msg in self.iter_raw([wk.TOPIC_FRAME]):
                yield [msg.data]
            return
        frame_channels = {cid for cid, ch in self._summary.channels.items() if ch.topic == wk.TOPIC_FRAME}
        for index in chunks:
            try:
                self._file.seek(index.chunk_start_offset + 1 + 8)
                chunk = Chunk.read(ReadDataStream(self._file))
                records = breakup_chunk(chunk, validate_crc=True)
            except Exception as exc:  # noqa: BLE001 - mcap, zstd and struct errors all mean damage here
                raise CorruptRecordingError(
                    f"{self.path}: damaged chunk at byte {index.chunk_start_offset} ({type(exc).__name__}: {exc}); "
                    "try `etouch-tools recover`"
                ) from None
            msgs = [r for r in records if isinstance(r, Message) and r.channel_id in frame_channels]
            times = [m.log_time for m in msgs]
            if any(b < a for a, b in zip(times, times[1:])):
                msgs.sort(key=lambda m: m.log_time)  # stable: ties keep file order, as the index does
            yield [m.data for m in msgs]

    def _frame_chunks_in_time_order(self) -> list[Any] | None:
        """Chunks holding frames, in file order, or None when their frames overlap in time.

        Judged on the frames alone (from each chunk's message index), so a label written
        late into a frame chunk does not force the slower merge.
        """
        if self._summary is None or not self._summary.chunk_indexes:
            return None
        frame_channels = {cid for cid, ch in self._summary.channels.items() if ch.topic == wk.TOPIC_FRAME}
        chunks = sorted(
            (c for c in self._summary.chunk_indexes if frame_channels & set(c.message_index_offsets)),
            key=lambda c: c.chunk_start_offset,
        )
        previous_end = None
        for chunk in chunks:
            start, end = self._frame_time_range(chunk, frame_channels)
            if previous_end is not None and start < previous_end:
                return None
            previous_end = end
        return chunks

    def _frame_time_range(self, chunk: Any, frame_channels: set[int]) -> tuple[int, int]:
        """(first, last) frame log time in a chunk, read from its MessageIndex records."""
        if len(frame_channels & set(chunk.message_index_offsets)) != 1:
            return chunk.message_start_time, chunk.message_end_time
        (channel_id,) = frame_channels & set(chunk.message_index_offsets)
        # MessageIndex record: opcode u8, length u64, channel_id u16, records_length u32, (time u64, offset u64)*
        self._file.seek(chunk.message_index_offsets[channel_id] + 1 + 8 + 2)
        records_length = int.from_bytes(self._file.read(4), "little")
        entries = np.frombuffer(self._file.read(records_length), "<u8").reshape(-1, 2)
        if not len(entries):
            return chunk.message_start_time, chunk.message_end_time
        return int(entries[:, 0].min()), int(entries[:, 0].max())

    def read_frames(self, *, check_finite: bool = True) -> FrameBlock:
        blocks = list(self.iter_frame_blocks(check_finite=check_finite))
        if not blocks:
            raise InvalidDataError(f"{self.path}: holds no tactile frames ({wk.TOPIC_FRAME})")
        return FrameBlock.concat(blocks)

    # -- internals ----------------------------------------------------------------------------

    def _frame_block(self, raws: list[bytes], check_finite: bool) -> FrameBlock:
        try:
            block = codec.decode_frames(raws)
        except SchemaMismatchError as exc:
            raise SchemaMismatchError(f"{self.path}: {exc}") from None
        if check_finite:
            bad = block.nonfinite_rows()
            if len(bad):
                i = int(bad[0])
                raise InvalidDataError(
                    f"{self.path}: {len(bad)} frame(s) hold NaN or infinite values, first: sequence "
                    f"{int(block.sequence[i])} at {block.log_time_ns[i] / 1e9:.3f} s"
                )
        return block

    def _decoded(self, fn: Any, msg: RawMessage) -> Any:
        try:
            return fn(msg.data)
        except Exception as exc:  # rosbags raises assorted errors on foreign bytes
            raise SchemaMismatchError(f"{self.path}: cannot decode {msg.topic} as {msg.msgtype}: {exc}") from None

    def _read_summary(self) -> Any:
        try:
            self._file.seek(0)
            return make_reader(self._file, validate_crcs=True).get_summary()
        except (McapError, OSError, ValueError, EOFError) as exc:
            self._summary_problem = f"summary unreadable: {exc}"
            return None

    def _check_schemas(self) -> None:
        """Our topics must carry our message types, whatever else the file holds."""
        if self._summary is not None:
            found = {
                ch.topic: (self._summary.schemas[ch.schema_id].name if ch.schema_id else "", ch.message_encoding)
                for ch in self._summary.channels.values()
            }
        else:
            found = self._scanned.channels
        for topic, (msgtype, encoding) in found.items():
            expected = wk.TOPIC_TYPES.get(topic)
            if expected and (msgtype != expected or encoding != "cdr"):
                raise SchemaMismatchError(
                    f"{self.path}: {topic} carries {msgtype or 'no schema'} ({encoding}), expected {expected} (cdr)"
                )

    def _iter_indexed(self, wanted: set[str] | None) -> Iterator[RawMessage]:
        self._file.seek(0)
        reader = make_reader(self._file, validate_crcs=True)
        try:
            for schema, channel, message in reader.iter_messages(topics=None if wanted is None else list(wanted)):
                yield RawMessage(channel.topic, schema.name if schema else "", message.log_time, message.data)
        except Exception as exc:  # noqa: BLE001 - mcap, zstd and struct errors all mean damage here
            raise CorruptRecordingError(
                f"{self.path}: damaged data ({type(exc).__name__}: {exc}); try `etouch-tools recover`"
            ) from None

    def _iter_scanned(self, wanted: set[str] | None) -> Iterator[RawMessage]:
        schemas: dict[int, str] = {}
        channels: dict[int, Channel] = {}
        for rec in self._scan_records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is not None and (wanted is None or ch.topic in wanted):
                    yield RawMessage(ch.topic, schemas.get(ch.schema_id, ""), rec.log_time, rec.data)

    def _scan_contents(self) -> _ScanContents:
        contents, schemas, topics = _ScanContents(), {}, {}
        for rec in self._scan_records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                topics[rec.id] = rec.topic
                contents.channels[rec.topic] = (schemas.get(rec.schema_id, ""), rec.message_encoding)
            elif isinstance(rec, Message) and rec.channel_id in topics:
                topic = topics[rec.channel_id]
                contents.counts[topic] = contents.counts.get(topic, 0) + 1
            elif isinstance(rec, Metadata):
                contents.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Attachment):
                contents.attachments[rec.name] = rec.data
        return contents

    def _scan_records(self) -> Iterator[Any]:
        """Records in file order; chunks opened one by one, damaged ones skipped and counted."""
        self._file.seek(0)
        stats = ScanStats(reason=self._summary_problem)
        stream = StreamReader(self._file, emit_chunks=True, record_size_limit=1 << 30)
        records = stream.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - any damage ends the scan, what came before stays
                stats.stopped_at_byte = self._file.tell()
                stats.reason = f"{type(exc).__name__}: {exc}".rstrip(": ")
                break
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception:  # noqa: BLE001 - a damaged chunk is skipped, not fatal
                    stats.chunks_damaged += 1
                    continue
                stats.chunks_read += 1
                yield from inner
            else:
                yield rec
        self.scan = stats


def _open_checked(path: Path) -> BinaryIO:
    if not path.exists():
        raise CorruptRecordingError(f"{path}: no such file")
    if path.is_dir():
        raise CorruptRecordingError(f"{path}: is a directory, not a session file")
    f = open(path, "rb")  # noqa: SIM115 - closed by SessionReader.close
    head = f.read(len(MCAP_MAGIC))
    if not head:
        f.close()
        raise CorruptRecordingError(f"{path}: empty file")
    if head != MCAP_MAGIC:
        f.close()
        raise CorruptRecordingError(f"{path}: not an MCAP file (starts with {head[:8]!r})")
    return f


def _ends_with_magic(f: BinaryIO) -> bool:
    f.seek(0, 2)
    size = f.tell()
    if size < 2 * len(MCAP_MAGIC):
        return False
    f.seek(size - len(MCAP_MAGIC))
    return f.read() == MCAP_MAGIC
