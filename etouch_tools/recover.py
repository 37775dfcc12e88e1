"""Rebuild a valid, indexed session file from a truncated or damaged one.

The input is walked record by record in file order. Every chunk whose CRC checks out is kept;
damaged chunks are skipped and counted; when the record framing itself is damaged, the walk
resynchronises on the next well-formed chunk. Schemas and channels are taken from wherever they
survive (inside chunks or the summary section). The input is only ever read.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap import records as R
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from etouch_tools import __version__
from etouch_tools.errors import CorruptRecordingError, InvalidDataError

MAGIC = b"\x89MCAP0\r\n"
_FRAME = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_READERS: dict[int, Any] = {
    Opcode.HEADER: R.Header, Opcode.FOOTER: R.Footer, Opcode.SCHEMA: R.Schema, Opcode.CHANNEL: R.Channel,
    Opcode.MESSAGE: R.Message, Opcode.CHUNK: R.Chunk, Opcode.MESSAGE_INDEX: R.MessageIndex,
    Opcode.CHUNK_INDEX: R.ChunkIndex, Opcode.ATTACHMENT: R.Attachment, Opcode.ATTACHMENT_INDEX: R.AttachmentIndex,
    Opcode.STATISTICS: R.Statistics, Opcode.METADATA: R.Metadata, Opcode.METADATA_INDEX: R.MetadataIndex,
    Opcode.SUMMARY_OFFSET: R.SummaryOffset, Opcode.DATA_END: R.DataEnd,
}


@dataclass
class RecoverReport:
    source: Path
    output: Path
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages kept
    chunks_kept: int = 0
    chunks_damaged: int = 0
    resyncs: int = 0  # times the record framing was lost and found again
    bytes_skipped: int = 0  # damaged or unreadable bytes, the cut-off tail included
    orphan_messages: int = 0  # messages whose channel definition was lost
    metadata: int = 0
    attachments: int = 0
    complete: bool = False  # the input ended with its footer and closing magic
    problems: list[str] = field(default_factory=list)

    @property
    def data_lost(self) -> bool:
        """True unless the input was whole: every record read and nothing damaged."""
        return not self.complete or self.chunks_damaged > 0 or self.orphan_messages > 0 or self.bytes_skipped > 0

    @property
    def messages_kept(self) -> int:
        return sum(self.messages.values())


def recover(source: Path | str, output: Path | str, *, overwrite: bool = False) -> RecoverReport:
    """Copy every intact record of `source` into a fresh, indexed `output`."""
    source, output = Path(source), Path(output)
    _check_paths(source, output, overwrite=overwrite)
    report = RecoverReport(source, output)
    partial = output.with_name(output.name + ".partial")
    with open(source, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise CorruptRecordingError(f"{source}: empty file")
        if f.read(len(MAGIC)) != MAGIC:
            raise CorruptRecordingError(f"{source}: not an MCAP file")
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            with open(partial, "wb") as out:
                copier = _Copier(out, report)
                _walk(data, size, copier, report)
                copier.finish()
        except BaseException:
            partial.unlink(missing_ok=True)
            raise
        finally:
            data.close()
    if report.messages_kept == 0 and not copier.channels and not report.metadata and not report.attachments:
        partial.unlink(missing_ok=True)
        raise CorruptRecordingError(f"{source}: nothing recoverable ({'; '.join(report.problems) or 'no records'})")
    os.replace(partial, output)
    return report


def _check_paths(source: Path, output: Path, *, overwrite: bool) -> None:
    if not source.is_file():
        raise CorruptRecordingError(f"{source}: no such file")
    if output.exists():
        if output.resolve() == source.resolve() or os.path.samefile(output, source):
            raise InvalidDataError(f"{output}: is the input; recover never writes over its input")
        if not overwrite:
            raise InvalidDataError(f"{output}: exists; pass --overwrite to replace it")


def _walk(data: mmap.mmap, size: int, copier: _Copier, report: RecoverReport) -> None:
    pos = len(MAGIC)
    while pos < size:
        if size - pos < _FRAME.size:
            _tail(report, pos, size, "cut inside a record header")
            return
        opcode, length = _FRAME.unpack_from(data, pos)
        end = pos + _FRAME.size + length
        reader = _READERS.get(opcode)
        if reader is None or end > size:
            if end > size and reader is not None and (opcode != Opcode.CHUNK or _chunk_shape_ok(data, pos, length)):
                _tail(report, pos, size, f"cut inside a {reader.__name__} record at byte {pos}")
                return
            pos = _resync(data, pos, size, report)
            continue
        if opcode == Opcode.CHUNK and not _chunk_shape_ok(data, pos, length):
            pos = _resync(data, pos, size, report)
            continue
        try:
            record = reader.read(ReadDataStream(io.BytesIO(data[pos + _FRAME.size : end])))
        except Exception:  # noqa: BLE001 - a record that does not parse is damage, not a crash
            pos = _resync(data, pos, size, report)
            continue
        copier.record(record)
        pos = end
        if isinstance(record, R.Footer):
            if data[pos : pos + len(MAGIC)] == MAGIC and pos + len(MAGIC) == size:
                report.complete = True
            else:
                report.problems.append("bytes after the footer are not the closing magic")
                report.bytes_skipped += size - pos
            return
    report.problems.append("no footer: the writer did not finish (killed, or the file was cut)")


def _tail(report: RecoverReport, pos: int, size: int, why: str) -> None:
    report.bytes_skipped += size - pos
    report.problems.append(f"{why}; {size - pos} bytes at the end unreadable")


def _chunk_shape_ok(data: mmap.mmap, pos: int, length: int) -> bool:
    """Do the chunk's own fields add up to its record length?"""
    body = pos + _FRAME.size
    if length < _CHUNK_HEAD.size + 8 or body + _CHUNK_HEAD.size > len(data):
        return False
    _start, _end, _usize, _crc, comp_len = _CHUNK_HEAD.unpack_from(data, body)
    comp_at = body + _CHUNK_HEAD.size
    if comp_len > 8 or comp_at + comp_len + 8 > len(data):
        return False
    if bytes(data[comp_at : comp_at + comp_len]) not in _COMPRESSIONS:
        return False
    (records_len,) = struct.unpack_from("<Q", data, comp_at + comp_len)
    return _CHUNK_HEAD.size + comp_len + 8 + records_len == length


def _resync(data: mmap.mmap, pos: int, size: int, report: RecoverReport) -> int:
    """The next offset after `pos` where a well-formed, complete chunk starts (or the end)."""
    report.resyncs += 1
    probe = pos + 1
    while True:
        probe = data.find(b"\x06", probe)
        if probe < 0 or probe + _FRAME.size > size:
            break
        _op, length = _FRAME.unpack_from(data, probe)
        if probe + _FRAME.size + length <= size and _chunk_shape_ok(data, probe, length):
            report.bytes_skipped += probe - pos
            report.problems.append(f"damaged records at bytes {pos}-{probe}, skipped")
            return probe
        probe += 1
    report.bytes_skipped += size - pos
    report.problems.append(f"damaged records from byte {pos} to the end")
    return size


class _Copier:
    """Writes the surviving records into a new MCAP file with the same profile."""

    def __init__(self, stream: Any, report: RecoverReport) -> None:
        self.stream, self.report = stream, report
        self.writer: Writer | None = None
        self.schemas: dict[int, R.Schema] = {}
        self.channels: dict[int, R.Channel] = {}
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.orphans: list[R.Message] = []
        self.profile = ""

    def _writer(self) -> Writer:
        if self.writer is None:
            self.writer = Writer(self.stream, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
            self.writer.start(profile=self.profile, library=f"etouch-tools {__version__} recover")
        return self.writer

    def record(self, rec: Any) -> None:
        if isinstance(rec, R.Header):
            self.profile = rec.profile
        elif isinstance(rec, R.Schema):
            self.schemas.setdefault(rec.id, rec)
        elif isinstance(rec, R.Channel):
            self.channels.setdefault(rec.id, rec)
        elif isinstance(rec, R.Message):
            self.message(rec)
        elif isinstance(rec, R.Chunk):
            try:
                inner = breakup_chunk(rec, validate_crc=True)
            except Exception:  # noqa: BLE001 - CRC or decompression failure: skip this chunk
                self.report.chunks_damaged += 1
                self.report.problems.append(f"chunk {rec.message_start_time}-{rec.message_end_time} ns damaged, skipped")
                return
            self.report.chunks_kept += 1
            for sub in inner:
                self.record(sub)
        elif isinstance(rec, R.Metadata):
            self._writer().add_metadata(rec.name, dict(rec.metadata))
            self.report.metadata += 1
        elif isinstance(rec, R.Attachment):
            self._writer().add_attachment(
                create_time=rec.create_time, log_time=rec.log_time, name=rec.name, media_type=rec.media_type, data=rec.data
            )
            self.report.attachments += 1
        # indexes, statistics, summary offsets and DataEnd are rebuilt by the new writer

    def message(self, msg: R.Message) -> None:
        channel_id = self._channel(msg.channel_id)
        if channel_id is None:
            self.orphans.append(msg)
            return
        self._writer().add_message(channel_id, log_time=msg.log_time, data=msg.data, publish_time=msg.publish_time, sequence=msg.sequence)
        topic = self.channels[msg.channel_id].topic
        self.report.messages[topic] = self.report.messages.get(topic, 0) + 1

    def _channel(self, old_id: int) -> int | None:
        if old_id in self.channel_ids:
            return self.channel_ids[old_id]
        channel = self.channels.get(old_id)
        if channel is None or (channel.schema_id and channel.schema_id not in self.schemas):
            return None
        schema_id = 0
        if channel.schema_id:
            if channel.schema_id not in self.schema_ids:
                s = self.schemas[channel.schema_id]
                self.schema_ids[channel.schema_id] = self._writer().register_schema(s.name, s.encoding, s.data)
            schema_id = self.schema_ids[channel.schema_id]
        self.channel_ids[old_id] = self._writer().register_channel(
            channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
        )
        return self.channel_ids[old_id]

    def finish(self) -> None:
        """Messages whose channel was defined only later (e.g. in the summary) go in now."""
        pending, self.orphans = self.orphans, []
        for msg in pending:
            self.message(msg)
        self.report.orphan_messages = len(self.orphans)
        if self.orphans:
            self.report.problems.append(f"{len(self.orphans)} messages on channels whose definition was lost")
        self._writer().finish()
