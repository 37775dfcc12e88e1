"""Importing one topic of a foreign log (bag or MCAP) as session files.

    report = import_bag("robot.bag", "out/", BagImportOptions(topic="/skin/pressure"))

The pressure topic becomes the frames (one per message); temperature and proximity topics, at
their own rates, are held sample by sample onto the pressure frames. One session per log, or one
per `split_s` seconds. Nothing is labelled here (`etouch-tools label` adds truth segments).
Every output is written to a temporary file and renamed only when the whole import worked.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.ingest.arrays import FieldPlan, get_path, make_plan
from etouch_tools.ingest.bags import ForeignSource
from etouch_tools.ingest.shaping import PeakTracker, PressureShaper, ShapingOptions, pressure_unit, uncalibrated_note
from etouch_tools.outpath import SESSION_SUFFIX, existing_parts, part_output
from etouch_tools.session.atomic import check_new_output, publish, temp_path
from etouch_tools.session.model import FrameBlock, SkinLayout
from etouch_tools.session.timing import median_rate_hz
from etouch_tools.session.writer import SessionWriter, session_metadata

BLOCK_MESSAGES = 4096
TIME_BASES = ("header", "log")


@dataclass
class BagImportOptions(ShapingOptions):
    topic: str
    field: str | None = None  # path of the array; default: the type's only numeric array
    shape: tuple[int, int] | None = None  # default: a MultiArray's dims or an Image's size
    temperature_topic: str | None = None  # "TOPIC" or "TOPIC:FIELD"
    proximity_topic: str | None = None
    time_base: str | None = None  # header | log; default: header when the message has one
    split_s: float | None = None
    sensor_model: str | None = None


@dataclass
class BagImportReport:
    source: str
    sessions: list[str] = field(default_factory=list)
    frames: int = 0
    duration_s: float = 0.0
    time_base: str = ""
    shape: tuple[int, int] = (0, 0)
    notes: list[str] = field(default_factory=list)
    damage: str = ""  # what of the source could not be read (a cut ROS 1 bag); '' when whole


def import_bag(source: Path | str, out_dir: Path | str, options: BagImportOptions, *,
               overwrite: bool = False) -> BagImportReport:
    """Import `options.topic` of SOURCE into OUT_DIR/<name>.mcap (or <name>-NNN.mcap when split).

    An existing output (any <name>-NNN.mcap when split) is refused before any work unless
    `overwrite`; then the new sessions replace it and split parts the new import did not write
    are removed, so OUT_DIR holds this import's sessions only."""
    source, out_dir = Path(source), Path(out_dir)
    _check_outputs(out_dir, output_stem(source), split=options.split_s is not None, overwrite=overwrite)
    if options.split_s is not None and not (np.isfinite(options.split_s) and options.split_s > 0):
        raise InvalidDataError(f"--split-s must be a positive number of seconds; got {options.split_s}")
    if options.time_base not in (None, *TIME_BASES):
        raise InvalidDataError(f"--time must be one of {', '.join(TIME_BASES)}; got {options.time_base!r}")
    options.shaping().check()
    _check_distinct_topics(options)
    beside = next(p for p in (out_dir, *out_dir.absolute().parents) if p.is_dir())  # the output's nearest folder
    with ForeignSource(source, temp_dir=beside) as src:  # a file-compressed bag is decompressed there
        if wk.TOPIC_FRAME in src.topics:
            raise InvalidDataError(f"{source}: already an etouch session (it has {wk.TOPIC_FRAME}); nothing to import")
        info = src.topic(options.topic)
        if info.count == 0:
            raise InvalidDataError(f"{source}: topic {options.topic} holds no messages")
        stream = _Stream(src, options.topic, options.field, options.shape, grid=True)
        time_base = _time_base(src, info.msgtype, options.time_base, options.topic, first=stream.first)
        aux = {name: _channel_series(src, spec, time_base) for name, spec in
               (("temperature", options.temperature_topic), ("proximity", options.proximity_topic)) if spec}
        out_dir.mkdir(parents=True, exist_ok=True)
        sink = _Sessions(out_dir, output_stem(source), source=source, options=options, plan=stream.plan,
                         time_base=time_base, aux=aux, msgtype=info.msgtype, overwrite=overwrite)
        shaper = PressureShaper(options.shaping(), factor=sink.unit_factor)
        try:
            for block in stream.blocks(time_base):
                for shaped in shaper.feed(*block):
                    sink.write(shaped)
            for shaped in shaper.flush():
                sink.write(shaped)
            report = sink.finish()
            report.notes += shaper.notes(sink.unit)
            report.notes += [n for n in [uncalibrated_note(sink.unit, sink.full_scale)] if n]
        finally:
            sink.discard()
        report.damage = src.damage
    return report


def _check_distinct_topics(options: BagImportOptions) -> None:
    """One topic, one role: the same topic as pressure and temperature is a typing slip, not data."""
    roles = {"--topic": options.topic}
    for name, spec in (("--temperature-topic", options.temperature_topic), ("--proximity-topic", options.proximity_topic)):
        if spec:
            topic = spec.partition(":")[0]
            same = next((other for other, t in roles.items() if t == topic), None)
            if same:
                raise InvalidDataError(f"{name} {topic} is also given as {same}; each topic can have one role")
            roles[name] = topic


def _split_parts(out_dir: Path, stem: str) -> list[Path]:
    return existing_parts(out_dir / f"{stem}{SESSION_SUFFIX}")


def _check_outputs(out_dir: Path, stem: str, *, split: bool, overwrite: bool) -> None:
    if not out_dir.is_dir():
        return
    if not split:
        check_new_output(out_dir / f"{stem}.mcap", overwrite=overwrite)
        return
    parts = _split_parts(out_dir, stem)
    if parts and not overwrite:
        more = f" and {len(parts) - 1} more" if len(parts) > 1 else ""
        check_new_output(parts[0], overwrite=False, hint=f"an earlier split import ({parts[0].name}{more}); "
                         "pass --overwrite to replace them")


class _Stream:
    """One topic's messages as (times_ns by base, values) blocks, decoded in bulk."""

    def __init__(self, src: ForeignSource, topic: str, field_path: str | None, shape: tuple[int, int] | None,
                 *, grid: bool) -> None:
        self.src, self.topic = src, topic
        self.msgtype = src.topics[topic].msgtype
        first = next(src.raw_messages(topic), None)
        if first is None:
            raise InvalidDataError(f"{src.path}: no message of {topic} could be read ({src.damage or 'none'})")
        first_raw = bytes(first[1])
        decoded = self._decode(memoryview(first_raw))  # a memoryview: rosbags then returns arrays as views of it
        self.first = decoded
        try:
            self.plan: FieldPlan = make_plan(topic, self.msgtype, decoded, first_raw, field=field_path,
                                             shape=shape, fields_of=src.fields, grid=grid, ros1=src.is_ros1)
        except InvalidDataError as exc:
            raise InvalidDataError(f"{src.path}: {exc}") from None

    def _decode(self, raw: bytes | memoryview) -> object:
        try:
            return self.src.deserialize(raw, self.msgtype)
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on bad bytes
            raise InvalidDataError(f"{self.src.path}: a message of {self.topic} does not decode as {self.msgtype} ({exc})") from None

    def blocks(self, time_base: str) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        times: list[int] = []
        raws: list[bytes] = []
        for t, raw in self.src.raw_messages(self.topic):
            times.append(t)
            raws.append(bytes(raw) if not isinstance(raw, bytes) else raw)
            if len(raws) == BLOCK_MESSAGES:
                yield self._block(times, raws, time_base)
                times, raws = [], []
        if raws:
            yield self._block(times, raws, time_base)

    def _block(self, times: list[int], raws: list[bytes], time_base: str) -> tuple[np.ndarray, np.ndarray]:
        try:
            values = self.plan.decode_block(raws, self._decode)
        except InvalidDataError as exc:  # a message unlike the first (another length, image size)
            text = str(exc)
            raise InvalidDataError(text if text.startswith(str(self.src.path)) else f"{self.src.path}: {text}") from None
        if time_base == "header":
            return self._header_times(raws), values
        return np.asarray(times, np.int64), values

    def _header_times(self, raws: list[bytes]) -> np.ndarray:
        """header.stamp of each message: a fixed offset when the header is the first field."""
        # CDR: 4-byte encapsulation, then sec, nanosec; ROS 1: uint32 seq, then secs, nsecs.
        if all(len(r) >= 12 for r in raws) and _header_first(self.src, self.msgtype):
            table = np.frombuffer(b"".join(r[:12] for r in raws), np.uint8).reshape(-1, 12)
            if self.src.is_ros1 or (table[:, 1] == 1).all():  # little-endian CDR
                sec = np.ascontiguousarray(table[:, 4:8]).view("<i4").reshape(-1).astype(np.int64)
                nsec = np.ascontiguousarray(table[:, 8:12]).view("<u4").reshape(-1).astype(np.int64)
                return sec * 1_000_000_000 + nsec
        stamps = [get_path(self._decode(r), "header.stamp") for r in raws]
        return np.array([int(s.sec) * 1_000_000_000 + int(s.nanosec) for s in stamps], np.int64)


def _header_first(src: ForeignSource, msgtype: str) -> bool:
    fields = src.fields(msgtype)
    return bool(fields) and fields[0][0] == "header" and fields[0][1][1] == "std_msgs/msg/Header"


def _time_base(src: ForeignSource, msgtype: str, wanted: str | None, topic: str, *, first: object) -> str:
    """header when asked, or by default when the message has a header whose stamp is set; else log."""
    has_header = any(name == "header" for name, _ in src.fields(msgtype))
    if wanted == "header" and not has_header:
        raise InvalidDataError(f"{topic}: {msgtype} has no header; use --time log (the time the message was logged)")
    if wanted:
        return wanted
    stamp = getattr(getattr(first, "header", None), "stamp", None)
    stamped = stamp is not None and (int(getattr(stamp, "sec", 0)) or int(getattr(stamp, "nanosec", 0)))
    return "header" if stamped else "log"  # publishers that leave the stamp at 0 are common


def _channel_series(src: ForeignSource, spec: str, time_base: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(times_ns, (n, k) values, topic) of a temperature or proximity topic, read whole."""
    topic, _, field_path = spec.partition(":")
    info = src.topic(topic)
    if info.count == 0:
        raise InvalidDataError(f"{src.path}: topic {topic} holds no messages")
    stream = _Stream(src, topic, field_path or _scalar_default(src, info.msgtype), None, grid=False)
    base = time_base if time_base == "log" or any(n == "header" for n, _ in src.fields(info.msgtype)) else "log"
    parts = list(stream.blocks(base))
    times = np.concatenate([t for t, _ in parts])
    values = np.concatenate([v for _, v in parts])
    bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
    if len(bad):
        raise InvalidDataError(f"{src.path}: {topic} holds NaN or infinite values (message {int(bad[0])}); nothing was written")
    order = np.argsort(times, kind="stable")
    return times[order], values[order], topic


def _scalar_default(src: ForeignSource, msgtype: str) -> str | None:
    """A topic of one reading per message (sensor_msgs/Temperature, Range): its value field."""
    from etouch_tools.ingest.arrays import numeric_fields

    found = numeric_fields(src.fields, msgtype)
    if any(is_array for _, is_array in found):
        return None
    for name in ("temperature", "range", "data", "value"):
        if any(path == name for path, _ in found):
            return name
    return None


class _Sessions:
    """Writes the frames into one session per `split_s`, all renamed into place at the end."""

    def __init__(self, out_dir: Path, stem: str, *, source: Path, options: BagImportOptions, plan: FieldPlan,
                 time_base: str, aux: dict, msgtype: str, overwrite: bool = False) -> None:
        self.out_dir, self.stem, self.source, self.options = out_dir, stem, source, options
        self.overwrite = overwrite
        self.plan, self.time_base, self.aux, self.msgtype = plan, time_base, aux, msgtype
        self.split_ns = int(round(options.split_s * 1e9)) if options.split_s else 0
        self.unit, self.unit_factor = pressure_unit(options.pressure_unit)
        self.full_scale = float(options.pressure_full_scale or plan.full_scale) * self.unit_factor
        self.report = BagImportReport(str(source), time_base=time_base, shape=(plan.shape[0], plan.shape[1]))
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.rate_hz = 0.0
        self.index = -1
        self.part_number = 0
        self.writer: SessionWriter | None = None
        self.parts: list[tuple[Path, Path]] = []  # (temporary, final)
        self.session_frames = 0
        self.session_start_ns = 0
        self.sequence = 0
        self.peaks = PeakTracker()

    def write(self, block: tuple[np.ndarray, np.ndarray]) -> None:
        times, values = block
        self._check(times, values)
        if self.first_ns is None:
            self.first_ns = int(times[0])
            self.rate_hz = median_rate_hz(times)  # the first block's: the layout is written before the rest is read
        session_of = (times - self.first_ns) // self.split_ns if self.split_ns else np.zeros(len(times), np.int64)
        for index in np.unique(session_of):
            rows = np.flatnonzero(session_of == index)
            if index != self.index:
                self._open(int(index), int(times[rows[0]]))
            self._frames(times[rows], values[rows])
        self.last_ns = int(times[-1])

    def _check(self, times: np.ndarray, values: np.ndarray) -> None:
        bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
        if len(bad):
            i = int(bad[0])
            raise InvalidDataError(
                f"{self.source}: {self.options.topic} holds NaN or infinite values (message {self.sequence + i} "
                f"at {times[i] / 1e9:.3f} s); nothing was written"
            )
        previous = self.last_ns if self.last_ns is not None else times[0]
        steps = np.diff(np.concatenate([[previous], times]))
        if (steps < 0).any():
            i = int(np.flatnonzero(steps < 0)[0])
            hint = " use --time log" if self.time_base == "header" else ""
            raise InvalidDataError(
                f"{self.source}: {self.options.topic} {self.time_base} times go backwards at message {self.sequence + i};{hint}"
            )

    def _frames(self, times: np.ndarray, values: np.ndarray) -> None:
        n = len(times)
        rows, cols = self.plan.shape
        block = FrameBlock(
            times.astype(np.int64),
            np.arange(self.sequence, self.sequence + n, dtype=np.uint64),
            np.ascontiguousarray(values, np.float32).reshape(n, rows, cols),
            self._held("temperature", times),
            self._held("proximity", times),
        )
        assert self.writer is not None, "a session is open while frames arrive"
        self.writer.write_frames(block)
        self.peaks.feed(block.pressure_kpa)
        self.sequence += n
        self.session_frames += n

    def _held(self, name: str, times: np.ndarray) -> np.ndarray:
        """The last reading at or before each frame (the first reading before it arrives)."""
        if name not in self.aux:
            return np.zeros((len(times), 0), np.float32)
        aux_times, values, _ = self.aux[name]
        index = np.clip(np.searchsorted(aux_times, times, side="right") - 1, 0, len(aux_times) - 1)
        return np.ascontiguousarray(values[index], np.float32)

    def _layout(self) -> SkinLayout:
        rows, cols = self.plan.shape
        aux_width = {k: v[1].shape[1] for k, v in self.aux.items()}
        return SkinLayout(
            rows=rows, cols=cols, sample_rate_hz=self.rate_hz,
            sensor_model=self.options.sensor_model or f"{self.options.topic} ({self.msgtype})",
            taxel_pitch_mm=0.0,  # unknown
            temperature_names=tuple(f"T{i:02d}" for i in range(aux_width.get("temperature", 0))),
            electrostatic_names=tuple(f"E{i:02d}" for i in range(aux_width.get("proximity", 0))),
            pressure_unit=self.unit,
            pressure_full_scale=self.full_scale,
        )

    def _open(self, index: int, start_ns: int) -> None:
        self._close()
        self.index = index  # of the --split-s window, from 0
        self.part_number = index + 1  # its file's: parts are numbered from 1 (outpath.part_output)
        whole = self.out_dir / f"{self.stem}{SESSION_SUFFIX}"
        final = part_output(whole, self.part_number) if self.split_ns else whole  # part k: the k-th --split-s window
        tmp = temp_path(final)
        self.parts.append((tmp, final))
        self.writer = SessionWriter(tmp)
        self.writer.write_layout(self._layout(), log_time_ns=start_ns)
        self.session_frames, self.session_start_ns = 0, start_ns
        self.peaks = PeakTracker()  # each session file (split part) is a recording with its own scale

    def _close(self) -> None:
        if self.writer is None:
            return
        tmp, final = self.parts[-1]
        aux: dict[str, Any] = {f"{k}_topic": v[2] for k, v in self.aux.items()}
        if self.options.tare_s:
            aux["tare_s"] = str(self.options.tare_s)
        if self.options.invert:
            aux["inverted"] = "true"
        assert self.writer.layout is not None, "written when the session was opened"
        if self.writer.layout.pressure_uncalibrated and (peak := self.peaks.peak(rate_hz=self.rate_hz)) > 0:
            self.writer.write_pressure_peak(peak)  # known only now: the whole recording's, once
        self.writer.write_metadata(wk.METADATA_SESSION, session_metadata(
            session_id=final.stem, source="import", layout=self.writer.layout,
            generator=f"etouch-tools import {__version__}",
            source_file=str(self.source.resolve()), source_size_bytes=str(_size(self.source)),
            topic=self.options.topic, message_type=self.msgtype, field=self.plan.field,
            shape=f"{self.plan.shape[0]}x{self.plan.shape[1]}", time_base=self.time_base,
            split_index=str(self.part_number), split_s=str(self.options.split_s or ""),
            frames=str(self.session_frames), start_time_ns=str(self.session_start_ns), **aux,
        ))
        self.writer.close()
        self.writer = None

    def finish(self) -> BagImportReport:
        self._close()
        for _, final in self.parts:  # all checked before the first is published: none or all
            check_new_output(final, overwrite=self.overwrite)
        stale = set(_split_parts(self.out_dir, self.stem)) if self.split_ns and self.overwrite else set()
        for tmp, final in self.parts:
            publish(tmp, final, overwrite=self.overwrite)
            self.report.sessions.append(str(final))
            stale.discard(final)
        for path in stale:  # parts of an earlier, longer split import
            path.unlink(missing_ok=True)
        self.parts = []
        self.report.frames = self.sequence
        if self.first_ns is not None and self.last_ns is not None:
            self.report.duration_s = (self.last_ns - self.first_ns) / 1e9
        return self.report

    def discard(self) -> None:
        """After a failure: close and remove every temporary file (no half-written output)."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        for tmp, _ in self.parts:
            tmp.unlink(missing_ok=True)


def output_stem(source: Path | str) -> str:
    """NAME of the session NAME.mcap a log is imported as (a bag folder's name, a file's stem)."""
    source = Path(source)
    return source.name if source.is_dir() else source.stem


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir() if p.is_file())
    return path.stat().st_size
