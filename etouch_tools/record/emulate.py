"""A software e-skin device: streams the simulator over UDP or a serial line, at its real rate,
optionally with faults (dropped, duplicated, reordered and malformed packets, a pause, clock drift)."""

from __future__ import annotations

import itertools
import json
import os
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.config import option
from etouch_tools.errors import DeviceError, InvalidDataError
from etouch_tools.record.wire import WireFrame, encode_base64_line, encode_line, encode_packet
from etouch_tools.session.model import SkinLayout

if TYPE_CHECKING:
    from etouch_tools.record.commands import Command

DEFAULT_SCRIPT = "neutral:5,stress:5,comfort:5,affection:5"
CLEAN_EDGE_FRAMES = 5  # the first and last frames are never faulted, so every fault is visible
BOOT_TIME_US = 12_345_678  # the emulated device was switched on this long before it streams
MAX_CATCH_UP_FRAMES = 256  # frames sent in one go when the emulator falls behind


@dataclass(frozen=True)
class DeviceConfig:
    """The emulated device's link and stream: `emulate`'s options (its faults are `Faults`')."""

    baud: int = option(115200, "Baud rate for --serial (ignored by pseudo-terminals and USB CDC).")
    line_format: str = option("text", "Serial line format: text ($ETSK) or base64 ($ETSB, a UDP packet).")
    duration_s: float = option(10.0, "Seconds of frames to stream.", min=0.0)
    rate_hz: float = option(wk.CANONICAL_SAMPLE_RATE_HZ, "Frame rate (Hz).", min=0.1)
    grid: str = option(f"{wk.CANONICAL_ROWS}x{wk.CANONICAL_COLS}", "Pressure grid ROWSxCOLS.")
    temperature_channels: int = option(wk.CANONICAL_TEMPERATURE_CHANNELS,
                                       "Temperature channels (degC); 0: a skin without temperature.", min=0, max=1024)
    electrostatic_channels: int = option(wk.CANONICAL_ELECTROSTATIC_CHANNELS,
                                         "Electrostatic proximity channels; 0: a skin without them.", min=0, max=1024)
    seed: int = option(0, "Seed of the synthetic touch and of the faults.")
    script: str = option(DEFAULT_SCRIPT, "Touch classes streamed in a loop, CLASS:SECONDS,...")
    delay_s: float = option(0.0, "Wait this long before the first frame (s); a --pty first waits until a program opens it.",
                            min=0.0)
    first_sequence: int = option(0, "Sequence number of the first frame.", min=0)
    receive_port: int = option(0, "With --receive and --udp: listen for commands on 127.0.0.1:PORT (0: a free port, "
                                  "printed first).", min=0, max=65535)
    receive_linger_s: float = option(2.0, "With --receive: after the last frame, listen until this many seconds pass "
                                          "without a command.", min=0.0)


@dataclass
class Faults:
    """Per-frame fault probabilities (at most one fault per frame), a pause and clock drift."""

    drop: float = option(0.0, "Fault: probability that a frame is never sent.", min=0.0, max=1.0)
    duplicate: float = option(0.0, "Fault: probability that a frame is sent twice.", min=0.0, max=1.0)
    reorder: float = option(0.0, "Fault: probability that a frame is sent after the next one.", min=0.0, max=1.0)
    malformed: float = option(0.0, "Fault: probability that a frame is sent damaged (bad CRC, cut, bad magic).",
                              min=0.0, max=1.0)
    pause_at_s: float | None = option(None, "Fault: the device stalls at this time (s) ...", min=0.0)  # acquires nothing
    pause_s: float = option(0.0, "... for this many seconds (sequence numbers continue without a gap).", min=0.0)
    clock_ppm: float = option(0.0, "Fault: the device clock runs fast by this many ppm.")

    def __post_init__(self) -> None:
        total = self.drop + self.duplicate + self.reorder + self.malformed
        if min(self.drop, self.duplicate, self.reorder, self.malformed) < 0 or total > 1:
            raise InvalidDataError("fault probabilities must be >= 0 and sum to at most 1")


@dataclass
class EmulatorReport:
    """What the emulated device did; a test compares it with what the recorder saw."""

    frames_acquired: int = 0
    packets_sent: int = 0
    dropped: list[int] = field(default_factory=list)
    malformed: list[int] = field(default_factory=list)  # frames that went out damaged (so lost)
    duplicated: list[int] = field(default_factory=list)
    reordered: list[int] = field(default_factory=list)
    undelivered: list[int] = field(default_factory=list)  # the serial buffer was full
    paused_s: float = 0.0
    first_sequence: int = 0
    last_sequence: int = -1
    rate_hz: float = 0.0
    late_s: float = 0.0  # how far behind schedule the emulator fell at worst
    send_wall_s: float = 0.0  # from the first frame to the last send
    # --receive: the robot's side of the loop
    commands_from: str = ""  # where commands were received
    commands: list[dict] = field(default_factory=list)  # each with the robot's receive_time_ns / receive_mono_ns
    commands_malformed: int = 0
    frame_sent_mono_ns: list[int] = field(default_factory=list)  # per frame acquired (index = sequence - first)

    def to_json(self) -> str:
        return json.dumps(asdict(self))


def parse_grid(text: str) -> tuple[int, int]:
    try:
        rows, cols = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InvalidDataError(f"--grid {text!r}: expected ROWSxCOLS, e.g. 12x12") from None
    if not (1 <= rows <= 1024 and 1 <= cols <= 1024):
        raise InvalidDataError(f"--grid {text!r}: rows and cols must be 1..1024")
    return rows, cols


def device_layout(rows: int, cols: int, *, rate_hz: float, temperature_channels: int = wk.CANONICAL_TEMPERATURE_CHANNELS,
                  electrostatic_channels: int = wk.CANONICAL_ELECTROSTATIC_CHANNELS) -> SkinLayout:
    """The emulated skin: the canonical one, or a grid of another size and other channel strips
    (0 channels: a skin without that modality, e.g. a pressure-only robot)."""
    from dataclasses import replace

    if not (0 <= temperature_channels <= 1024 and 0 <= electrostatic_channels <= 1024):
        raise InvalidDataError("--temperature-channels and --electrostatic-channels must be 0..1024")
    base = SkinLayout.canonical(sensor_model=f"etouch-emulator-{rows}x{cols}")
    return replace(base, rows=rows, cols=cols, sample_rate_hz=rate_hz,
                   temperature_names=tuple(f"T{i:02d}" for i in range(temperature_channels)),
                   electrostatic_names=tuple(f"E{i:02d}" for i in range(electrostatic_channels)))


def frame_source(layout: SkinLayout, *, seed: int, script: str, loop_s: float | None) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Endless (pressure, temperature, electrostatic) rows from the simulator, cycling the script.

    With `loop_s`, only that many seconds are simulated once and then repeated (cheap at high rates).
    """
    from etouch_tools.synth import SkinSimulator, parse_script

    sim = SkinSimulator(seed=seed, layout=layout, start_time_ns=0)
    segments = parse_script(script)
    if loop_s is not None:
        blocks, left = [], loop_s
        for name, seconds in segments * int(1 + loop_s // max(sum(s for _, s in segments), 1e-9)):
            if left <= 0:
                break
            block, _ = sim.generate(name, duration_s=min(seconds, left))
            blocks.append(block)
            left -= seconds
        while True:
            for block in blocks:
                yield from zip(block.pressure_kpa, block.temperature_c, block.electrostatic)
    while True:
        for name, seconds in segments:
            block, _ = sim.generate(name, duration_s=seconds)
            yield from zip(block.pressure_kpa, block.temperature_c, block.electrostatic)


class Emulator:
    """Streams frames to `send(bytes) -> bool` (False: the link refused it)."""

    def __init__(
        self,
        send: Callable[[bytes], bool],
        *,
        layout: SkinLayout,
        duration_s: float,
        seed: int = DeviceConfig.seed,
        faults: Faults | None = None,
        encode: Callable[[WireFrame], bytes] | None = None,
        script: str = DeviceConfig.script,
        loop_s: float | None = None,
        first_sequence: int = DeviceConfig.first_sequence,
        stop: threading.Event | None = None,
        damage_fn: Callable[[bytes, np.random.Generator], bytes] | None = None,
        keep_send_times: bool = False,
    ) -> None:
        self.send, self.layout, self.duration_s = send, layout, duration_s
        self.damage_fn = damage_fn or damage
        self.faults = faults or Faults()
        self.encode = encode or udp_packet
        self.rng = np.random.default_rng(seed)
        frames = frame_source(layout, seed=seed, script=script, loop_s=loop_s)
        first = next(frames)  # simulate the first stretch now, not on the clock
        self.frames = itertools.chain([first], frames)
        self.first_sequence = first_sequence
        self.stop = stop or threading.Event()
        self.report = EmulatorReport(first_sequence=first_sequence, rate_hz=layout.sample_rate_hz)
        self.keep_send_times = keep_send_times

    def total_frames(self) -> int:
        return int(round(self.duration_s * self.layout.sample_rate_hz))

    def run(self) -> EmulatorReport:
        rate, total, f = self.layout.sample_rate_hz, self.total_frames(), self.faults
        pause_frame = None if f.pause_at_s is None else int(f.pause_at_s * rate)
        held: tuple[int, bytes] | None = None
        t0 = time.monotonic()
        for k in range(total):
            paused = f.pause_s if pause_frame is not None and k >= pause_frame else 0.0
            acq_s = k / rate + paused
            if not self._wait(t0 + acq_s):
                break
            self.report.late_s = max(self.report.late_s, time.monotonic() - (t0 + acq_s))
            seq = self.first_sequence + k
            pressure, temperature, electrostatic = next(self.frames)
            device_us = BOOT_TIME_US + int(round(acq_s * 1e6 * (1 + f.clock_ppm * 1e-6)))
            frame = WireFrame(seq, device_us, self.layout.rows, self.layout.cols, rate, pressure, temperature, electrostatic)
            data = self.encode(frame)
            self.report.frames_acquired += 1
            self.report.last_sequence = seq
            self.report.paused_s = paused
            fault = self._fault(k, total)
            sent_mono_ns = -1  # faulted: no clean send time
            if fault == "drop":
                self.report.dropped.append(seq)
            elif fault == "malformed":
                self.report.malformed.append(seq)
                self._put(seq, self.damage_fn(data, self.rng))
            elif fault == "reorder" and held is None:
                self.report.reordered.append(seq)
                held = (seq, data)
            else:
                sent_mono_ns = time.monotonic_ns()  # before: the receiver may take the CPU as it arrives
                self._put(seq, data)
                if fault == "duplicate":
                    self.report.duplicated.append(seq)
                    self._put(seq, data)
                if held is not None:  # a held frame goes out right after the next intact one
                    self._put(*held)
                    held = None
            if self.keep_send_times:
                self.report.frame_sent_mono_ns.append(sent_mono_ns)
        if held is not None:
            self._put(*held)
        self.report.send_wall_s = time.monotonic() - t0
        return self.report

    def _fault(self, k: int, total: int) -> str:
        if k < CLEAN_EDGE_FRAMES or k >= total - CLEAN_EDGE_FRAMES:
            return ""
        r, f = self.rng.random(), self.faults
        for name, p in (("drop", f.drop), ("duplicate", f.duplicate), ("reorder", f.reorder), ("malformed", f.malformed)):
            if r < p:
                return name
            r -= p
        return ""

    def _put(self, seq: int, data: bytes) -> None:
        if self.send(data):
            self.report.packets_sent += 1
        else:
            self.report.undelivered.append(seq)

    def _wait(self, deadline: float) -> bool:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return True
            if self.stop.wait(min(left, 0.1)):
                return False


def damage(data: bytes, rng: np.random.Generator) -> bytes:
    """A malformed copy: one flipped byte (CRC fails), a cut packet, or a wrong magic."""
    kind = int(rng.integers(3))
    if kind == 0:
        pos = int(rng.integers(len(data)))
        return data[:pos] + bytes([data[pos] ^ 0x5A]) + data[pos + 1 :]
    if kind == 1:
        return data[: int(rng.integers(1, len(data)))]
    return b"XXXX" + data[4:]


def udp_packet(frame: WireFrame, *, key: bytes | None = None) -> bytes:
    return encode_packet(
        sequence=frame.sequence, device_time_us=frame.device_time_us, pressure_kpa=frame.pressure_kpa,
        temperature_c=frame.temperature_c, electrostatic=frame.electrostatic, sample_rate_hz=frame.sample_rate_hz,
        key=key,
    )


def damage_line(data: bytes, rng: np.random.Generator) -> bytes:
    """A malformed serial line that still ends in a newline (so only this line is lost)."""
    body = damage(data.rstrip(b"\n"), rng).replace(b"\n", b"")
    return body + b"\n"


# -- links ---------------------------------------------------------------------------------------


def udp_sender(host: str, port: int) -> tuple[Callable[[bytes], bool], Callable[[], None]]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
    target = (host, port)

    def send(data: bytes) -> bool:
        try:
            sock.sendto(data, target)
            return True
        except OSError:  # e.g. ECONNREFUSED from an earlier ICMP: nobody listens yet
            return False

    return send, sock.close


def fd_sender(fd: int, *, timeout_s: float = 1.0) -> Callable[[bytes], bool]:
    """Write whole lines to a file descriptor (pty master): a line nobody reads within `timeout_s`
    is not sent (as a device with a full buffer); a line once started is always finished, so
    the framing of the next one survives."""

    def send(data: bytes) -> bool:
        view = memoryview(data)
        deadline = time.monotonic() + timeout_s
        while view:
            try:
                n = os.write(fd, view)
                view = view[n:]
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0 and len(view) == len(data):
                    return False
                select.select([], [fd], [], max(left, 0.05))
            except OSError:
                return False
        return True

    return send


def open_pty() -> tuple[int, int, str]:
    """A pseudo-terminal in raw mode: (master fd, slave fd, slave path)."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def wait_for_reader(master: int, *, limit_s: float = 600.0) -> bool:
    """Until a program opens the pty's other end (whose own end the emulator has closed): reading
    the master fails with EIO while nobody holds it, and has nothing to read once someone does."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        try:
            os.read(master, 1)  # the reader writes nothing before it reads frames: no byte is lost here
        except BlockingIOError:
            return True
        except OSError:
            time.sleep(0.05)
            continue
        return True
    return False


def serial_port_sender(device: str, *, baud: int) -> tuple[Callable[[bytes], bool], Callable[[], None]]:
    import serial

    try:
        port = serial.Serial(device, baudrate=baud, write_timeout=0.2)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"{device}: cannot open ({exc})") from None

    def send(data: bytes) -> bool:
        try:
            port.write(data)
            return True
        except (serial.SerialException, OSError):
            return False

    return send, port.close


class CommandReceiver:
    """The robot's ear (`emulate --receive`): commands over UDP (a socket of its own) or back on
    the serial line (the pty master), collected with the robot's own receive times."""

    def __init__(self, *, udp: tuple[str, int] | None = None, fd: int | None = None) -> None:
        from etouch_tools.record.commands import LineSplitter, decode_command, decode_command_line

        self._stop = threading.Event()
        self.received: list = []
        self._sock: socket.socket | None
        self._fd: int | None  # None: nothing to receive on
        self._decode: Callable[[bytes], Command | None]
        if udp is not None:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self._sock.bind(udp)
            except OSError as exc:
                raise DeviceError(f"--receive-port {udp[1]}: cannot listen ({exc.strerror or exc})") from None
            self.url = f"udp://{udp[0]}:{self._sock.getsockname()[1]}"
            self._fd, self._decode, self._lines = self._sock.fileno(), decode_command, None
        else:
            self._sock, self._fd, self.url = None, fd, "the serial line"
            self._decode, self._lines = decode_command_line, LineSplitter()
        self._thread = threading.Thread(target=self._run, name="etouch-robot-receive", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self._sock.getsockname()[1] if self._sock is not None else 0

    def _run(self) -> None:
        from etouch_tools.record.commands import received

        fd = self._fd
        if fd is None:
            return
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.05)
            if not ready:
                continue
            try:
                data = self._sock.recv(65536) if self._sock is not None else os.read(fd, 65536)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:  # the line closed
                return
            for item in ([data] if self._lines is None else self._lines.feed(data)):
                got = received(self._decode, item)
                if got.command is not None or got.error:
                    self.received.append(got)

    def wait_quiet(self, quiet_s: float, *, limit_s: float = 30.0) -> None:
        """Keep listening until `quiet_s` passed without a command (the recorder's last decisions)."""
        deadline = time.monotonic() + limit_s
        seen, last_change = len(self.received), time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - last_change < quiet_s:
            time.sleep(0.05)
            if len(self.received) != seen:
                seen, last_change = len(self.received), time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        if self._sock is not None:
            self._sock.close()

    def fill(self, report: EmulatorReport) -> None:
        report.commands_from = self.url
        for got in self.received:
            if got.command is None:
                report.commands_malformed += 1
            else:
                report.commands.append({**got.command.to_json(), "receive_time_ns": got.receive_time_ns,
                                        "receive_mono_ns": got.receive_mono_ns})


def line_encoder(line_format: str, *, key: bytes | None = None) -> Callable[[WireFrame], bytes]:
    if line_format == "text":
        if key is not None:
            raise InvalidDataError("--key-file signs UDP packets: use --udp, or --line-format base64")
        return encode_line
    if line_format == "base64":
        return lambda frame: encode_base64_line(udp_packet(frame, key=key))
    raise InvalidDataError(f"unknown line format {line_format!r}: use text or base64")


# -- the device: a link opened, the stream run, everything closed (the `emulate` command) --------


@dataclass
class Link:
    """An open link the emulator streams to: where, how frames are encoded and damaged, the robot's
    receiver (--receive), and what closes it, in order."""

    send: Callable[[bytes], bool]
    name: str  # udp://HOST:PORT, the pty's path or the serial device
    encode: Callable[[WireFrame], bytes] | None = None  # None: UDP packets
    damage_fn: Callable[[bytes, np.random.Generator], bytes] | None = None
    receiver: CommandReceiver | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self, linger_s: float) -> None:
        """Stop receiving (after `linger_s` quiet seconds) and close the link."""
        try:
            if self.receiver is not None:
                try:
                    self.receiver.wait_quiet(linger_s)
                except KeyboardInterrupt:
                    pass
                self.receiver.close()
        finally:
            for close in self.closers:
                close()


def read_key(key_file: Path | str) -> bytes:
    """The shared key packets are signed with (--key-file), or one line naming the file."""
    from etouch_tools.record.wire import read_key_file

    try:
        return read_key_file(str(key_file))
    except (OSError, ValueError) as exc:
        raise InvalidDataError(f"--key-file {key_file}: {getattr(exc, 'strerror', None) or exc}") from None


def open_link(device: DeviceConfig, *, udp: str | None = None, pty: bool = False, serial_device: str | None = None,
              key: bytes | None = None, receive: bool = False, on_line: Callable[[str], None] = lambda line: None,
              say: Callable[[str], None] = lambda line: None) -> Link:
    """Exactly one of `udp` (HOST:PORT), `pty` (a pseudo-terminal; waits until a program opens it)
    or `serial_device`. `on_line` gets what a script needs first (the commands' URL, the pty's
    path), `say` the status for a person."""
    if sum((udp is not None, pty, serial_device is not None)) != 1:
        raise InvalidDataError("choose exactly one link: --udp HOST:PORT, --pty or --serial DEVICE")
    if receive and serial_device is not None:
        raise InvalidDataError("--receive works with --udp or --pty")
    if udp is not None:
        return _udp_link(udp, device, key=key, receive=receive, on_line=on_line)
    encode = line_encoder(device.line_format, key=key)
    if not pty:
        send, close = serial_port_sender(str(serial_device), baud=device.baud)
        return Link(send, str(serial_device), encode, damage_line, closers=[close])
    master, slave, path = open_pty()
    os.close(slave)  # the reader's end: its opening is what the emulator waits for
    # let the reader drain the last lines: closing a pty master discards what is unread
    link = Link(fd_sender(master), path, encode, damage_line, closers=[lambda: time.sleep(1.0), lambda: os.close(master)])
    on_line(f"serial device: {path}")
    say(f"waiting for a program to open {path} ...")
    if not wait_for_reader(master):
        link.close(0.0)
        raise InvalidDataError(f"{path}: nobody opened it within 10 minutes")
    link.receiver = CommandReceiver(fd=master) if receive else None
    return link


def _udp_link(udp: str, device: DeviceConfig, *, key: bytes | None, receive: bool,
              on_line: Callable[[str], None]) -> Link:
    from functools import partial

    host, _, port = udp.rpartition(":")
    if not host or not port.isdigit():
        raise InvalidDataError(f"--udp {udp!r}: expected HOST:PORT")
    receiver = None
    if receive:
        receiver = CommandReceiver(udp=("127.0.0.1", device.receive_port))
        on_line(f"commands: {receiver.url}")
    send, close = udp_sender(host, int(port))
    encode = partial(udp_packet, key=key) if key is not None else None
    return Link(send, f"udp://{host}:{port}", encode, receiver=receiver, closers=[close])


def emulate_device(device: DeviceConfig, faults: Faults | None = None, *, udp: str | None = None, pty: bool = False,
                   serial_device: str | None = None, loop_s: float | None = None, key_file: Path | str | None = None,
                   receive: bool = False, on_line: Callable[[str], None] = lambda line: None,
                   say: Callable[[str], None] = lambda line: None, stop: threading.Event | None = None) -> EmulatorReport:
    """Stream the synthetic skin like a device over one link (`open_link`), at its real rate, and
    report what was sent (and, with `receive`, every command received). Ctrl-C ends the stream
    early: the report then tells what was sent so far."""
    rows, cols = parse_grid(device.grid)
    layout = device_layout(rows, cols, rate_hz=device.rate_hz, temperature_channels=device.temperature_channels,
                           electrostatic_channels=device.electrostatic_channels)
    key = None if key_file is None else read_key(key_file)
    link = open_link(device, udp=udp, pty=pty, serial_device=serial_device, key=key, receive=receive,
                     on_line=on_line, say=say)
    try:
        emulator = Emulator(link.send, layout=layout, duration_s=device.duration_s, seed=device.seed, faults=faults,
                            encode=link.encode, script=device.script, loop_s=loop_s, first_sequence=device.first_sequence,
                            damage_fn=link.damage_fn, keep_send_times=receive, stop=stop)
        say(f"streaming {rows}x{cols} with {device.temperature_channels} temperature and {device.electrostatic_channels} "
            f"electrostatic channels at {device.rate_hz:g} Hz for {device.duration_s:g} s to {link.name}")
        if device.delay_s:
            time.sleep(device.delay_s)
    except BaseException:  # nothing streamed (a Ctrl-C in the delay is an interruption, as before the first frame)
        link.close(0.0)
        raise
    try:
        report = emulator.run()
    except KeyboardInterrupt:  # Ctrl-C: report what was sent so far
        report = emulator.report
    finally:
        link.close(device.receive_linger_s)
    if link.receiver is not None:
        link.receiver.fill(report)
    return report
