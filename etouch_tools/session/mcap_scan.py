"""Quick looks at an MCAP file without walking it: the footer, the summary it points at, the first
definitions of a file without one.

`McapFile` (the walk) finds its summary with the same `summary_start`; `read_summary` is for who
needs only the summary (`info` telling a ROS log from a session, a fleet sizing its files, a bag
folder's chunk sizes checked before rosbags opens them).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap import records as R

from etouch_tools.session import limits
from etouch_tools.session.mcap_records import (
    _FOOTER_LEN, _QQ, FRAME, MAGIC, FileBytes, McapDamage, Op, _unpack, chunk_ref, decompress, parse, records,
)

_SUMMARY_KINDS = (Op.SCHEMA, Op.CHANNEL, Op.STATISTICS)


def summary_start(buf: FileBytes, size: int) -> tuple[int | None, str]:
    """Where the summary section starts, from the footer before the closing magic: (offset, '');
    (0, '') when the footer says there is none; (None, '') when the file does not close with the
    magic (cut); (None, why) when the footer does not read."""
    if size < len(MAGIC) * 2 + _FOOTER_LEN or buf[size - len(MAGIC) :] != MAGIC:
        return None, ""
    at = size - len(MAGIC) - _FOOTER_LEN
    if _unpack(FRAME, buf, at) != (Op.FOOTER, 20):
        return None, "summary unreadable: no footer before the closing magic"
    start, _offsets_start = _unpack(_QQ, buf, at + FRAME.size)
    if start and not len(MAGIC) <= start <= at:
        return None, f"summary unreadable: summary start {start} outside the file"
    return start, ""


def summary_records(buf: FileBytes, start: int, size: int, kinds: tuple[int, ...] = _SUMMARY_KINDS) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the summary's records of `kinds`; McapDamage/ValueError when it does not read."""
    summary: bytes = buf[start : size - len(MAGIC) - _FOOTER_LEN]
    for op, pos, length in records(summary, 0, len(summary)):
        if op in kinds:
            yield op, summary[pos + FRAME.size : pos + FRAME.size + length]


@dataclass
class Summary:
    schemas: dict[int, R.Schema] = field(default_factory=dict)
    channels: dict[int, R.Channel] = field(default_factory=dict)
    statistics: R.Statistics | None = None
    chunk_sizes: list[tuple[int, int]] = field(default_factory=list)  # (chunk offset, uncompressed size), if asked


def read_summary(path: Path | str, *, chunks: bool = False) -> Summary | None:
    """The footer's summary alone (no walk of the data section); None when the footer says the file
    has none. McapDamage when there is no footer (a cut file) or the summary does not read. A record
    over the schema limit (`session.limits`) is left out; `chunks`: the chunk indexes' sizes too."""
    cap = limits.current().schema_bytes
    kinds = _SUMMARY_KINDS + ((Op.CHUNK_INDEX,) if chunks else ())
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        buf = FileBytes(fh.fileno(), size)
        start, problem = summary_start(buf, size)
        if start is None:
            raise McapDamage(f"{path}: {problem or 'no footer (the file is cut)'}")
        if not start:
            return None
        out = Summary()
        try:
            for op, body in summary_records(buf, start, size, kinds):
                if op == Op.CHUNK_INDEX:
                    out.chunk_sizes.append(_chunk_size(body))
                    continue
                rec = _bounded(op, body, cap)
                stats = None if rec is None else keep_definition(rec, out.schemas, out.channels)
                if stats is not None:
                    out.statistics = stats
        except (ValueError, struct.error, EOFError) as exc:  # UnicodeDecodeError is a ValueError
            raise McapDamage(f"{path}: summary unreadable: {exc}") from None
    return out


def keep_definition(rec: R.Schema | R.Channel | R.Statistics, schemas: dict[int, R.Schema],
                    channels: dict[int, R.Channel]) -> R.Statistics | None:
    """A summary record into its table (the first definition of an id wins); a Statistics record
    is returned instead, for the caller to keep."""
    if isinstance(rec, R.Schema):
        schemas.setdefault(rec.id, rec)
    elif isinstance(rec, R.Channel):
        channels.setdefault(rec.id, rec)
    else:
        return rec
    return None


def _bounded(op: int, body: bytes | bytearray, cap: int) -> R.Schema | R.Channel | R.Statistics | None:
    """The record; over the schema limit: a schema's id, name and encoding alone (its text is not
    read, but what kind of definition it is still tells a ROS log), any other record None."""
    if len(body) <= cap:
        return parse(op, body)
    if op != Op.SCHEMA:
        return None
    (sid, name_len) = struct.unpack_from("<HI", body, 0)
    name = bytes(body[6 : 6 + name_len]).decode()
    (encoding_len,) = struct.unpack_from("<I", body, 6 + name_len)
    encoding = bytes(body[10 + name_len : 10 + name_len + encoding_len]).decode()
    return R.Schema(id=sid, name=name, encoding=encoding, data=b"")


def _chunk_size(body: bytes) -> tuple[int, int]:
    """(chunk offset, uncompressed size) of a ChunkIndex record: fixed fields around its index map."""
    (offset,) = struct.unpack_from("<Q", body, 16)
    (map_len,) = struct.unpack_from("<I", body, 32)
    at = 36 + map_len + 8  # the map, then the message index length
    (name_len,) = struct.unpack_from("<I", body, at)
    (_compressed, uncompressed) = struct.unpack_from("<QQ", body, at + 4 + name_len)
    return offset, uncompressed


def summary_topic_counts(path: Path | str) -> dict[str, int] | None:
    """topic -> message count from the footer's summary alone (no walk of the data section);
    None when the file has no readable summary with channels and statistics."""
    try:
        summary = read_summary(path)
    except (McapDamage, OSError):
        return None
    stats = summary.statistics if summary is not None else None
    if summary is None or stats is None or not summary.channels or (stats.message_count and not stats.channel_message_counts):
        return None
    counts: dict[str, int] = {}
    for cid, n in stats.channel_message_counts.items():
        if cid in summary.channels:
            topic = summary.channels[cid].topic
            counts[topic] = counts.get(topic, 0) + n
    return counts


def first_definitions(path: Path | str, *, max_records: int = 2000) -> tuple[dict[int, R.Schema], dict[int, R.Channel]]:
    """Schemas and channels among the first `max_records` records of the data section, inside chunks
    too (definitions come early): a file without a summary, looked at without a walk. A damaged or
    cut file: what was read before the damage."""
    schemas: dict[int, R.Schema] = {}
    channels: dict[int, R.Channel] = {}
    seen = 0

    cap = limits.current().schema_bytes

    def take(op: int, body: bytes | bytearray) -> None:
        rec = _bounded(op, body, cap)
        if rec is not None:
            (schemas if op == Op.SCHEMA else channels).setdefault(rec.id, rec)

    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        buf = FileBytes(fh.fileno(), size)
        if buf[: len(MAGIC)] != MAGIC:
            return schemas, channels
        try:
            for op, pos, length in records(buf, len(MAGIC), size):
                seen += 1
                if seen > max_records or op in (Op.DATA_END, Op.FOOTER):
                    break
                if op in (Op.SCHEMA, Op.CHANNEL):
                    take(op, buf[pos + FRAME.size : pos + FRAME.size + length])
                elif op == Op.CHUNK:
                    ref = chunk_ref(buf[pos : pos + 64], 0, length, file_pos=pos)
                    data = decompress(ref, buf[pos : pos + FRAME.size + length], base=pos)
                    for op2, pos2, length2 in records(data, 0, len(data)):
                        seen += 1
                        if op2 in (Op.SCHEMA, Op.CHANNEL):
                            take(op2, data[pos2 + FRAME.size : pos2 + FRAME.size + length2])
        except (McapDamage, ValueError, struct.error, EOFError):
            pass  # a damaged or cut tail: what was read decides
    return schemas, channels


__all__ = ["McapDamage", "Summary", "first_definitions", "read_summary", "summary_records", "summary_start", "summary_topic_counts"]
