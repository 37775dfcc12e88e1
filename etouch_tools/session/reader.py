"""Reading session files, whole or truncated, into numpy.

All MCAP parsing is `session.mcap_io.McapFile`: it reads every valid file (with or without a
summary, index or chunks, any chunk compression) and a cut-off one up to its last complete
record. Messages come back in log-time order. A file whose summary reads is trusted: a damaged
chunk there is an error (a record over a `session.limits` limit is skipped and counted, whatever
the file). A file without one (a killed recorder, a cut download) has its damaged
chunks skipped and counted, and `truncated` says data may be missing.
"""

from __future__ import annotations

import itertools
import json
import shlex
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import CorruptRecordingError, InvalidDataError, SchemaMismatchError
from etouch_tools.session import codec
from etouch_tools.session.mcap_io import (
    FRAME, MAGIC, MESSAGE_DATA_AT, ChunkRef, McapDamage, McapFile, Op, OverLimit, index_entries, index_fits, iter_in_log_time,
    records,
)
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel


@dataclass
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class ScanStats:
    """What reading a file without a usable summary met."""

    chunks_read: int = 0
    chunks_damaged: int = 0
    stopped_at_byte: int | None = None
    reason: str = ""


class SessionReader:
    """Read one session file. Raises CorruptRecordingError for files that are not MCAP."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        _check_path(self.path)
        try:
            self._mcap = McapFile(self.path)
        except (OSError, ValueError) as exc:
            raise CorruptRecordingError(f"{self.path}: unreadable ({exc})") from None
        f = self._mcap
        # trusted: a whole file whose summary reads; damage in it is an error, not a skip
        self.indexed = f.complete and f.summary
        self.truncated = not f.complete
        self.scan = ScanStats(stopped_at_byte=f.stopped_at, reason=f.problem or (f.skipped[0] if f.skipped else ""))
        self._chunk_problems: list[str] = []
        if f.stopped_at is not None and f.chunks:
            f.chunks[-1].index.clear()  # the records after the last chunk may be cut: do not trust its index
        for problem in f.load_chunk_definitions():
            self.scan.chunks_damaged += 1
            self.scan.reason = self.scan.reason or problem
            self._chunk_problems.append(problem)
        self._counts: dict[int, int] | None = None
        self._frame_chunks: tuple[list[tuple[ChunkRef, np.ndarray]] | None] | None = None
        self._check_schemas()

    @property
    def mcap(self) -> McapFile:
        """The walked file (for the rewriter: one walk of the file for reading and copying)."""
        return self._mcap

    @property
    def data_lost(self) -> bool:
        """Data may be missing: the file is truncated, or a read of it (so far) met damage."""
        return (self.truncated or self.scan.chunks_damaged > 0 or self.scan.stopped_at_byte is not None
                or bool(self._mcap.skipped))

    def problems(self) -> list[str]:
        """Every note on damage met so far: the walk's (a cut, records skipped) and damaged chunks'."""
        return list(dict.fromkeys([*self._mcap.problems, *self._chunk_problems]))

    def close(self) -> None:
        self._mcap.close()

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what is in the file ------------------------------------------------------------------

    # Format 1's names are read as today's (wellknown.LEGACY_TOPICS, LEGACY_TYPES: the same bytes), so
    # every consumer asks for /etouch/class whatever the file's format; `as_written` shows the file's own.

    def _msgtype(self, channel: Any, *, as_written: bool = False) -> str:
        schema = self._mcap.schemas.get(channel.schema_id) if channel.schema_id else None
        name = schema.name if schema is not None else ""
        return name if as_written else wk.LEGACY_TYPES.get(name, name)

    @staticmethod
    def _topic(channel: Any, *, as_written: bool = False) -> str:
        return channel.topic if as_written else wk.LEGACY_TOPICS.get(channel.topic, channel.topic)

    def channels(self, *, as_written: bool = False) -> dict[str, tuple[str, int]]:
        """topic -> (message type, message count), in today's names (a format-1 `/etouch/emotion`
        of EmotionEstimate is `/etouch/class` of ClassEstimate); `as_written`: the file's names."""
        counts = self._message_counts()
        out: dict[str, tuple[str, int]] = {}
        for cid, ch in sorted(self._mcap.channels.items()):
            topic = self._topic(ch, as_written=as_written)
            _type, n = out.get(topic, ("", 0))
            out[topic] = (self._msgtype(ch, as_written=as_written), n + counts.get(cid, 0))
        return out

    def topics(self) -> set[str]:
        """The topics, in today's names (see `channels`)."""
        return {self._topic(ch) for ch in self._mcap.channels.values()}

    @property
    def format_version(self) -> int:
        """The session format of the file's classify channels: its `format_version` metadata (in the
        provenance record); 1 without one (formats 1 and 2 differ only in those channels)."""
        meta = self.metadata()
        for name in (wk.METADATA_PROVENANCE, wk.METADATA_SESSION):
            value = meta.get(name, {}).get("format_version", "")
            if value.isdigit():
                return int(value)
        return 1

    def _message_counts(self) -> dict[int, int]:
        if self._counts is not None:
            return self._counts
        f, stats = self._mcap, self._mcap.statistics
        if self.indexed and stats is not None and (stats.channel_message_counts or not stats.message_count):
            self._counts = dict(stats.channel_message_counts)
            return self._counts
        counts: dict[int, int] = {}
        for m in f.loose_messages(None):
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
        for ref in f.chunks:
            listed = {cid: f.index_offsets(ref, cid) for cid in ref.index}
            indexed = {cid: offsets for cid, offsets in listed.items() if offsets is not None}
            if indexed and len(indexed) == len(listed):  # every index of the chunk reads
                for cid, offsets in indexed.items():
                    counts[cid] = counts.get(cid, 0) + len(offsets)
                continue
            try:
                for m in f.chunk_messages(ref, f.chunk_records(ref), None):
                    counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            except McapDamage:
                pass  # counted as damage when the messages are read
        self._counts = counts
        return counts

    def metadata_records(self) -> list[tuple[str, dict[str, str]]]:
        """Every metadata record, in file order (names may repeat: rosbag2 writes two `rosbag2`)."""
        return [(m.name, dict(m.metadata)) for m in self._mcap.metadata]

    def metadata(self) -> dict[str, dict[str, str]]:
        """name -> values; a repeated name gets `#2`, `#3`... so no record is lost."""
        out: dict[str, dict[str, str]] = {}
        for name, values in self.metadata_records():
            key, n = name, 1
            while key in out:
                n += 1
                key = f"{name}#{n}"
            out[key] = values
        return out

    def metadata_json(self, name: str) -> dict[str, Any]:
        """A metadata record with JSON-encoded values decoded back."""
        out: dict[str, Any] = {}
        for key, value in self.metadata().get(name, {}).items():
            try:
                out[key] = json.loads(value)
            except (ValueError, RecursionError):  # not JSON, or nested past Python's stack: kept as text
                out[key] = value
        return out

    def attachments(self) -> dict[str, bytes]:
        out: dict[str, bytes] = {}
        for pos, length in self._mcap.attachments:
            try:
                att = self._mcap.attachment(pos, length)
            except (ValueError, struct.error, EOFError):
                continue
            out[att.name] = bytes(att.data)
        return out

    # -- messages -----------------------------------------------------------------------------

    def iter_raw(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Messages of the given topics (all when None), as undecoded bytes, in log-time order."""
        chans = self._mcap.channels
        wanted = None if topics is None else {cid for cid, ch in chans.items() if self._topic(ch) in set(topics)}
        if wanted is not None and not wanted:
            return
        for m in iter_in_log_time(self._mcap, wanted, on_damage=self._damaged):
            ch = chans.get(m.channel_id)
            if ch is not None:
                yield RawMessage(self._topic(ch), self._msgtype(ch), m.log_time, bytes(m.data))
        self.scan.chunks_read = len(self._mcap.chunks_opened)

    def _damaged(self, ref: ChunkRef, exc: Exception) -> None:
        if self.indexed and not isinstance(exc, OverLimit):  # over a limit: skipped, whatever the file
            raise CorruptRecordingError(f"{self.path}: {exc}; try `etouch-tools recover`")
        if str(exc) in self._chunk_problems:
            return  # met again by a second read of the file (counted once)
        self.scan.chunks_damaged += 1
        self.scan.reason = self.scan.reason or str(exc)
        self._chunk_problems.append(str(exc))

    def layout(self) -> SkinLayout:
        for msg in self.iter_raw([wk.TOPIC_LAYOUT]):
            layout: SkinLayout = self._decoded(codec.decode_layout, msg)
            scale = self.metadata().get(wk.METADATA_PRESSURE_SCALE)  # the peak recorded at import, if any
            return codec.with_pressure_scale(layout, scale, where=str(self.path))
        if self.data_lost and self.problems():  # it may have been in what could not be read
            raise CorruptRecordingError(f"{self.path}: no skin layout ({wk.TOPIC_LAYOUT}) could be read: {self.problems()[0]}")
        profile = getattr(self._mcap.header, "profile", "") or ""
        if profile in ("ros1", "ros2"):  # a robot log written by ROS tools: say how to import it
            raise SchemaMismatchError(f"{self.path}: {import_hint(self.path, f'a ROS {profile[-1]} MCAP')}")
        raise SchemaMismatchError(f"{self.path}: no skin layout ({wk.TOPIC_LAYOUT}); not an etouch session file")

    def labels(self, topic: str = wk.TOPIC_LABEL_TRUTH, *, limit: int | None = None) -> list[TouchLabel]:
        """The labels of `topic` in file order; at most `limit` of them (None: all)."""
        raw = self.iter_raw([topic])
        return [self._decoded(codec.decode_label, m) for m in (raw if limit is None else itertools.islice(raw, limit))]

    def decoded(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log_time_ns, rosbags message) for every message of one topic."""
        for msg in self.iter_raw([topic]):
            yield msg.log_time_ns, self._decoded(lambda raw: codec.decode(msg.msgtype, raw), msg)

    def iter_frame_blocks(self, *, frames_per_block: int = 4096, check_finite: bool = True) -> Iterator[FrameBlock]:
        """Tactile frames in log-time order, in blocks of `frames_per_block` (the last may be shorter)."""
        pending: list[FrameBlock] = []
        held = 0
        for block in self.frame_runs():
            pending.append(block)
            held += len(block)
            while held >= frames_per_block:
                whole = FrameBlock.concat(pending) if len(pending) > 1 else pending[0]
                yield self._checked(whole[:frames_per_block], check_finite)
                rest = whole[frames_per_block:]
                pending, held = ([rest] if len(rest) else []), len(rest)
        if held:
            yield self._checked(FrameBlock.concat(pending) if len(pending) > 1 else pending[0], check_finite)

    def frame_runs(self) -> Iterator[FrameBlock]:
        """Frames in log-time order, one chunk's worth at a time (unchecked for NaN)."""
        chunks = self.frame_chunks_in_time_order()
        if chunks is None:
            batch: list[bytes] = []
            for msg in self.iter_raw([wk.TOPIC_FRAME]):
                batch.append(msg.data)
                if len(batch) >= 4096:
                    yield self._frames(batch)
                    batch = []
            if batch:
                yield self._frames(batch)
            return
        for ref, entries in chunks:
            try:
                data = self._mcap.chunk_records(ref)
            except McapDamage as exc:
                self._damaged(ref, exc)
                continue
            self.scan.chunks_read = len(self._mcap.chunks_opened)
            block = self.chunk_frames(data, entries, ref)
            if len(block):
                yield block

    def chunk_frames(self, data: bytes | bytearray, entries: np.ndarray, ref: ChunkRef | None = None) -> FrameBlock:
        """The frames of one chunk's uncompressed records, from their MessageIndex entries (checked
        against the records: an index that does not match them is noted, and the records walked)."""
        times, offsets = entries[:, 0], entries[:, 1].astype(np.int64)
        lengths = index_fits(data, entries[:, 1], self._frame_channel())
        if lengths is None:
            return self._walked_frames(data, ref)
        if len(times) > 1 and (np.diff(times.astype(np.int64)) < 0).any():
            order = np.lexsort((offsets, times))  # stable in file order, as the index's merge
            offsets, lengths = offsets[order], lengths[order]
        try:
            if (lengths == lengths[0]).all():
                length = int(lengths[0]) - (MESSAGE_DATA_AT - FRAME.size)
                return codec.decode_frames_at(data, offsets + MESSAGE_DATA_AT, length)
            raws = [bytes(data[o + MESSAGE_DATA_AT : o + FRAME.size + n]) for o, n in zip(offsets.tolist(), lengths.tolist())]
            return codec.decode_frames(raws)
        except SchemaMismatchError as exc:
            raise SchemaMismatchError(f"{self.path}: {exc}") from None
        except (ValueError, struct.error) as exc:
            raise CorruptRecordingError(f"{self.path}: damaged frame records ({exc}); try `etouch-tools recover`") from None

    def _frame_channel(self) -> int:
        return next((cid for cid, ch in self._mcap.channels.items() if ch.topic == wk.TOPIC_FRAME), -1)

    def _walked_frames(self, data: bytes | bytearray, ref: ChunkRef | None) -> FrameBlock:
        """A chunk's frames read from its records in file order (its index did not match them)."""
        if ref is not None:
            self._mcap.note_bad_index(ref)
        cid = self._frame_channel()
        raws = []
        try:
            for op, pos, length in records(data, 0, len(data)):
                if op == Op.MESSAGE and length >= MESSAGE_DATA_AT - FRAME.size and struct.unpack_from("<H", data, pos + FRAME.size)[0] == cid:
                    raws.append(bytes(data[pos + MESSAGE_DATA_AT : pos + FRAME.size + length]))
        except McapDamage as exc:
            if ref is not None:
                self._damaged(ref, exc)
        if not raws:
            z = np.zeros
            return FrameBlock(z(0, np.int64), z(0, np.uint64), z((0, 0, 0), np.float32), z((0, 0), np.float32), z((0, 0), np.float32))
        return self._frames(raws)

    def frame_chunks_in_time_order(self) -> list[tuple[ChunkRef, np.ndarray]] | None:
        """(chunk, its frame index entries) in file order, or None when the fast path cannot be used:
        frames outside chunks, a frame chunk without an index, or frame chunks overlapping in time.

        Judged on the frames alone (from each chunk's message index), so a label written
        late into a frame chunk does not force the slower merge.
        """
        if self._frame_chunks is None:  # asked by classify and its rewriter: walk the index once
            self._frame_chunks = (self._find_frame_chunks(),)
        return self._frame_chunks[0]

    def _find_frame_chunks(self) -> list[tuple[ChunkRef, np.ndarray]] | None:
        f = self._mcap
        frame_ids = {cid for cid, ch in f.channels.items() if ch.topic == wk.TOPIC_FRAME}
        if len(frame_ids) != 1 or any(m.channel_id in frame_ids for m in f.loose_messages(frame_ids)):
            return None
        (cid,) = frame_ids
        out, previous_end = [], None
        for ref in f.chunks:
            if not ref.index:
                return None
            if cid not in ref.index:
                continue
            try:
                entries = index_entries(f.buf, *ref.index[cid])
            except McapDamage:
                f.note_bad_index(ref)
                return None  # the slow merge walks the chunk's records
            if not len(entries):
                continue
            start, end = int(entries[:, 0].min()), int(entries[:, 0].max())
            if previous_end is not None and start < previous_end:
                return None
            previous_end = end
            out.append((ref, entries))
        return out

    _frame_chunks_in_time_order = frame_chunks_in_time_order  # the old name (tests)

    def read_frames(self, *, check_finite: bool = True) -> FrameBlock:
        blocks = list(self.iter_frame_blocks(check_finite=check_finite))
        if not blocks:
            raise InvalidDataError(f"{self.path}: holds no tactile frames ({wk.TOPIC_FRAME})")
        return FrameBlock.concat(blocks)

    # -- internals ----------------------------------------------------------------------------

    def _frames(self, raws: list[bytes]) -> FrameBlock:
        try:
            return codec.decode_frames(raws)
        except SchemaMismatchError as exc:
            raise SchemaMismatchError(f"{self.path}: {exc}") from None

    def _checked(self, block: FrameBlock, check_finite: bool) -> FrameBlock:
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

    def _check_schemas(self) -> None:
        """Our topics must carry our message types, whatever else the file holds."""
        for ch in self._mcap.channels.values():
            expected = wk.TOPIC_TYPES.get(self._topic(ch))
            if expected and (self._msgtype(ch) != expected or ch.message_encoding != "cdr"):
                msgtype = self._msgtype(ch, as_written=True)
                lost = f" ({self._mcap.skipped[0]})" if not msgtype and self._mcap.skipped else ""
                if ch.topic in wk.LEGACY_TOPICS:  # a format-1 topic: name format 1's type
                    expected = next(old for old, new in wk.LEGACY_TYPES.items() if new == expected)
                raise SchemaMismatchError(
                    f"{self.path}: {ch.topic} carries {msgtype or 'no schema'} ({ch.message_encoding}), "
                    f"expected {expected} (cdr){lost}"
                )


def _check_path(path: Path) -> None:
    if not path.exists():
        raise CorruptRecordingError(f"{path}: no such file")
    if path.is_dir():
        bag = "a ROS 2 bag folder" if (path / "metadata.yaml").is_file() else ""
        raise CorruptRecordingError(f"{path}: {import_hint(path, bag)}" if bag else f"{path}: is a directory, not a session file")
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if not head:
        raise CorruptRecordingError(f"{path}: empty file")
    if head != MAGIC:
        bag = "a ROS 1 bag" if head.startswith(b"#ROSBAG") else "a ROS 2 bag (.db3)" if head.startswith(b"SQLite f") else ""
        raise CorruptRecordingError(f"{path}: {import_hint(path, bag)}" if bag else f"{path}: not an MCAP file (starts with {head[:8]!r})")


def import_hint(path: Path, what: str) -> str:
    """A foreign log given where a session belongs: how to make one (ingest reads bags, not this layer)."""
    quoted = shlex.quote(str(path))
    return (f"{what}, not an etouch session; import it first: etouch-tools import {quoted} -o DIR --topic TOPIC "
            f"(etouch-tools info {quoted} lists its topics and the exact command)")
