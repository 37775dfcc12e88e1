"""The view plan: what a session holds decides the blueprint and how frames are logged.

Shared by the file export (`view.export`) and the live viewer (`app.rerun_live`), so both show
the same views; `view.rerun_log` logs them.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from etouch_tools import wellknown as wk
from etouch_tools.errors import EtouchError
from etouch_tools.session.model import SkinLayout
from etouch_tools.session.reader import SessionReader

# What a missing channel means for the view, for the one-line "missing" message.
_ANNOTATED_WHAT = {
    wk.TOPIC_INPUT_SPIKES: "input spikes",
    wk.TOPIC_HIDDEN_SPIKES: "hidden spikes",
    wk.TOPIC_CLASS: "class estimates",
    wk.TOPIC_BEHAVIOUR: "behaviour",
}


@dataclass
class ViewReport:
    """What one export showed, and what the file lacked."""

    path: Path
    recording_id: str
    session_id: str = ""
    frames: int = 0
    duration_s: float = 0.0
    spike_steps: dict[str, int] = field(default_factory=dict)  # layer -> steps shown
    class_windows: int = 0
    decisions: int = 0
    truth_labels: int = 0
    pressure_range: float = 0.0  # top of the heat map's colour scale, in the layout's pressure unit (kPa or raw)
    truncated: bool = False
    missing: list[str] = field(default_factory=list)  # topics the view would show but the file lacks
    notes: list[str] = field(default_factory=list)
    capped: list[str] = field(default_factory=list)  # of the notes: what the view left out (a cap), for the console
    out_path: Path | None = None
    stream: Any = field(default=None, repr=False)  # the open RecordingStream, with keep_open

    def cap(self, note: str) -> None:
        """A note on what a view limit left out: in the info panel and on the console."""
        self.notes.append(note)
        self.capped.append(note)

    def missing_line(self) -> str | None:
        """One line naming what the file lacks, or None when it has everything the view shows."""
        if not self.missing:
            return None
        annotated = [t for t in self.missing if t in wk.ANNOTATED_TOPICS]
        parts = []
        if wk.TOPIC_FRAME in self.missing:
            parts.append(f"no tactile frames ({wk.TOPIC_FRAME})")
        if len(annotated) == len(wk.ANNOTATED_TOPICS):
            hint = "" if wk.TOPIC_FRAME in self.missing else f"; run `etouch-tools classify {self.path}`"
            parts.append(f"no annotated channels ({', '.join(annotated)}){hint}")
        elif annotated:
            parts.append("missing " + ", ".join(f"{_ANNOTATED_WHAT[t]} ({t})" for t in annotated))
        return f"{self.path}: " + "; ".join(parts)


@dataclass
class _Plan:
    """What the file holds, known before anything is logged (it decides the blueprint)."""

    channels: dict[str, tuple[str, int]]
    layout: SkinLayout | None
    metadata: dict[str, dict[str, str]]
    start_ns: int

    def has(self, topic: str) -> bool:
        return self.channels.get(topic, ("", 0))[1] > 0


def recording_id_for(path: Path, session_id: str) -> str:
    """Stable per (file, session): re-exporting gives the same id; two files never share one."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"etouch:{path.resolve()}:{session_id}"))


def views_for(*, layout: SkinLayout | None, has: Callable[[str], bool], info: bool = True) -> dict[str, Any]:
    """Which views the blueprint shows, from the layout and which topics there are."""
    return {
        "frames": has(wk.TOPIC_FRAME),
        "temperature": layout is None or layout.temperature_count > 0,
        "electrostatic": layout is None or layout.electrostatic_count > 0,
        "input_spikes": has(wk.TOPIC_INPUT_SPIKES),
        "hidden_spikes": has(wk.TOPIC_HIDDEN_SPIKES),
        "class": has(wk.TOPIC_CLASS),
        "truth": has(wk.TOPIC_LABEL_TRUTH),
        "behaviour": has(wk.TOPIC_BEHAVIOUR),
        "pressure_unit": layout.pressure_unit if layout is not None else "kPa",  # "raw": uncalibrated counts
        **({} if info else {"info": False}),
    }


def plan_views(plan: _Plan) -> dict[str, Any]:
    """Which views the blueprint shows for a file."""
    return views_for(layout=plan.layout, has=plan.has)


def _plan(reader: SessionReader) -> _Plan:
    channels = reader.channels()
    try:
        layout = reader.layout() if channels.get(wk.TOPIC_LAYOUT, ("", 0))[1] else None
    except EtouchError:
        layout = None
    return _Plan(channels=channels, layout=layout, metadata=reader.metadata(), start_ns=_start_ns(reader, channels))


def _start_ns(reader: SessionReader, channels: dict[str, tuple[str, int]]) -> int:
    """Session start: the first frame, else the layout, else the first message of any topic."""
    for topic in (wk.TOPIC_FRAME, wk.TOPIC_LAYOUT):
        if channels.get(topic, ("", 0))[1]:
            for msg in reader.iter_raw([topic]):
                return msg.log_time_ns
    for msg in reader.iter_raw(None):
        return msg.log_time_ns
    return 0
