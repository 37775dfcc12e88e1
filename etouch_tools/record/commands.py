"""Commands back to the robot: the wire format of one decision, and the links that carry it.

Every decision of `record --classify --send URL` goes out as one command packet, the same values
that go into the file (`/etouch/class` and `/etouch/behaviour`, float32 as there). All integers
and floats little-endian (docs/live-recording.md has the table and a C struct):

    offset size  field
    0      4     magic  b"ETCM"
    4      1     version = 1
    5      1     flags (0; reserved)
    6      2     header_bytes = 64 (the probabilities start here)
    8      8     decision (uint64): 0, 1, 2, ... per recording; a gap is a command lost on the way
    16     8     frame_sequence (uint64): the device sequence number of the frame that completed the window
    24     8     window_start_ns (uint64), host clock (UNIX epoch), as in the file
    32     8     window_end_ns (uint64): the decision's log time in the file
    40     1     class_id (uint8): the estimate, an index into the model's classes
    41     1     class_count n (uint8)
    42     1     response_class_id (uint8): the class the behaviour answers (after hysteresis)
    43     1     reserved (0)
    44     4     confidence (float32): probability of class_id
    48     4     response_confidence (float32): smoothed confidence in response_class_id
    52     4     grip_force_n (float32)
    56     4     response_delay_s (float32)
    60     4     interaction_intensity (float32, 0-1)
    64     4n    probabilities (float32[n], the model's class order)
    ...          class name, response class name, response name: each a uint8 length + UTF-8
    end    4     crc32 (zlib/IEEE 802.3) of every byte before it

UDP: one packet per datagram. Serial: one line `$ETCB,<base64 of the packet>\\n`.

The links never block the caller: a command that does not fit (a full serial buffer, a full socket
buffer, nobody listening) is dropped and counted, so a slow or absent robot never holds up the
recording.
"""

from __future__ import annotations

import base64
import binascii
import errno
import os
import select
import socket
import struct
import time
import zlib
from dataclasses import dataclass, field
from typing import Protocol
from urllib.parse import parse_qs, urlparse

import numpy as np

from etouch_tools.errors import DeviceError
from etouch_tools.record.wire import MalformedPacket, check_preamble

MAGIC = b"ETCM"
VERSION = 1
HEADER = struct.Struct("<4sBBHQQQQBBBBfffff")
HEADER_BYTES = HEADER.size  # 64
CRC = struct.Struct("<I")
LINE_PREFIX = b"$ETCB,"
MAX_NAME_BYTES = 255
MAX_CLASSES = 255


@dataclass(frozen=True)
class Command:
    """One decision as the robot receives it."""

    decision: int
    frame_sequence: int
    window_start_ns: int
    window_end_ns: int
    class_id: int
    class_name: str
    confidence: float
    probabilities: tuple[float, ...]
    response_class_id: int
    response_class: str
    response_confidence: float
    response: str  # what the robot answers with (the behaviour map's entry)
    grip_force_n: float
    response_delay_s: float
    interaction_intensity: float

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _f32(value: float) -> float:
    return float(np.float32(value))


class UnsafeCommand(ValueError):
    """A command whose values are outside the limits (a NaN among them): never encoded."""


MAX_RESPONSE_DELAY_S = 60.0


def command_problem(cmd: Command, *, max_grip_force_n: float | None = None) -> str | None:
    """Why `cmd` must not leave (None: it may): every float finite and, as float32 on the wire,
    within its range (grip force in [0, max_grip_force_n], delay in [0, 60] s, intensity,
    confidences and probabilities in [0, 1])."""
    grip_hi = float("inf") if max_grip_force_n is None else float(max_grip_force_n)
    bounds = {
        "grip_force_n": (cmd.grip_force_n, 0.0, grip_hi),
        "response_delay_s": (cmd.response_delay_s, 0.0, MAX_RESPONSE_DELAY_S),
        "interaction_intensity": (cmd.interaction_intensity, 0.0, 1.0),
        "confidence": (cmd.confidence, 0.0, 1.0),
        "response_confidence": (cmd.response_confidence, 0.0, 1.0),
    }
    for name, (value, lo, hi) in bounds.items():
        x = _f32(value)
        if not (np.isfinite(x) and lo <= x <= hi):  # a NaN fails every comparison
            return f"{name} {value!r} outside [{lo:g}, {hi:g}]"
    probs = np.asarray(cmd.probabilities, np.float32)
    if not (np.isfinite(probs).all() and ((probs >= 0) & (probs <= 1)).all()):
        return "probabilities not all in [0, 1]"
    return None


def encode_command(cmd: Command, *, max_grip_force_n: float | None = None) -> bytes:
    """One command packet (a UDP datagram); UnsafeCommand when a value is outside the limits (the
    last check before a command leaves)."""
    n = len(cmd.probabilities)
    if not 1 <= n <= MAX_CLASSES:
        raise ValueError(f"{n} classes: a command carries 1..{MAX_CLASSES}")
    problem = command_problem(cmd, max_grip_force_n=max_grip_force_n)
    if problem:
        raise UnsafeCommand(f"command {cmd.decision} refused: {problem}")
    head = HEADER.pack(
        MAGIC, VERSION, 0, HEADER_BYTES, cmd.decision, cmd.frame_sequence, cmd.window_start_ns, cmd.window_end_ns,
        cmd.class_id, n, cmd.response_class_id, 0, cmd.confidence, cmd.response_confidence, cmd.grip_force_n,
        cmd.response_delay_s, cmd.interaction_intensity,
    )
    body = head + np.asarray(cmd.probabilities, "<f4").tobytes()
    for name in (cmd.class_name, cmd.response_class, cmd.response):
        raw = name.encode()[:MAX_NAME_BYTES]
        body += bytes([len(raw)]) + raw
    return body + CRC.pack(zlib.crc32(body))


def decode_command(data: bytes | memoryview) -> Command:
    """Parse one packet; raises MalformedPacket with the reason."""
    data = bytes(data)
    if len(data) < HEADER_BYTES + CRC.size:
        raise MalformedPacket(f"short command ({len(data)} bytes)")
    (magic, version, _flags, header_bytes, decision, seq, start, end, class_id, n, response_id, _r,
     conf, response_conf, grip, delay, intensity) = HEADER.unpack_from(data)
    check_preamble(magic, version, header_bytes, magic_expected=MAGIC, version_expected=VERSION, header_min=HEADER_BYTES)
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    if zlib.crc32(data[: len(data) - CRC.size]) != crc:
        raise MalformedPacket("crc mismatch")
    pos = header_bytes + 4 * n
    if pos > len(data) - CRC.size:
        raise MalformedPacket(f"wrong length ({len(data)} bytes for {n} classes)")
    probs = tuple(float(v) for v in np.frombuffer(data, "<f4", count=n, offset=header_bytes))
    names = []
    for _ in range(3):
        if pos >= len(data) - CRC.size:
            raise MalformedPacket("names cut short")
        size = data[pos]
        names.append(data[pos + 1 : pos + 1 + size].decode("utf-8", errors="replace"))
        pos += 1 + size
    if pos != len(data) - CRC.size:
        raise MalformedPacket("wrong length (bytes after the names)")
    return Command(decision, seq, start, end, class_id, names[0], conf, probs, response_id, names[1], response_conf,
                   names[2], grip, delay, intensity)


def encode_command_line(packet: bytes) -> bytes:
    return LINE_PREFIX + base64.b64encode(packet) + b"\n"


def decode_command_line(line: bytes) -> Command | None:
    """Parse one serial line; None for blank and `#` comment lines."""
    line = line.rstrip(b"\r\n")
    if not line or line.startswith(b"#"):
        return None
    if not line.startswith(LINE_PREFIX):
        raise MalformedPacket("unknown line")
    try:
        return decode_command(base64.b64decode(line[len(LINE_PREFIX):], validate=True))
    except binascii.Error as exc:
        raise MalformedPacket(f"bad base64 line ({exc})") from None


# -- links -----------------------------------------------------------------------------------------


@dataclass
class LinkStats:
    sent: int = 0
    dropped: int = 0  # not sent: the link's buffer was full or it refused
    refused: int = 0  # of those: nobody listened (ICMP port unreachable) or the port failed
    errors: dict[str, int] = field(default_factory=dict)

    def drop(self, reason: str, *, refused: bool = False) -> None:
        self.dropped += 1
        self.refused += int(refused)
        self.errors[reason] = self.errors.get(reason, 0) + 1


class CommandLink(Protocol):
    url: str
    stats: LinkStats

    def send(self, packet: bytes) -> bool: ...

    def close(self) -> None: ...


@dataclass
class TargetSpec:
    kind: str  # "udp" or "serial"
    url: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200


def parse_target(text: str) -> TargetSpec:
    """`udp://HOST:PORT` or `serial:///dev/ttyX?baud=N`: where commands go."""
    parsed = urlparse(text)
    if parsed.scheme == "udp":
        if not parsed.hostname or parsed.port is None:
            raise DeviceError(f"--send {text!r}: expected udp://HOST:PORT (e.g. udp://192.0.2.7:5601)")
        return TargetSpec("udp", text, host=parsed.hostname, port=parsed.port)
    if parsed.scheme == "serial":
        if not parsed.path:
            raise DeviceError(f"--send {text!r}: expected serial:///dev/ttyX?baud=N")
        try:
            baud = int(parse_qs(parsed.query).get("baud", ["115200"])[0])
        except ValueError:
            raise DeviceError(f"--send {text!r}: baud must be an integer") from None
        return TargetSpec("serial", text, device=parsed.path, baud=baud)
    raise DeviceError(f"--send {text!r}: use udp://HOST:PORT or serial:///dev/ttyX?baud=N")


def open_link(spec: TargetSpec) -> CommandLink:
    return UdpLink(spec.host, spec.port) if spec.kind == "udp" else SerialLink(spec.device, baud=spec.baud)


class UdpLink:
    """Datagrams to the robot from a connected, non-blocking socket: a robot that does not listen
    answers with ICMP port unreachable, which the next send reports (counted as refused)."""

    def __init__(self, host: str, port: int) -> None:
        self.url = f"udp://{host}:{port}"
        self.stats = LinkStats()
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
            self._sock.connect((host, port))
        except OSError as exc:
            raise DeviceError(f"--send {self.url}: cannot send there ({exc.strerror or exc})") from None

    def send(self, packet: bytes) -> bool:
        try:
            self._sock.send(packet)
        except (BlockingIOError, InterruptedError):
            self.stats.drop("socket buffer full")
            return False
        except ConnectionRefusedError:
            self.stats.drop("robot not listening", refused=True)
            return False
        except OSError as exc:
            self.stats.drop(errno.errorcode.get(exc.errno or 0, str(exc)))
            return False
        self.stats.sent += 1
        return True

    def close(self) -> None:
        self._sock.close()


class SerialLink:
    """Lines to the robot on a serial port (or pty), written without blocking.

    A line once started is always finished (so the robot's framing survives); a new command that
    finds the previous one still unwritten, because the port's buffer is full, is dropped.
    """

    def __init__(self, device: str, *, baud: int) -> None:
        import serial

        self.url = f"serial://{device}?baud={baud}"
        self.stats = LinkStats()
        try:
            self._port = serial.Serial(device, baudrate=baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"--send {self.url}: cannot open ({exc})") from None
        self._fd = self._port.fileno()
        os.set_blocking(self._fd, False)
        self._pending = b""

    def _flush_pending(self) -> None:
        while self._pending:
            n = os.write(self._fd, self._pending)
            self._pending = self._pending[n:]

    def send(self, packet: bytes) -> bool:
        try:
            self._flush_pending()
        except BlockingIOError:
            self.stats.drop("serial buffer full")
            return False
        except OSError as exc:
            self.stats.drop(f"port error ({exc.strerror or exc})", refused=True)
            return False
        self._pending = encode_command_line(packet)
        try:
            self._flush_pending()
        except BlockingIOError:
            pass  # the rest goes out before the next command
        except OSError as exc:
            self._pending = b""
            self.stats.drop(f"port error ({exc.strerror or exc})", refused=True)
            return False
        self.stats.sent += 1
        return True

    def finish(self, timeout_s: float = 1.0) -> None:
        """Let the last line out (the caller is done sending)."""
        deadline = time.monotonic() + timeout_s
        while self._pending and time.monotonic() < deadline:
            try:
                self._flush_pending()
            except BlockingIOError:
                select.select([], [self._fd], [], 0.05)
            except OSError:
                return

    def close(self) -> None:
        self.finish()
        self._port.close()


# -- the receiving side (the emulated robot) -------------------------------------------------------


@dataclass
class Received:
    """A command as the robot got it, with the robot's own receive time."""

    command: Command | None
    error: str
    receive_time_ns: int  # host clock
    receive_mono_ns: int  # CLOCK_MONOTONIC: comparable with the recorder's on the same machine


class LineSplitter:
    """Bytes from a serial line in, whole lines out."""

    def __init__(self, max_line_bytes: int = 1 << 16) -> None:
        self._buffer = bytearray()
        self.max_line_bytes = max_line_bytes

    def feed(self, data: bytes) -> list[bytes]:
        self._buffer += data
        *lines, rest = self._buffer.split(b"\n")
        self._buffer = bytearray(rest) if len(rest) <= self.max_line_bytes else bytearray()
        return [bytes(line) for line in lines]


def received(decode, data: bytes) -> Received:
    now_ns, mono_ns = time.time_ns(), time.monotonic_ns()
    try:
        return Received(decode(data), "", now_ns, mono_ns)
    except MalformedPacket as exc:
        return Received(None, str(exc), now_ns, mono_ns)
