"""Wire formats of e-skin devices: a binary UDP packet and a line-based serial format.

UDP packet (version 1), all little-endian, one frame per datagram:

    offset size  field
    0      4     magic  b"ETSK"
    4      1     version = 1
    5      1     flags (0; reserved)
    6      2     header_bytes = 36 (payload starts here; lets later versions grow the header)
    8      8     sequence (uint64), +1 per acquired frame
    16     8     device_time_us (uint64), the device clock at acquisition, microseconds
    24     2     rows (uint16)
    26     2     cols (uint16)
    28     2     temperature_count (uint16)
    30     2     electrostatic_count (uint16)
    32     4     sample_rate_hz (float32), nominal; 0 if unknown
    36     4*n   float32 pressure (rows*cols, row-major, kPa), temperature (degC), electrostatic (0-1)
    (16          with flag bit 0 (FLAG_MAC): HMAC-SHA256 of every byte before it, keyed with the
                 shared key, its first 16 bytes)
    end    4     crc32 (zlib/IEEE 802.3) of every byte before it

The CRC tells a damaged packet from a whole one; it is not authentication (anybody can compute
it). The optional MAC is: a recorder given the key (`?key-file=PATH`) takes only packets whose MAC
verifies (docs/live-recording.md, "Threat model").

Serial: one frame per text line (`\\n`, optional `\\r`), either

    $ETSK,<seq>,<device_time_us>,<rows>,<cols>,<n_temp>,<n_elec>,<rate_hz>,<v1>,...,<vN>*<crc32 8 hex>
    $ETSB,<base64 of a UDP packet>

where the CRC of a `$ETSK` line covers the bytes between `$` and `*`. Lines starting with `#`
are device comments and are ignored; anything else is a malformed line (counted, skipped).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"ETSK"
VERSION = 1
HEADER = struct.Struct("<4sBBHQQHHHHf")
HEADER_BYTES = HEADER.size  # 36
CRC = struct.Struct("<I")
MAX_DATAGRAM_BYTES = 65507  # the largest UDP payload over IPv4
FLAG_MAC = 0x01
MAC_BYTES = 16
MIN_KEY_BYTES = 16
MAX_KEY_FILE_BYTES = 4096
TEXT_PREFIX = b"$ETSK,"
BASE64_PREFIX = b"$ETSB,"


class MalformedPacket(ValueError):
    """A packet or line that is not a valid frame; the reason is the message."""


def check_preamble(magic: bytes, version: int, header_bytes: int, *, magic_expected: bytes, version_expected: int,
                   header_min: int) -> None:
    """The first fields every packet of this project's wire formats (frames, commands) starts with."""
    if magic != magic_expected:
        raise MalformedPacket("bad magic")
    if version != version_expected:
        raise MalformedPacket(f"unsupported version ({version})")
    if header_bytes < header_min:
        raise MalformedPacket(f"bad header ({header_bytes} < {header_min} bytes)")


@dataclass
class WireFrame:
    """One frame as the device sent it."""

    sequence: int
    device_time_us: int
    rows: int
    cols: int
    sample_rate_hz: float
    pressure_kpa: np.ndarray  # (rows, cols) float32
    temperature_c: np.ndarray  # (k,) float32
    electrostatic: np.ndarray  # (m,) float32
    values: np.ndarray | None = None  # all of them, flat, as on the wire (the three above are views of it)

    @property
    def shape_key(self) -> tuple[int, int, int, int]:
        return (self.rows, self.cols, len(self.temperature_c), len(self.electrostatic))


def packet_bytes(rows: int, cols: int, temperature_count: int, electrostatic_count: int, *, mac: bool = False) -> int:
    return HEADER_BYTES + 4 * (rows * cols + temperature_count + electrostatic_count) + MAC_BYTES * mac + CRC.size


def mac_of(key: bytes, data: bytes | memoryview) -> bytes:
    """The packet MAC: HMAC-SHA256 of `data` under `key`, truncated to 16 bytes."""
    return hmac.new(key, data, hashlib.sha256).digest()[:MAC_BYTES]


def read_key_file(path: str) -> bytes:
    """A shared key file: 32+ hex digits, or 16+ raw bytes (a newline at the end is not part of it).
    ValueError saying what is wrong."""
    with open(path, "rb") as f:
        raw = f.read(MAX_KEY_FILE_BYTES + 1)
    if len(raw) > MAX_KEY_FILE_BYTES:
        raise ValueError(f"larger than {MAX_KEY_FILE_BYTES} bytes: not a key file")
    text = raw.strip()
    try:
        key = bytes.fromhex(text.decode("ascii")) if text else b""
    except (UnicodeDecodeError, ValueError):
        key = raw.rstrip(b"\r\n")
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"a key needs at least {MIN_KEY_BYTES} bytes (32 hex digits)")
    return key


def encode_packet(
    *,
    sequence: int,
    device_time_us: int,
    pressure_kpa: np.ndarray,
    temperature_c: np.ndarray,
    electrostatic: np.ndarray,
    sample_rate_hz: float = 0.0,
    key: bytes | None = None,
) -> bytes:
    """One UDP datagram for one frame (with a MAC when `key` is given)."""
    rows, cols = pressure_kpa.shape
    head = HEADER.pack(
        MAGIC, VERSION, FLAG_MAC if key else 0, HEADER_BYTES, sequence, device_time_us, rows, cols,
        len(temperature_c), len(electrostatic), sample_rate_hz,
    )
    body = head + b"".join(
        np.ascontiguousarray(a, "<f4").tobytes() for a in (pressure_kpa, temperature_c, electrostatic)
    )
    if key:
        body += mac_of(key, body)
    if len(body) + CRC.size > MAX_DATAGRAM_BYTES:
        raise ValueError(f"a {rows}x{cols} frame does not fit in one UDP datagram")
    return body + CRC.pack(zlib.crc32(body))


def decode_packet(data: bytes | memoryview, *, key: bytes | None = None) -> WireFrame:
    """Parse one datagram; raises MalformedPacket with the reason. With `key`, only a packet whose
    MAC verifies is a frame ("unauthenticated" otherwise); without, a MAC is skipped unchecked."""
    if len(data) < HEADER_BYTES + CRC.size:
        raise MalformedPacket(f"short packet ({len(data)} bytes)")
    magic, version, flags, header_bytes, seq, dev_us, rows, cols, nt, ne, rate = HEADER.unpack_from(data)
    check_preamble(magic, version, header_bytes, magic_expected=MAGIC, version_expected=VERSION, header_min=HEADER_BYTES)
    n = rows * cols + nt + ne
    mac_bytes = MAC_BYTES if flags & FLAG_MAC else 0
    if len(data) != header_bytes + 4 * n + mac_bytes + CRC.size:
        raise MalformedPacket(f"wrong length ({len(data)} bytes for {rows}x{cols}+{nt}+{ne} values)")
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    if zlib.crc32(memoryview(data)[: len(data) - CRC.size]) != crc:
        raise MalformedPacket("crc mismatch")
    if key is not None:
        signed = len(data) - CRC.size - MAC_BYTES
        if not mac_bytes:
            raise MalformedPacket("unauthenticated (no MAC)")
        if not hmac.compare_digest(bytes(memoryview(data)[signed : signed + MAC_BYTES]), mac_of(key, memoryview(data)[:signed])):
            raise MalformedPacket("unauthenticated (bad MAC)")
    values = np.frombuffer(data, "<f4", count=n, offset=header_bytes)
    p = rows * cols
    return WireFrame(
        seq, dev_us, rows, cols, float(rate),
        values[:p].reshape(rows, cols), values[p : p + nt], values[p + nt :], values,
    )


def encode_line(frame: WireFrame) -> bytes:
    """One `$ETSK` text line (with its newline)."""
    head = (
        f"ETSK,{frame.sequence},{frame.device_time_us},{frame.rows},{frame.cols},"
        f"{len(frame.temperature_c)},{len(frame.electrostatic)},{frame.sample_rate_hz:.9g}"
    )
    values = np.concatenate([frame.pressure_kpa.ravel(), frame.temperature_c, frame.electrostatic])
    body = (head + "," + ",".join(f"{v:.9g}" for v in values.tolist())).encode()
    return b"$" + body + b"*" + f"{zlib.crc32(body):08X}".encode() + b"\n"


def encode_base64_line(packet: bytes) -> bytes:
    """One `$ETSB` line carrying a binary UDP packet."""
    return BASE64_PREFIX + base64.b64encode(packet) + b"\n"


def decode_line(line: bytes, *, key: bytes | None = None) -> WireFrame | None:
    """Parse one serial line; None for comments and blank lines, MalformedPacket otherwise. With
    `key`, only `$ETSB` lines whose packet MAC verifies are frames (text lines carry no MAC)."""
    line = line.rstrip(b"\r\n")
    if not line or line.startswith(b"#"):
        return None
    if line.startswith(BASE64_PREFIX):
        try:
            packet = base64.b64decode(line[len(BASE64_PREFIX) :], validate=True)
        except (binascii.Error, ValueError) as exc:
            raise MalformedPacket(f"bad base64 line ({exc})") from None
        return decode_packet(packet, key=key)
    if not line.startswith(TEXT_PREFIX):
        raise MalformedPacket("unknown line")
    if key is not None:
        raise MalformedPacket("unauthenticated (a text line carries no MAC)")
    body, star, crc_hex = line[1:].rpartition(b"*")
    if not star:
        raise MalformedPacket("no checksum")
    try:
        if int(crc_hex, 16) != zlib.crc32(body):
            raise MalformedPacket("crc mismatch")
        fields = body.split(b",")
        seq, dev_us, rows, cols, nt, ne = (int(f) for f in fields[1:7])
        rate = float(np.float32(fields[7]))
        values = np.array(fields[8:], dtype=np.float32)
    except ValueError as exc:
        if isinstance(exc, MalformedPacket):
            raise
        raise MalformedPacket(f"unparsable field ({exc})") from None
    p = rows * cols
    if len(values) != p + nt + ne:
        raise MalformedPacket(f"wrong length ({len(values)} values for {rows}x{cols}+{nt}+{ne})")
    return WireFrame(seq, dev_us, rows, cols, rate, values[:p].reshape(rows, cols), values[p : p + nt], values[p + nt :], values)
