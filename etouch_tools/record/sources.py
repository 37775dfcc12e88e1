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
from etouch_tools.record.wire import MalformedPacket, WireFrame, decode_line, decode_packet, read_key_file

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
    sender: str = ""  # the host a datagram came from ("" for a serial port)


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
    allowed_from: tuple[str, int | None] | None = None  # udp ?from=HOST[:PORT]: the only sender read
    key: bytes | None = None  # ?key-file=PATH: only frames whose MAC verifies under this key


def parse_source(text: str) -> SourceSpec:
    """`sim`, `udp://HOST:PORT[?from=HOST[:PORT]][&key-file=PATH]` or
    `serial:///dev/ttyX?baud=N[&key-file=PATH]`."""
    if text == "sim":
        return SourceSpec("sim", "sim")
    parsed = urlparse(text)
    if parsed.scheme == "udp":
        if not parsed.hostname or parsed.port is None:
            raise DeviceError(f"source {text!r}: expected udp://HOST:PORT (e.g. udp://0.0.0.0:5600)")
        query = _query(text, parsed.query, allowed=("from", "key-file"))
        return SourceSpec("udp", text, host=parsed.hostname, port=parsed.port, allowed_from=_allowed_from(text, query),
                          key=_key(text, query))
    if parsed.scheme == "serial":
        if not parsed.path:
            raise DeviceError(f"source {text!r}: expected serial:///dev/ttyX?baud=N")
        query = _query(text, parsed.query, allowed=("baud", "key-file"))
        try:
            baud = int(query.get("baud", ["115200"])[0])
        except ValueError:
            raise DeviceError(f"source {text!r}: baud must be an integer") from None
        return SourceSpec("serial", text, device=parsed.path, baud=baud, key=_key(text, query))
    raise DeviceError(f"unknown source {text!r}: use sim, udp://HOST:PORT or serial:///dev/ttyX?baud=N")


def _query(text: str, query: str, *, allowed: tuple[str, ...]) -> dict[str, list[str]]:
    values = parse_qs(query, keep_blank_values=True)
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise DeviceError(f"source {text!r}: unknown option(s) {', '.join(unknown)} (known: {', '.join(allowed)})")
    return values


def _key(text: str, values: dict[str, list[str]]) -> bytes | None:
    if "key-file" not in values:
        return None
    path = values["key-file"][-1]
    try:
        return read_key_file(path)
    except OSError as exc:
        raise DeviceError(f"source {text!r}: key file {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise DeviceError(f"source {text!r}: key file {path}: {exc}") from None


def _allowed_from(text: str, values: dict[str, list[str]]) -> tuple[str, int | None] | None:
    """`from=10.0.0.7` or `from=10.0.0.7:40000` -> (address, port or None); the host is resolved
    once, now (datagrams carry addresses, not names)."""
    if "from" not in values:
        return None
    raw = values["from"][-1]
    host, sep, port_text = raw.rpartition(":")
    if not sep:
        host, port_text = raw, ""
    try:
        port = int(port_text) if port_text else None
        if port is not None and not 0 < port < 65536:
            raise ValueError
        address = socket.gethostbyname(host) if host else ""
    except (ValueError, OSError):
        raise DeviceError(f"source {text!r}: from= must be HOST or HOST:PORT of the device") from None
    if not address:
        raise DeviceError(f"source {text!r}: from= must be HOST or HOST:PORT of the device")
    return address, port


def open_source(spec: SourceSpec) -> LiveSource:
    if spec.kind == "udp":
        return UdpSource(spec.host, spec.port, allowed_from=spec.allowed_from, key=spec.key)
    if spec.kind == "serial":
        return SerialSource(spec.device, baud=spec.baud, key=spec.key)
    raise DeviceError(f"{spec.url} is not a live source")


class UdpSource:
    """Frames from UDP datagrams, one frame per datagram (see `wire`).

    A thread only receives (the kernel releases the GIL while the writer compresses, writes or
    fsyncs), so stalls of the writing side are absorbed in memory instead of overflowing the
    socket buffer; parsing happens in `read`, on the caller's thread.
    """

    def __init__(self, host: str, port: int, *, max_pending_bytes: int = MAX_PENDING_BYTES,
                 allowed_from: tuple[str, int | None] | None = None, key: bytes | None = None) -> None:
        self.url = f"udp://{host}:{port}"
        self.key = key
        self.allowed_from = allowed_from  # None: every sender (the recorder pins the first that agrees)
        self.foreign = 0  # datagrams from other senders, dropped unread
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
        self._pending: deque[tuple[bytes | None, str, int, float, str]] = deque()
        self._pending_bytes = 0
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="etouch-udp-receive", daemon=True)
        self._thread.start()

    def pin(self, host: str) -> None:
        """From now on read datagrams from `host` only (any port): the recorder locked on to it."""
        if self.allowed_from is None:
            self.allowed_from = (host, None)

    def _receive(self) -> None:
        recv, pending = self._sock.recvfrom, self._pending
        while not self._stop.is_set():
            ready, _, _ = select.select([self._sock], [], [], POLL_S)
            if not ready:
                continue
            for _ in range(MAX_BATCH):
                try:
                    data, address = recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:  # e.g. ICMP errors surfacing on a UDP socket; not fatal
                    pending.append((None, f"socket error ({exc})", time.time_ns(), time.monotonic(), ""))
                    break
                allowed = self.allowed_from
                if allowed is not None and (address[0] != allowed[0] or allowed[1] not in (None, address[1])):
                    self.foreign += 1  # a stranger's datagram: counted, never parsed or queued
                    continue
                if self._pending_bytes + len(data) > self.max_pending_bytes:
                    self.overflowed += 1
                    continue
                self._pending_bytes += len(data)
                pending.append((data, "", time.time_ns(), time.monotonic(), address[0]))
            self._ready.set()

    def read(self, timeout_s: float) -> list[Arrival]:
        if not self._pending:
            self._ready.wait(timeout_s)
        self._ready.clear()
        out: list[Arrival] = []
        pending = self._pending
        for _ in range(4 * MAX_BATCH):
            try:
                data, error, now_ns, now_s, sender = pending.popleft()
            except IndexError:
                break
            if data is None:
                out.append(Arrival(None, error, now_ns, now_s, sender))
                continue
            self._pending_bytes -= len(data)
            try:
                out.append(Arrival(decode_packet(data, key=self.key), "", now_ns, now_s, sender))
            except MalformedPacket as exc:
                out.append(Arrival(None, str(exc), now_ns, now_s, sender))
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._sock.close()


class SerialSource:
    """Frames from a serial port (or pseudo-terminal), one text line each (see `wire`)."""

    def __init__(self, device: str, *, baud: int, key: bytes | None = None) -> None:
        import serial

        self.key = key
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
                frame = decode_line(bytes(line), key=self.key)
            except MalformedPacket as exc:
                if not first:
                    out.append(Arrival(None, str(exc), now_ns, now_s))
                continue
            if frame is not None:
                out.append(Arrival(frame, "", now_ns, now_s))
        return out

    def close(self) -> None:
        self._port.close()
