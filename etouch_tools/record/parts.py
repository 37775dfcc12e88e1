"""The output side of a recording: one session file, or several parts each valid on its own."""

from __future__ import annotations

import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.outpath import part_output
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.session.writer import SessionWriter, session_metadata

_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*([kmgt]?i?b?)?\s*$", re.IGNORECASE)
_UNITS = {"": 1, "b": 1, "k": 10**3, "m": 10**6, "g": 10**9, "t": 10**12, "ki": 2**10, "mi": 2**20, "gi": 2**30, "ti": 2**40}


def parse_size_bytes(text: str) -> int:
    """'200MB', '1.5 GiB', '500k', '1048576' -> bytes."""
    m = _SIZE.match(text)
    if not m:
        raise InvalidDataError(f"cannot read {text!r} as a size (examples: 200MB, 1.5GiB, 500k)")
    unit = (m.group(2) or "").lower().removesuffix("b")
    if unit not in _UNITS:
        raise InvalidDataError(f"unknown size unit in {text!r}")
    size = int(float(m.group(1)) * _UNITS[unit])
    if size < 64 * 1024:
        raise InvalidDataError(f"--max-size {text!r} is below the 64 KiB minimum")
    return size


class LiveTap(Protocol):
    """What a recording tells its live consumers (`etouch_tools.app.fanout.FanOut` is the one).

    Called on the recorder's thread: `part_open` before the first frame of each part (write
    metadata through `parts.writer` here), `frames` after the frames are in the file (it must not
    block), `finish` before the last part closes (consumers post their last messages then).
    Anything a consumer wants in the file later goes through `parts.post`, from any thread.
    """

    def part_open(self, parts: PartWriter) -> None: ...

    def frames(self, block: FrameBlock, *, received_mono_ns: np.ndarray | None) -> None: ...

    def finish(self) -> None: ...


@dataclass
class PartWriter:
    """Writes frames and labels into `path`, or into parts `NAME-001.mcap`, ... when split.

    Every part starts with the layout and the `session`/`label_map` metadata, and ends with the
    `recorder` metadata (what `recorder_info()` returns then), so each part is a whole session.
    The file is created with the first frame, so a device that never sends leaves no file.
    """

    path: Path
    layout: SkinLayout
    session: dict[str, Any]
    split_s: float | None = None
    max_size_bytes: int | None = None
    fsync: bool = False
    recorder_info: Callable[[], dict[str, Any]] = dict
    tap: LiveTap | None = None
    paths: list[Path] = field(default_factory=list)
    frames_written: int = 0
    _writer: SessionWriter | None = None
    _stream: Any = None
    _part_start_ns: int = 0
    _part_frames: int = 0
    _part_end_ns: int = 0
    _active_label: TouchLabel | None = None
    _last_write_mono: float = 0.0
    _dirty: bool = False
    _posted: deque = field(default_factory=deque)  # (topic, data, log_time_ns) from other threads
    _posted_lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def splitting(self) -> bool:
        return self.split_s is not None or self.max_size_bytes is not None

    @property
    def writer(self) -> SessionWriter | None:
        return self._writer

    def bytes_written(self) -> int:
        return sum(p.stat().st_size for p in self.paths if p.exists())

    # -- writing ------------------------------------------------------------------------------

    def write_frames(self, block: FrameBlock) -> None:
        while len(block):
            if self._writer is None:
                self._open(int(block.log_time_ns[0]))
            cut = self._split_index(block)
            if cut == 0:
                self._close_part()
                continue
            head, block = block[:cut], block[cut:]
            self.write_posted()
            self._writer.write_frames(head)  # type: ignore[union-attr]
            self._part_end_ns = int(head.log_time_ns[-1]) + self.frame_period_ns
            self.frames_written += len(head)
            self._part_frames += len(head)
            self._dirty = True
            self._last_write_mono = time.monotonic()
            if self.max_size_bytes is not None and self._stream.tell() >= self.max_size_bytes:
                self._close_part()

    def begin_label(self, label: TouchLabel) -> None:
        """A truth label starts; it is written when it ends (`end_label`) or its part closes,
        clipped to the frames actually in that part, so an interrupted segment is not over-stated."""
        self.end_label()
        self._active_label = label

    def end_label(self, end_time_ns: int | None = None) -> None:
        label, self._active_label = self._active_label, None
        if label is not None:
            self._write_label_clipped(label, label.end_time_ns if end_time_ns is None else end_time_ns)

    def _write_label_clipped(self, label: TouchLabel, end_time_ns: int) -> None:
        if self._writer is None or self._part_frames == 0:
            return
        start = max(label.start_time_ns, self._part_start_ns)
        end = min(end_time_ns, label.end_time_ns, self._part_end_ns)
        if end > start:
            self._writer.write_label(replace(label, start_time_ns=start, end_time_ns=end))

    def post(self, topic: str, data: bytes, *, log_time_ns: int) -> None:
        """A derived message (spikes, class, behaviour) for the file, from any thread: written
        into the current part by the recorder's thread at its next write, idle turn or close."""
        with self._posted_lock:
            self._posted.append((topic, data, log_time_ns))

    def write_posted(self) -> None:
        with self._posted_lock:
            posted, self._posted = self._posted, deque()
        if self._writer is None:
            return
        for topic, data, log_time_ns in posted:
            self._writer.write_raw(topic, data, log_time_ns=log_time_ns)
        if posted:
            self._dirty = True

    def idle(self, *, flush_interval_s: float = 1.0) -> None:
        """Called when no data arrive: still hand buffered frames to the OS within a second."""
        self.write_posted()
        if self._writer is not None and self._dirty and time.monotonic() - self._last_write_mono >= flush_interval_s / 2:
            self._writer.flush()
            self._dirty = False

    def close(self) -> None:
        if self.tap is not None and self._writer is not None:
            self.tap.finish()
        self._close_part()

    # -- parts --------------------------------------------------------------------------------

    def _split_index(self, block: FrameBlock) -> int:
        if self.split_s is None or self._part_frames == 0:
            return len(block)
        end_ns = self._part_start_ns + int(self.split_s * 1e9)
        return int(np.searchsorted(block.log_time_ns, end_ns, side="left"))

    def _open(self, start_ns: int) -> None:
        index = len(self.paths) + 1
        path = part_output(self.path, index) if self.splitting else self.path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(path, "wb")  # noqa: SIM115 - closed in _close_part
        self.paths.append(path)
        self._writer = SessionWriter(self._stream, fsync=self.fsync)
        self._part_start_ns, self._part_frames = start_ns, 0
        meta = dict(self.session)
        if self.splitting:
            meta.update(part_index=str(index), part_of=self.path.name)
        self._writer.write_metadata(wk.METADATA_SESSION, meta)
        self._writer.write_metadata(wk.METADATA_LABEL_MAP, wk.LABEL_MAP)
        self._writer.write_layout(self.layout, log_time_ns=start_ns)
        if self.tap is not None:
            self.tap.part_open(self)
        self._writer.flush()

    @property
    def frame_period_ns(self) -> int:
        return int(round(1e9 / self.layout.sample_rate_hz)) if self.layout.sample_rate_hz > 0 else 0

    def _close_part(self) -> None:
        if self._writer is None:
            return
        self.write_posted()
        if self._active_label is not None:  # the part of a running segment that this part holds
            self._write_label_clipped(self._active_label, self._part_end_ns)
        info = dict(self.recorder_info())
        info.update(part_frames=self._part_frames)
        self._writer.write_metadata(wk.METADATA_RECORDER, info)
        self._writer.close()
        self._stream.close()
        self._writer, self._stream, self._dirty = None, None, False


def make_session_metadata(*, layout: SkinLayout, source: str, generator: str, seed: int | None, **extra: Any) -> dict[str, Any]:
    session_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + f"-{time.time_ns() % 1_000_000:06d}"
    return session_metadata(session_id=session_id, source=source, layout=layout, generator=generator, seed=seed, **extra)
