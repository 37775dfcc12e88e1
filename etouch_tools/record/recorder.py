"""The recorder loops: live frames (UDP, serial) or the simulator, into session files."""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import jsonio
from etouch_tools.errors import DeviceError, InvalidDataError
from etouch_tools.record.guard import FrameGuard, Offered
from etouch_tools.record.parts import LiveTap, PartWriter, make_session_metadata
from etouch_tools.record.sources import Arrival, LiveSource
from etouch_tools.record.stats import RecorderStats
from etouch_tools.record.wire import WireFrame
from etouch_tools.session.model import FrameBlock, SkinLayout

POLL_S = 0.1  # longest wait for data; bounds the reaction to Ctrl-C, --duration and flushing
STATUS_INTERVAL_S = 0.5
REORDER_FRAMES = 32  # frames held back to put late packets in order before writing
WRITE_INTERVAL_S = 0.001  # frames in sequence are written at once, but at most this often (a burst in one write)
CLOCK_JUMP_NS = 2_000_000_000  # device time this far from host time: re-anchor the mapping
DURATION_GRACE_S = 0.5  # after --duration of host time, wait this long for frames still in flight

@dataclass
class Status:
    """A snapshot for the live status line."""

    elapsed_s: float
    rate_hz: float
    frames: int
    drops: int
    duplicates: int
    malformed: int
    waiting: bool
    bytes_written: int


@dataclass
class RecordOptions:
    """What every recording takes besides its source: how its parts are cut, and who is told
    (`tap`: the live consumers, see `parts.LiveTap`)."""

    split_s: float | None = None  # start a new part this often
    max_size_bytes: int | None = None  # or when a part reaches this size
    fsync: bool = False
    stop: threading.Event = field(default_factory=threading.Event)
    on_status: Callable[[Status], None] | None = None
    on_note: Callable[[str], None] | None = None  # what the user must know now (the sender pinned)
    tap: LiveTap | None = None

    def part_writer(self, output: Path, layout: SkinLayout, session: dict[str, Any],
                    recorder_info: Callable[[], dict[str, Any]]) -> PartWriter:
        return PartWriter(Path(output), layout, session, split_s=self.split_s, max_size_bytes=self.max_size_bytes,
                          fsync=self.fsync, recorder_info=recorder_info, tap=self.tap)


@dataclass
class RecordResult:
    paths: list[Path]
    frames_written: int
    duration_s: float
    stats: dict[str, Any] = field(default_factory=dict)
    interrupted: bool = False

    @property
    def frames_lost(self) -> int:
        return int(self.stats.get("drops", 0))


MAX_LAYOUT_SIDE = 1024
MAX_LAYOUT_TAXELS = 1 << 16
MAX_LAYOUT_CHANNELS = 1024
MAX_LAYOUT_TEXT = 256
_LAYOUT_NUMBERS = {  # field -> (low, high, low excluded)
    "sample_rate_hz": (0.0, 100_000.0, True),
    "taxel_pitch_mm": (0.0, 1000.0, True),
    "pressure_full_scale": (0.0, 1e6, False),
}


def load_layout(path: Path) -> SkinLayout:
    """`--layout FILE`: a JSON object of SkinLayout fields, or a session file to copy it from;
    every field checked (types, ranges: `check_layout`), one InvalidDataError naming it."""
    if path.suffix == ".mcap":
        from dataclasses import asdict

        from etouch_tools.session.reader import SessionReader

        with SessionReader(path) as reader:
            layout = reader.layout()
        check_layout(asdict(layout), where=str(path))
        return layout
    fields = jsonio.load_file(path, what="layout file")
    if not isinstance(fields, dict):
        raise InvalidDataError(f"{path}: not a layout (a JSON object with rows, cols, sample_rate_hz, sensor_model, ...)")
    check_layout(fields, where=str(path))
    for key in ("temperature_names", "electrostatic_names", "taxel_x_mm", "taxel_y_mm"):
        if key in fields:
            fields[key] = tuple(fields[key])
    return SkinLayout(**fields)


def check_layout(fields: dict[str, Any], *, where: str) -> None:
    """SkinLayout fields from a file: known, of their type and within range (rows, cols 1-1024 and
    at most 65,536 taxels; a rate in (0, 100 kHz]; up to 1024 named channels), else one line."""
    from dataclasses import fields as dataclass_fields

    known = {f.name for f in dataclass_fields(SkinLayout)}
    unknown = sorted(set(fields) - known)
    missing = sorted({"rows", "cols", "sample_rate_hz", "sensor_model"} - set(fields))
    if unknown or missing:
        what = f"unknown field(s) {', '.join(map(str, unknown))}" if unknown else f"missing {', '.join(missing)}"
        raise InvalidDataError(f"{where}: not a layout ({what}; fields: {', '.join(sorted(known))})")

    def bad(name: str, rule: str) -> InvalidDataError:
        shown = repr(fields[name])
        return InvalidDataError(f"{where}: layout field {name} must be {rule}, got {shown if len(shown) <= 60 else shown[:57] + '...'}")

    for name in ("rows", "cols"):
        x = fields[name]
        if isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= MAX_LAYOUT_SIDE:
            raise bad(name, f"an integer in [1, {MAX_LAYOUT_SIDE}]")
    if fields["rows"] * fields["cols"] > MAX_LAYOUT_TAXELS:
        raise bad("cols", f"such that rows x cols <= {MAX_LAYOUT_TAXELS}")
    for name, (lo, hi, open_lo) in _LAYOUT_NUMBERS.items():
        x = fields.get(name, hi)
        ok = not isinstance(x, bool) and isinstance(x, (int, float)) and np.isfinite(x) and (lo < x if open_lo else lo <= x) and x <= hi
        if not ok:
            raise bad(name, f"a finite number in {'(' if open_lo else '['}{lo:g}, {hi:g}]")
    for name in ("sensor_model", "pressure_unit", "temperature_unit", "electrostatic_unit"):
        if name in fields and (not isinstance(fields[name], str) or len(fields[name]) > MAX_LAYOUT_TEXT):
            raise bad(name, f"a string of at most {MAX_LAYOUT_TEXT} characters")
    for name in ("temperature_names", "electrostatic_names"):
        names = fields.get(name, ())
        if (not isinstance(names, (list, tuple)) or len(names) > MAX_LAYOUT_CHANNELS
                or not all(isinstance(n, str) and len(n) <= MAX_LAYOUT_TEXT for n in names)):
            raise bad(name, f"a list of at most {MAX_LAYOUT_CHANNELS} names")
    for name in ("taxel_x_mm", "taxel_y_mm"):
        values = fields.get(name, ())
        ok = isinstance(values, (list, tuple)) and len(values) in (0, fields["rows"] * fields["cols"]) and all(
            not isinstance(v, bool) and isinstance(v, (int, float)) and np.isfinite(v) for v in values)
        if not ok:
            raise bad(name, "empty or one finite number per taxel")


def layout_from_frames(frames: list[WireFrame], *, source_kind: str) -> SkinLayout:
    """A layout from what the device sends: its shape, and its nominal (or measured) rate."""
    first = frames[0]
    rate_hz = first.sample_rate_hz
    if rate_hz <= 0 and len(frames) >= 2:
        ordered = sorted(frames, key=lambda f: f.sequence)
        dt_us = np.diff([f.device_time_us for f in ordered]) / np.maximum(np.diff([f.sequence for f in ordered]), 1)
        rate_hz = float(round(1e6 / np.median(dt_us), 3)) if np.median(dt_us) > 0 else 0.0
    return SkinLayout(
        rows=first.rows,
        cols=first.cols,
        sample_rate_hz=rate_hz,
        sensor_model=f"{source_kind}-device-{first.rows}x{first.cols}",
        temperature_names=tuple(f"T{i:02d}" for i in range(len(first.temperature_c))),
        electrostatic_names=tuple(f"E{i:02d}" for i in range(len(first.electrostatic))),
    )


def frames_to_block(frames: list[WireFrame], log_times_ns: list[int]) -> FrameBlock:
    return FrameBlock(
        np.array(log_times_ns, np.int64),
        np.array([f.sequence for f in frames], np.uint64),
        np.stack([f.pressure_kpa for f in frames]).astype(np.float32, copy=False),
        np.stack([f.temperature_c for f in frames]).astype(np.float32, copy=False),
        np.stack([f.electrostatic for f in frames]).astype(np.float32, copy=False),
    )


class LiveRecorder:
    """Records one live source until stopped, its duration passes, or the device disconnects.

    Log times are the device clock mapped onto host time (anchored at the first frame of each
    device run), so arrival jitter does not enter the file; drift is measured and reported.

    Frames are written (and handed to the live consumers) as soon as they are in sequence: only
    frames behind a gap wait, up to `reorder_frames` frames, for a late packet to fill it, so a
    clean link adds no delay between a frame's arrival and a live decision on it.
    """

    def __init__(
        self,
        source: LiveSource,
        output: Path,
        *,
        source_kind: str,
        options: RecordOptions | None = None,
        layout: SkinLayout | None = None,
        duration_s: float | None = None,
        wait_s: float | None = None,
        reorder_frames: int = REORDER_FRAMES,
        session_extra: dict[str, Any] | None = None,
    ) -> None:
        self.source, self.output, self.source_kind = source, Path(output), source_kind
        self.options = options or RecordOptions()
        self.stop = self.options.stop
        self.fixed_layout = layout
        self.duration_s, self.wait_s = duration_s, wait_s
        self.reorder_frames = reorder_frames
        self.session_extra = session_extra or {}
        self.stats = RecorderStats()
        allowed = getattr(source, "allowed_from", None)
        self.guard = FrameGuard(
            layout_key=None if layout is None else (layout.rows, layout.cols, layout.temperature_count, layout.electrostatic_count),
            pinned=allowed[0] if allowed else None,
        )
        self._notes_told = 0
        self.clock_jumps = 0
        self.parts: PartWriter | None = None
        self._heap: list[tuple[int, int, int, int, WireFrame]] = []  # (run, sequence, log ns, arrival ns, frame)
        self._next: tuple[int, int] | None = None  # (run, sequence) that may be written at once
        self._run = 0
        self._resets_seen = 0
        self._anchor: tuple[int, int] | None = None  # (host ns, device us)
        self._first_log_ns: int | None = None
        self._last_log_ns = 0
        self._end_log_ns: int | None = None
        self._first_mono: float | None = None
        self._done = False
        self._last_arrival_s = 0.0
        self._last_write_s = 0.0

    # -- loop ---------------------------------------------------------------------------------

    def run(self) -> RecordResult:
        from etouch_tools.session import codec

        codec.typestore()  # built now, not while the first frames wait in the socket buffer
        started = time.monotonic()
        last_status, frames_at_status = started, 0
        try:
            while not self.stop.is_set() and not self._done:
                now = time.monotonic()
                if self._first_mono is None and self.wait_s is not None and now - started >= self.wait_s:
                    break
                if self._first_mono is not None and self.duration_s is not None and now - self._first_mono >= self.duration_s + DURATION_GRACE_S:
                    self._drain()  # frames already received but not yet parsed still belong in
                    break
                arrivals = self.source.read(WRITE_INTERVAL_S if self._heap else POLL_S)
                for arrival in arrivals:
                    self._accept(arrival)
                    if self._done:
                        break
                if arrivals:
                    self._last_arrival_s = time.monotonic()
                if self._done or time.monotonic() - self._last_arrival_s >= POLL_S:
                    self._emit(keep=0)  # nothing more is coming for now: a late packet is not waited for
                else:
                    self._emit_in_order()
                if not arrivals and self.parts is not None:
                    self.parts.idle()
                if getattr(self.source, "disconnected", False):
                    break
                now = time.monotonic()
                if self.options.on_status is not None and now - last_status >= STATUS_INTERVAL_S:
                    written = self.stats.frames_written
                    self.options.on_status(self._status(now - started, (written - frames_at_status) / (now - last_status)))
                    last_status, frames_at_status = now, written
        finally:
            for reason in self.guard.finish():
                self.stats.bad_packet(reason)
            self._emit(keep=0)
            if self.parts is not None:
                self.parts.close()
            self.source.close()
        if self.stats.frames_received == 0 and self.wait_s is not None and not self.stop.is_set():
            raise DeviceError(f"{self.source.url}: no frames within {self.wait_s:g} s")
        return RecordResult(
            paths=list(self.parts.paths) if self.parts else [],
            frames_written=self.stats.frames_written,
            duration_s=self._recorded_s(),
            stats=self.stats_dict(),
            interrupted=self.stop.is_set(),
        )

    def _drain(self, limit_s: float = 30.0) -> None:
        """Accept what the source already holds (a backlog at high rates), up to `limit_s`."""
        deadline = time.monotonic() + limit_s
        while not self._done and not self.stop.is_set() and time.monotonic() < deadline:
            arrivals = self.source.read(0.0)
            if not arrivals:
                return
            for arrival in arrivals:
                self._accept(arrival)
                if self._done:
                    break
            self._emit_in_order()

    def stats_dict(self) -> dict[str, Any]:
        out = self.stats.as_dict()
        foreign = getattr(self.source, "foreign", 0)  # dropped unread by the source once a sender is pinned
        if foreign:
            out["malformed"] += foreign
            out["malformed_reasons"]["foreign sender"] = out["malformed_reasons"].get("foreign sender", 0) + foreign
        out.update(clock_jumps=self.clock_jumps, host_overflow=getattr(self.source, "overflowed", 0), source=self.source.url)
        if self.guard.pinned:
            out["sender"] = self.guard.pinned
        if self.guard.confirmed_jumps:
            out["confirmed_jumps"] = self.guard.confirmed_jumps
        return out

    def _status(self, elapsed_s: float, rate_hz: float) -> Status:
        return Status(
            elapsed_s, rate_hz, self.stats.frames_written, self.stats.drops, self.stats.duplicates,
            self.stats.malformed + getattr(self.source, "foreign", 0), self._first_mono is None, self.parts.bytes_written() if self.parts else 0,
        )

    def _recorded_s(self) -> float:
        if self.parts is None or self._first_log_ns is None or not self._last_log_ns:
            return 0.0
        return (self._last_log_ns - self._first_log_ns) / 1e9

    # -- frames -------------------------------------------------------------------------------

    def _accept(self, arrival: Arrival) -> None:
        """One arrival through the guard (record/guard.py): only plausible frames of the pinned
        sender, in step with the run, are taken; every other one is counted by its reason."""
        if arrival.frame is None:
            self.stats.bad_packet(arrival.error)
            return
        taken, refused = self.guard.offer(Offered(arrival.frame, arrival.sender, arrival))
        for reason in refused:
            self.stats.bad_packet(reason)
        self._tell_notes()
        if self.guard.new_run:
            self.guard.new_run = False
            self.stats.new_run()
            self._resets_seen = self.stats.sequence_resets
            self._run += 1
            self._anchor = None
        for offered in taken:
            self._take(offered.item)  # type: ignore[arg-type]
            if self._done:
                return

    def _tell_notes(self) -> None:
        notes = self.guard.notes[self._notes_told:]
        self._notes_told = len(self.guard.notes)
        for note in notes:
            if self.guard.pinned and hasattr(self.source, "pin"):
                self.source.pin(self.guard.pinned)
            if self.options.on_note is not None:
                self.options.on_note(f"{self.source.url}: {note}")

    def _take(self, arrival: Arrival) -> None:
        frame = arrival.frame
        assert frame is not None
        if self._end_log_ns is not None and self._anchor is not None:
            if self._anchor[0] + (frame.device_time_us - self._anchor[1]) * 1000 >= self._end_log_ns:
                self._done = True  # the first frame past --duration ends the recording
                return
        if not self.stats.frame(frame.sequence, device_time_us=frame.device_time_us, host_time_ns=arrival.host_time_ns, host_mono_s=arrival.host_mono_s):
            return
        if self.stats.sequence_resets != self._resets_seen:
            self._resets_seen = self.stats.sequence_resets
            self._run += 1
            self._anchor = None
        if self._anchor is None:
            self._anchor = (arrival.host_time_ns, frame.device_time_us)
        log_ns = self._anchor[0] + (frame.device_time_us - self._anchor[1]) * 1000
        if abs(log_ns - arrival.host_time_ns) > CLOCK_JUMP_NS:
            self.clock_jumps += 1
            self._anchor = (arrival.host_time_ns, frame.device_time_us)
            log_ns = arrival.host_time_ns
        if self._first_log_ns is None:
            self._first_log_ns, self._first_mono = log_ns, arrival.host_mono_s
            if self.duration_s is not None:
                self._end_log_ns = log_ns + int(self.duration_s * 1e9)
        heapq.heappush(self._heap, (self._run, frame.sequence, log_ns, int(arrival.host_mono_s * 1e9), frame))

    def _emit_in_order(self) -> None:
        """Write the frames that continue the sequence at once; frames behind a gap wait, up to
        `reorder_frames` of them, for a late packet to fill it (at the start of a device run, as
        long, for a frame that overtook its predecessors). A frame later than that goes out as
        soon as it comes."""
        overflow = len(self._heap) - self.reorder_frames
        self._write([heapq.heappop(self._heap) for _ in range(max(0, overflow))])
        if self._next is None or time.monotonic() - self._last_write_s < WRITE_INTERVAL_S:
            return
        items = []
        run, seq = self._next
        while self._heap and self._heap[0][:2] <= (run, seq):
            item = heapq.heappop(self._heap)
            seq = max(seq, item[1] + 1) if item[0] == run else seq
            items.append(item)
        self._write(items)

    def _emit(self, *, keep: int) -> None:
        """Write all frames but the `keep` newest, in sequence order."""
        self._write([heapq.heappop(self._heap) for _ in range(max(0, len(self._heap) - keep))])

    def _write(self, items: list[tuple[int, int, int, int, WireFrame]]) -> None:
        if not items:
            return
        self._last_write_s = time.monotonic()
        if self.parts is None:
            self._open_parts(items)
        newest = (items[-1][0], items[-1][1] + 1)
        self._next = newest if self._next is None else max(self._next, newest)
        block = frames_to_block([it[4] for it in items], [it[2] for it in items])
        self.parts.write_frames(block)  # type: ignore[union-attr]
        self.stats.frames_written += len(block)
        self._last_log_ns = max(self._last_log_ns, int(block.log_time_ns.max()))
        if self.options.tap is not None:
            self.options.tap.frames(block, received_mono_ns=np.array([it[3] for it in items], np.int64))

    def _open_parts(self, items: list[tuple[int, int, int, int, WireFrame]]) -> None:
        layout = self.fixed_layout or layout_from_frames([it[4] for it in [*items, *self._heap]], source_kind=self.source_kind)
        session = make_session_metadata(layout=layout, source=self.source.url, generator="etouch-tools record",
                                        seed=None, **self.session_extra)
        self.parts = self.options.part_writer(self.output, layout, session, self.stats_dict)


SIM_PIECE_S = 0.05  # the simulator's frames are handed to the writer in pieces this long


def script_for_duration(script: list[tuple[str, float]], duration_s: float | None) -> list[tuple[str, float]]:
    """The script cut to `duration_s` seconds in total (the last segment shortened)."""
    if duration_s is None:
        return list(script)
    out, left = [], duration_s
    for name, seconds in script:
        if left <= 0:
            break
        out.append((name, min(seconds, left)))
        left -= seconds
    return out


def record_sim(
    output: Path,
    *,
    script: list[tuple[str, float]],
    seed: int,
    options: RecordOptions | None = None,
    layout: SkinLayout | None = None,
    realtime: bool = True,
    duration_s: float | None = None,
    start_time_ns: int | None = None,
) -> RecordResult:
    """Record a scripted synthetic session, paced in real time unless `realtime` is False."""
    from etouch_tools.synth import SkinSimulator

    options = options or RecordOptions()
    stop, on_status, tap = options.stop, options.on_status, options.tap
    layout = layout or SkinLayout.canonical()
    start_ns = time.time_ns() if start_time_ns is None else start_time_ns
    sim = SkinSimulator(seed=seed, layout=layout, start_time_ns=start_ns)
    plan = script_for_duration(script, duration_s)
    session = make_session_metadata(
        layout=layout, source="sim", generator="etouch-tools record --source sim", seed=seed,
        script=",".join(f"{n}:{s:g}" for n, s in plan), realtime=str(realtime).lower(),
    )
    written = {"frames": 0}
    parts = options.part_writer(output, layout, session, lambda: {"frames_written": written["frames"], "source": "sim"})
    started_mono = time.monotonic()
    last_status = started_mono
    last_ns = start_ns
    try:
        for name, seconds in plan:
            if stop.is_set():
                break
            block, label = sim.generate(name, duration_s=seconds)
            if not len(block):
                continue
            piece = max(1, int(round(SIM_PIECE_S * layout.sample_rate_hz)))
            for i in range(0, len(block), piece):
                part = block[i : i + piece]
                if realtime and not _wait_until(started_mono + (int(part.log_time_ns[-1]) - start_ns) / 1e9, stop):
                    break
                if i == 0:
                    parts.begin_label(label)
                parts.write_frames(part)
                written["frames"] += len(part)
                last_ns = int(part.log_time_ns[-1])
                if tap is not None:
                    tap.frames(part, received_mono_ns=None)
                now = time.monotonic()
                if on_status is not None and now - last_status >= STATUS_INTERVAL_S:
                    on_status(Status(now - started_mono, written["frames"] / max(now - started_mono, 1e-9), written["frames"], 0, 0, 0, False, parts.bytes_written()))
                    last_status = now
            if stop.is_set():
                break
            parts.end_label()
    finally:
        parts.end_label(last_ns + parts.frame_period_ns)
        parts.close()
    return RecordResult(
        paths=list(parts.paths), frames_written=written["frames"], duration_s=(last_ns - start_ns) / 1e9,
        stats={"frames_written": written["frames"], "source": "sim"}, interrupted=stop.is_set(),
    )


def _wait_until(deadline_mono: float, stop: threading.Event) -> bool:
    """Sleep until the deadline; False when stopped first."""
    while True:
        left = deadline_mono - time.monotonic()
        if left <= 0:
            return True
        if stop.wait(min(left, POLL_S)):
            return False
