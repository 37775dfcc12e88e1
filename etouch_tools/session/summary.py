"""What `info` reports about a session file: channels, timing, drops, labels, metadata."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.timing import IntervalSample


@dataclass
class SessionSummary:
    path: str
    size_bytes: int
    truncated: bool
    channels: dict[str, int]
    channel_types: dict[str, str]
    frames: int = 0
    start_time_ns: int | None = None
    end_time_ns: int | None = None
    duration_s: float = 0.0
    frame_rate_hz: float = 0.0  # the median of the frame intervals (session/timing.py), as the layout's
    sequence_gaps: int = 0  # places where the device counter jumps forward
    dropped_frames: int = 0  # frames missing in those jumps
    duplicate_frames: int = 0
    nonfinite_frames: int = 0
    layout: dict[str, Any] | None = None
    labels: dict[str, float] = field(default_factory=dict)  # class -> seconds labelled
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    annotated: bool = False
    damage: str = ""  # what a scan of a damaged file stopped on
    has_frames: bool = False  # an etouch frame channel: the etouch-specific facts (drops, classify) apply

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def summarize(path: Path | str) -> SessionSummary:
    """Read a whole session file once and describe it. Raises EtouchError on unreadable files."""
    path = Path(path)
    with SessionReader(path) as reader:
        channels = reader.channels(as_written=True)  # what the file holds, in its own names
        summary = SessionSummary(
            path=str(path),
            size_bytes=path.stat().st_size,
            truncated=reader.truncated,
            channels={t: n for t, (_, n) in channels.items()},
            channel_types={t: ty for t, (ty, _) in channels.items()},
            annotated=any(t in reader.topics() for t in wk.ANNOTATED_TOPICS),
            has_frames=wk.TOPIC_FRAME in channels,
        )
        if wk.TOPIC_LAYOUT in channels:
            layout = reader.layout()
            summary.layout = {
                "sensor_model": layout.sensor_model,
                "grid": f"{layout.rows}x{layout.cols}",
                "temperature_channels": layout.temperature_count,
                "electrostatic_channels": layout.electrostatic_count,
                "sample_rate_hz": layout.sample_rate_hz,
                "pressure_unit": layout.pressure_unit,
                "pressure_uncalibrated": layout.pressure_uncalibrated,
                # the recording's peak recorded at import (pressure_scale), in pressure_unit; None: none recorded
                "pressure_peak": layout.pressure_peak if layout.pressure_peak > 0 else None,
            }
        _add_frame_stats(summary, reader)
        for label in reader.labels():
            seconds = (label.end_time_ns - label.start_time_ns) / 1e9
            summary.labels[label.class_name] = summary.labels.get(label.class_name, 0.0) + seconds
        summary.metadata = reader.metadata()
        summary.attachments = sorted(reader.attachments())
        scan = reader.scan
        if reader.data_lost:  # after the frames were read: a scan of an unindexed whole file can meet damage
            summary.truncated = True
            summary.damage = _damage_line(reader.problems()) or scan.reason or (
                f"{scan.chunks_damaged} damaged chunk(s)" if scan.chunks_damaged else "no summary at the end of the file")
    return summary


@dataclass
class FrameStats:
    """The frames of a file counted once (`info`, the sessions table): how many, the device
    counter's jumps and repeats, the first and last log times, the median frame rate."""

    frames: int = 0
    sequence_gaps: int = 0  # places where the device counter jumps forward
    dropped_frames: int = 0  # frames missing in those jumps
    duplicate_frames: int = 0
    nonfinite_frames: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    rate_hz: float = 0.0  # the median of the frame intervals (session/timing.py)


def frame_stats(reader: SessionReader) -> FrameStats:
    """Every frame block of `reader` read once (NaN frames counted, not refused)."""
    stats, prev_seq, intervals = FrameStats(), None, IntervalSample()
    for block in reader.iter_frame_blocks(check_finite=False):
        intervals.add(block.log_time_ns)
        stats.frames += len(block)
        stats.nonfinite_frames += len(block.nonfinite_rows())
        seq = block.sequence.astype(np.int64)
        steps = np.diff(seq if prev_seq is None else np.concatenate([[prev_seq], seq]))
        stats.sequence_gaps += int((steps > 1).sum())
        stats.dropped_frames += int((steps[steps > 1] - 1).sum())
        stats.duplicate_frames += int((steps == 0).sum())
        prev_seq = int(seq[-1])
        stats.first_ns = int(block.log_time_ns[0]) if stats.first_ns is None else stats.first_ns
        stats.last_ns = int(block.log_time_ns[-1])
    stats.rate_hz = intervals.rate_hz() if stats.frames > 1 else 0.0
    return stats


def _add_frame_stats(summary: SessionSummary, reader: SessionReader) -> None:
    stats = frame_stats(reader)
    summary.frames, summary.nonfinite_frames = stats.frames, stats.nonfinite_frames
    summary.sequence_gaps, summary.dropped_frames = stats.sequence_gaps, stats.dropped_frames
    summary.duplicate_frames = stats.duplicate_frames
    if stats.first_ns is None or stats.last_ns is None:
        return
    summary.start_time_ns, summary.end_time_ns = stats.first_ns, stats.last_ns
    if summary.frames > 1:
        span_s = (stats.last_ns - stats.first_ns) / 1e9
        summary.frame_rate_hz = stats.rate_hz
        summary.duration_s = span_s + (1.0 / summary.frame_rate_hz if summary.frame_rate_hz else 0.0)


def _damage_line(problems: list[str], *, shown: int = 3) -> str:
    """The first notes on damage, in one line (each names the record: byte offset, what, which limit)."""
    more = f"; and {len(problems) - shown} more" if len(problems) > shown else ""
    return "; ".join(problems[:shown]) + more
