"""Live sources: a UDP socket or a serial port, read in batches of frames with their arrival times."""

from __future__ import annotations

import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol
from urllib.parse import parse_qs, urlparse

from etouch_tools.errors import DeviceError
from etouch_tools.record.wire import MalformedPacket, WireFrame, decode_line, decode_packet

RECV_BUFFER_BYTES = 8 * 1024 * 1024  # the kernel caps it at net.core.rmem_max
MAX_PENDING_BYTES = 256 * 1024 * 1024  # received, not yet parsed: ~15 s of a 64x64 skin at 1 kHz
MAX_BATCH = 2048
POLL_S = 0.1
MAX_LINE_BYTES = 1 << 20


@dataclass
class Arrival:
    """One packet as received: a frame, or the reason it was not one."""

    frame: WireFrame | None
    error: str
    host_time_ns: int
    host_mono_s: float


class LiveSource(Protocol):
    url: str

    def read(self, timeout_s: float) -> list[Arrival]: ...

    def close(self) -> None: ...


@dataclass
class SourceSpec:
    kind: str  # "sim", "udp", "serial"
    url: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200


def parse_source(text: str) -> SourceSpec:
    """`sim`, `udp://HOST:PORT` or `serial:///dev/ttyX?baud=N`."""
    if text == "sim":
        return SourceSpec("sim", "sim")
    parsed = urlparse(text)
    if parsed.scheme == "udp":
        if not parsed.hostname or parsed.port is None:
            raise DeviceError(f"source {text!r}: expected udp://HOST:PORT (e.g. udp://0.0.0.0:5600)")
        return SourceSpec("udp", text, host=parsed.hostname, port=parsed.port)
    if parsed.scheme == "serial":
        if not parsed.path:
            raise DeviceError(f"source {text!r}: expected serial:///dev/ttyX?baud=N")
        query = parse_qs(parsed.query)
        try:
            baud = int(query.get("baud", ["115200"])[0])
        except ValueError:
            raise DeviceError(f"source {text!r}: baud must be an integer") from None
        return SourceSpec("serial", text, device=parsed.path, baud=baud)
    raise DeviceError(f"unknown source {text!r}: use sim, udp://HOST:PORT or serial:///dev/ttyX?baud=N")


def open_source(spec: SourceSpec) -> LiveSource:
    if spec.kind == "udp":
        return UdpSource(spec.host, spec.port)
    if spec.kind == "serial":
        return SerialSource(spec.device, baud=spec.baud)
    raise DeviceError(f"{spec.url} is not a live source")


class UdpSource:
    """Frames from UDP datagrams, one frame per datagram (see `wire`).

    A thread only receives (the kernel releases the GIL while the writer compresses, writes or
    fsyncs), so stalls of the writing side are absorbed in memory instead of overflowing the
    socket buffer; parsing happens in `read`, on the caller's thread.
    """

    def __init__(self, host: str, port: int, *, max_pending_bytes: int = MAX_PENDING_BYTES) -> None:
        self.url = f"udp://{host}:{port}"
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            self._sock.bind((host, port))
        except OSError as exc:
            raise DeviceError(f"{self.url}: cannot listen ({exc.strerror or exc})") from None
        self._sock.setblocking(False)
        self.port = self._sock.getsockname()[1]
        self.max_pending_bytes = max_pending_bytes
        self.overflowed = 0  # datagrams dropped because the writing side fell this far behind
        self._pending: deque[tuple[bytes | None, str, int, float]] = deque()
        self._pending_bytes = 0
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="etouch-udp-receive", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        recv, pending = self._sock.recv, self._pending
        while not self._stop.is_set():
            ready, _, _ = select.select([self._sock], [], [], POLL_S)
            if not ready:
                continue
            for _ in range(MAX_BATCH):
                try:
                    data = recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:  # e.g. ICMP errors surfacing on a UDP socket; not fatal
                    pending.append((None, f"socket error ({exc})", time.time_ns(), time.monotonic()))
                    break
                if self._pending_bytes + len(data) > self.max_pending_bytes:
                    self.overflowed += 1
                    continue
                self._pending_bytes += len(data)
                pending.append((data, "", time.time_ns(), time.monotonic()))
            self._ready.set()

    def read(self, timeout_s: float) -> list[Arrival]:
        if not self._pending:
            self._ready.wait(timeout_s)
        self._ready.clear()
        out: list[Arrival] = []
        pending = self._pending
        for _ in range(4 * MAX_BATCH):
            try:
                data, error, now_ns, now_s = pending.popleft()
            except IndexError:
                break
            if data is None:
                out.append(Arrival(None, error, now_ns, now_s))
                continue
            self._pending_bytes -= len(data)
            try:
                out.append(Arrival(decode_packet(data), "", now_ns, now_s))
            except MalformedPacket as exc:
                out.append(Arrival(None, str(exc), now_ns, now_s))
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._sock.close()


class SerialSource:
    """Frames from a serial port (or pseudo-terminal), one text line each (see `wire`)."""

    def __init__(self, device: str, *, baud: int) -> None:
        import serial

        self.url = f"serial://{device}?baud={baud}"
        try:
            self._port = serial.Serial(device, baudrate=baud, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"{self.url}: cannot open ({exc})") from None
        self._buffer = bytearray()
        self._first_line = True  # the first line may be cut: we joined mid-stream
        self.disconnected = False

    def read(self, timeout_s: float) -> list[Arrival]:
        import serial

        out: list[Arrival] = []
        try:
            ready, _, _ = select.select([self._port.fileno()], [], [], timeout_s)
            if not ready:
                return out
            data = self._port.read(max(self._port.in_waiting, 1))
        except (serial.SerialException, OSError):
            self.disconnected = True
            return out
        now_ns, now_s = time.time_ns(), time.monotonic()
        self._buffer += data
        *lines, rest = self._buffer.split(b"\n")
        self._buffer = bytearray(rest)
        if len(self._buffer) > MAX_LINE_BYTES:
            out.append(Arrival(None, "line too long", now_ns, now_s))
            self._buffer.clear()
        for line in lines:
            first, self._first_line = self._first_line, False
            try:
                frame = decode_line(bytes(line))
            except MalformedPacket as exc:
                if not first:
                    out.append(Arrival(None, str(exc), now_ns, now_s))
                continue
            if frame is not None:
                out.append(Arrival(frame, "", now_ns, now_s))
        return out

    def close(self) -> None:
        self._port.close()
