"""MCAP records: framing, chunk headers, decompression (zstd, lz4, none), messages, indexes.

The building blocks of `session.mcap_io.McapFile`; the one place MCAP bytes are parsed.

Only the public record classes of `mcap` are used (`mcap.records`), for the small records;
messages, chunks and message indexes are parsed here with `struct`, as they are hot.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zstandard
from mcap import records as R
from mcap.data_stream import ReadDataStream

from etouch_tools.session import limits

MAGIC = b"\x89MCAP0\r\n"


class Op:
    HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
    CHUNK_INDEX, ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX = 8, 9, 10, 11, 12, 13
    SUMMARY_OFFSET, DATA_END = 14, 15


FRAME = struct.Struct("<BQ")  # opcode, record length
MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
MESSAGE_DATA_AT = FRAME.size + MESSAGE_HEAD.size  # a message's data, from the start of its record
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc
_FOOTER_LEN = FRAME.size + 20
_U16, _U32, _U64, _QQ = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q"), struct.Struct("<QQ")


def _unpack(st: struct.Struct, buf: Any, pos: int) -> tuple[Any, ...]:
    """struct.unpack at `pos` of bytes or of a FileBytes (which has no buffer interface)."""
    if isinstance(buf, FileBytes):
        raw = buf[pos : pos + st.size]
        if len(raw) < st.size:
            raise ValueError(f"{st.size} bytes needed at byte {pos}, the file ends first")
        return st.unpack(raw)
    return st.unpack_from(buf, pos)


class FileBytes:
    """A file's bytes, sliced with pread (what `McapFile` reads through)."""

    def __init__(self, fd: int, size: int) -> None:
        self.fd, self.size = fd, size

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, key: int | slice) -> Any:
        if isinstance(key, int):
            key = key + self.size if key < 0 else key
            return self[key : key + 1][0]
        start, stop, _step = key.indices(self.size)
        return os.pread(self.fd, stop - start, start) if stop > start else b""

    def find(self, sub: bytes, start: int, block: int = 1 << 20) -> int:
        while start < self.size:
            data = self[start : start + block + len(sub) - 1]
            hit: int = data.find(sub)
            if hit >= 0:
                return start + hit
            start += block
        return -1
COMPRESSIONS = ("", "zstd", "lz4")
_PARSERS: dict[int, Any] = {
    Op.HEADER: R.Header, Op.SCHEMA: R.Schema, Op.CHANNEL: R.Channel, Op.ATTACHMENT: R.Attachment,
    Op.STATISTICS: R.Statistics, Op.METADATA: R.Metadata, Op.FOOTER: R.Footer,
}


_ZSTD = zstandard.ZstdDecompressor()  # reused: building one per chunk costs more than small chunks take


class McapDamage(Exception):
    """A chunk or record that does not check out (CRC, decompression, framing)."""


class OverLimit(McapDamage):
    """A record that declares more than the file layer decodes (`session.limits`): skipped, even
    in a file whose summary reads."""


@dataclass
class ChunkRef:
    """Where one chunk record is, what its header says, and its message indexes (if any)."""

    offset: int  # of the opcode byte
    length: int  # whole record, framing included
    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data_at: int  # compressed records
    data_len: int
    index: dict[int, tuple[int, int]] = field(default_factory=dict)  # channel id -> (MessageIndex offset, its length)
    index_end: int = 0  # end of the MessageIndex records that follow the chunk
    partial: bool = False  # the file ends inside this chunk: its data is cut (`data_len` = what is there)

    @property
    def end(self) -> int:
        return self.offset + self.length


@dataclass
class Msg:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes | memoryview


def parse(opcode: int, body: bytes | bytearray | memoryview) -> Any:
    """A small record (schema, channel, metadata, ...) as an `mcap.records` object."""
    try:
        return _PARSERS[opcode].read(ReadDataStream(io.BytesIO(bytes(body))))
    except Exception as exc:  # noqa: BLE001 - mcap raises EndOfFile, struct.error, UnicodeDecodeError... on lying fields
        raise ValueError(f"its fields do not add up ({type(exc).__name__}: {exc})"[:200]) from None


def parse_message(buf: Any, pos: int, length: int) -> Msg:
    cid, seq, log, pub = _unpack(MESSAGE_HEAD, buf, pos + FRAME.size)
    return Msg(cid, seq, log, pub, buf[pos + MESSAGE_DATA_AT : pos + FRAME.size + length])


def chunk_ref(buf: Any, pos: int, length: int, *, file_pos: int | None = None) -> ChunkRef:
    """A chunk record's header (`buf[pos:]`; the record is at byte `file_pos` of the file, default `pos`);
    ValueError when its own fields do not add up to its length."""
    shift = 0 if file_pos is None else file_pos - pos
    body = pos + FRAME.size
    if length < _CHUNK_HEAD.size + 12:
        raise ValueError("chunk record too short")
    start, end, usize, crc = _unpack(_CHUNK_HEAD, buf, body)
    (name_len,) = _unpack(_U32, buf, body + _CHUNK_HEAD.size)
    at = body + _CHUNK_HEAD.size + 4
    if name_len > 8:
        raise ValueError("chunk compression name too long")
    compression = bytes(buf[at : at + name_len]).decode("ascii", "replace")
    (data_len,) = _unpack(_U64, buf, at + name_len)
    if _CHUNK_HEAD.size + 4 + name_len + 8 + data_len > length:
        raise ValueError("chunk records overrun the chunk record")
    return ChunkRef(pos + shift, FRAME.size + length, start, end, usize, crc, compression, at + name_len + 8 + shift, data_len)


def decompress(ref: ChunkRef, buf: Any, *, base: int = 0, validate_crc: bool = True) -> bytes | bytearray:
    """The uncompressed records of a chunk (`buf` holds the file from byte `base`); McapDamage
    when they do not check out, OverLimit (before any allocation) when the chunk is too big.

    Output never exceeds the declared size: zstd frame sizes and lz4 streams are written by the
    writer and may lie. A partial chunk (cut by the end of the file) yields its complete records:
    uncompressed up to the cut, compressed as far as the stream decompresses."""
    where = f"chunk at byte {ref.offset}"
    cap = limits.current().chunk_bytes
    for size in (ref.uncompressed_size, ref.data_len):
        if size > cap:
            raise OverLimit(f"{where} {limits.over('chunk', size, cap)}")
    if ref.compression not in COMPRESSIONS:
        raise McapDamage(f"damaged {where}: unsupported compression {ref.compression!r}")
    view = memoryview(buf) if isinstance(buf, (bytes, bytearray)) else buf  # no copy of a chunk read already
    data = view[ref.data_at - base : ref.data_at - base + ref.data_len]
    try:
        if ref.compression == "zstd":
            out = _unzstd(data, ref.uncompressed_size, partial=ref.partial)
        elif ref.compression == "lz4":
            out = _unlz4(data, ref.uncompressed_size, partial=ref.partial)
        else:
            out = bytes(data)
    except McapDamage as exc:
        raise type(exc)(f"damaged {where}: {exc}") from None  # OverLimit stays one: the output cap is a limit
    except Exception as exc:  # noqa: BLE001 - zstd and lz4 raise their own kinds
        raise McapDamage(f"damaged {where}: {type(exc).__name__}: {exc}") from None
    if ref.partial:
        return out[: complete_records_end(out)]
    if len(out) != ref.uncompressed_size:
        raise McapDamage(f"damaged {where}: {len(out)} bytes, header says {ref.uncompressed_size}")
    if validate_crc and ref.crc and zlib.crc32(out) != ref.crc:
        raise McapDamage(f"damaged {where}: CRC mismatch")
    return out


def _unzstd(data: Any, size: int, *, partial: bool) -> bytes | bytearray:
    try:
        declared = zstandard.frame_content_size(data)
    except zstandard.ZstdError:
        declared = -1
    if declared == size and not partial:  # one-shot: it allocates the frame's size, checked just above
        return _ZSTD.decompress(data, max_output_size=size)
    return _capped(_ZSTD.stream_reader(data, read_across_frames=True), size, partial=partial)


def _capped(reader: Any, size: int, *, partial: bool) -> bytearray:
    """A stream read into `size` bytes (one more to see it would overrun); a cut stream ends it when partial."""
    out = bytearray(size + 1)
    view, got = memoryview(out), 0
    try:
        while got <= size:
            n = reader.readinto(view[got:])
            if not n:
                break
            got += n
    except zstandard.ZstdError:
        if not partial:
            raise
    finally:
        view.release()
    if got > size:
        raise OverLimit(f"expands past the {size} bytes its header declares")
    del out[got:]
    return out


def _unlz4(data: Any, size: int, *, partial: bool) -> bytes:
    import lz4.frame

    dec = lz4.frame.LZ4FrameDecompressor()
    try:
        out: bytes = dec.decompress(bytes(data), max_length=size + 1)
    except RuntimeError:
        if not partial:
            raise
        return b""  # the first block is cut
    if len(out) > size:
        raise OverLimit(f"expands past the {size} bytes its header declares")
    if not dec.eof and not partial:
        raise McapDamage("lz4 frame ends early")
    return out


def complete_records_end(data: Any) -> int:
    """End of the last complete record of `data` (records cut by the end are dropped)."""
    pos, end = 0, len(data)
    while pos + FRAME.size <= end:
        _op, length = _unpack(FRAME, data, pos)
        if pos + FRAME.size + length > end:
            break
        pos += FRAME.size + length
    return pos


def records(buf: Any, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, offset, body length) of each complete record in buf[start:end]."""
    pos = start
    while pos + FRAME.size <= end:
        opcode, length = _unpack(FRAME, buf, pos)
        if pos + FRAME.size + length > end:
            raise McapDamage(f"record at byte {pos} runs past the end")
        if opcode == 0:  # reserved: zeros, not a record (and 9 bytes each, a bomb's cheapest filler)
            raise McapDamage(f"no record at byte {pos} (opcode 0)")
        yield opcode, pos, length
        pos += FRAME.size + length


def index_entries(buf: Any, offset: int, length: int | None = None) -> np.ndarray:
    """(log time, offset in the chunk) pairs of one MessageIndex record (`length`: the whole record,
    framing included, when known), as an (n, 2) uint64 array; McapDamage when its fields do not fit."""
    (records_len,) = _unpack(_U32, buf, offset + FRAME.size + 2)
    at = offset + FRAME.size + 6
    room = (length if length is not None else FRAME.size + 6 + records_len) - FRAME.size - 6
    if records_len % 16 or records_len > room:
        raise McapDamage(f"message index at byte {offset}: {records_len} bytes of entries in a record of {room}")
    raw = bytes(buf[at : at + records_len])
    if len(raw) != records_len:
        raise McapDamage(f"message index at byte {offset}: runs past the end of the file")
    return np.frombuffer(raw, "<u8").reshape(-1, 2)


_RECORD_HEAD = np.dtype({"names": ["op", "length", "channel"], "formats": ["u1", "<u8", "<u2"],
                         "offsets": [0, 1, FRAME.size], "itemsize": FRAME.size + 2})


def index_fits(data: Any, offsets: np.ndarray, channel_id: int) -> np.ndarray | None:
    """The record lengths of the messages at `offsets` in a chunk's records when every offset
    points at a whole message record of `channel_id`; None when one does not (a lying index)."""
    offsets = np.asarray(offsets).astype(np.int64)  # offsets past 2^63 turn negative: refused below
    n = len(offsets)
    if not n:
        return np.zeros(0, np.int64)
    first, last = int(offsets[0]), int(offsets[-1])
    if n > 1 and last > first and (last - first) % (n - 1) == 0:  # frames: evenly spaced, one strided view
        step = (last - first) // (n - 1)
        if step >= _RECORD_HEAD.itemsize and first >= 0 and last + MESSAGE_DATA_AT <= len(data) \
                and (np.diff(offsets) == step).all():
            def field(at: int, dtype: str) -> np.ndarray:
                return np.ndarray((n,), dtype, buffer=data, offset=first + at, strides=(step,))

            lengths = field(1, "<u8")
            length = int(lengths[0])
            if (lengths == length).all():  # and then each record's opcode and channel
                whole = MESSAGE_HEAD.size <= length and last + FRAME.size + length <= len(data)
                fits = whole and (field(0, "u1") == Op.MESSAGE).all() and (field(FRAME.size, "<u2") == channel_id).all()
                return np.full(n, length, np.int64) if fits else None
    return _fits_one_by_one(data, offsets, channel_id)


def _fits_one_by_one(data: Any, offsets: np.ndarray, channel_id: int) -> np.ndarray | None:
    if int(offsets.min()) < 0 or int(offsets.max()) + MESSAGE_DATA_AT > len(data):
        return None
    u8 = np.frombuffer(data, np.uint8)
    heads = np.ascontiguousarray(u8[offsets[:, None] + np.arange(_RECORD_HEAD.itemsize)]).view(_RECORD_HEAD).reshape(-1)
    lengths = heads["length"]
    if (heads["op"] != Op.MESSAGE).any() or (heads["channel"] != channel_id).any() or (lengths < MESSAGE_HEAD.size).any():
        return None
    if (lengths > len(data)).any():
        return None
    lengths = lengths.astype(np.int64)
    return lengths if (offsets + FRAME.size + lengths <= len(data)).all() else None
