"""Read limits for foreign logs, and decompression that stops at them.

A bag's declared sizes and its zstd/lz4 frame sizes are written by whoever made the file and may
lie; these limits are checked before allocating, and decompression is streamed with an output cap.
A message or chunk over a limit is damage (one note, the rest read); a whole file over its limit is
refused in one line.

The message and chunk limits are the file layer's (`session.limits`: one home, the same
environment variables and `--max-chunk-mib`); only the bag-specific rules live here.
"""

from __future__ import annotations

from pathlib import Path

from etouch_tools.session import limits

MIB = limits.MIB


def max_message_bytes() -> int:
    """One message decompressed (rosbag2 per-message compression): the file layer's message limit."""
    return limits.current().message_bytes


def max_chunk_bytes() -> int:
    """One chunk decompressed (rosbag's default chunk is 768 KiB): the file layer's chunk limit."""
    return limits.current().chunk_bytes

MAX_DEFINITION_BYTES = 256 << 10  # one message definition, blank and comment lines dropped
FILE_INFLATION = 64  # a file-compressed bag may decompress to 64x its size ...
MIN_FILE_LIMIT_BYTES = 64 * MIB  # ... and at least to this (a temporary file of at most this, for a tiny bag)
_PIECE = 4 * MIB
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


class LimitExceeded(Exception):
    """Data over a read limit (the message says which and by how much)."""


def zstd_bounded(data: bytes | memoryview, *, limit: int, what: str) -> bytes:
    """Decompress one zstd buffer, never holding more than `limit` bytes of output."""
    import zstandard

    if bytes(data[:4]) != ZSTD_MAGIC:
        raise LimitExceeded(f"{what} is not zstd data")
    try:
        declared = zstandard.frame_content_size(bytes(data[:18]))
    except zstandard.ZstdError:
        raise LimitExceeded(f"{what} has a broken zstd frame header") from None
    if declared > limit:
        raise LimitExceeded(f"{what} declares {declared / MIB:,.0f} MiB decompressed, over the {limit / MIB:,.0f} MiB limit")
    try:
        if declared >= 0:  # the library then writes at most the declared size, and fails past it
            return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=declared)
        return _undeclared(bytes(data), limit=limit, what=what)
    except zstandard.ZstdError as exc:
        raise LimitExceeded(f"{what} does not decompress ({' '.join(str(exc).split())[:80]})") from None


def _undeclared(data: bytes, *, limit: int, what: str) -> bytes:
    """A frame without a declared size, fed in pieces small enough that no piece can pass the limit
    (a zstd block holds at most 128 KiB and needs at least 4 bytes: at most 32 KiB out per byte in)."""
    import zstandard

    dobj = zstandard.ZstdDecompressor().decompressobj()
    out = bytearray()
    pos = 0
    while pos < len(data):
        step = max(64, (limit - len(out)) // (32 << 10))
        out += dobj.decompress(data[pos : pos + step])
        pos += step
        if len(out) > limit:
            raise LimitExceeded(f"{what} decompresses to more than the {limit / MIB:,.0f} MiB limit")
        if dobj.eof:
            break
    if not dobj.eof:
        raise LimitExceeded(f"{what} is cut (its zstd frame ends early)")
    return bytes(out)


def zstd_file_bounded(source: Path, target: Path, *, limit: int) -> None:
    """Decompress a zstd file into `target`, stopping (and removing it) past `limit` bytes."""
    import zstandard

    written = 0
    try:
        with source.open("rb") as fin, target.open("wb") as fout:
            reader = zstandard.ZstdDecompressor().stream_reader(fin, read_across_frames=True)
            while piece := reader.read(_PIECE):
                written += len(piece)
                if written > limit:
                    raise LimitExceeded(
                        f"{source.name} decompresses to more than {limit / MIB:,.0f} MiB ({FILE_INFLATION}x its size, "
                        "the limit for a file-compressed bag)"
                    )
                fout.write(piece)
    except zstandard.ZstdError as exc:
        target.unlink(missing_ok=True)
        raise LimitExceeded(f"{source.name} does not decompress ({' '.join(str(exc).split())[:80]})") from None
    except BaseException:
        target.unlink(missing_ok=True)
        raise


def file_limit(path: Path) -> int:
    return max(MIN_FILE_LIMIT_BYTES, FILE_INFLATION * path.stat().st_size)


def lean_definition(text: str) -> str:
    """A .msg definition without blank and comment-only lines (they cost the parser as much as fields)."""
    return "\n".join(line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")) + "\n"
