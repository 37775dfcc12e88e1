"""Classified session files as tables: one row per decision, one row per session.

Read through `SessionReader` (decoded by `session/codec.py`), so a damaged or foreign file fails
with the reader's one-line error. Times stay integer nanoseconds; `decided_at` / `started_at` are
the same instants typed as UTC timestamps (int ns in `Columns`) so SQL engines can group by day or hour.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date, datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import jsonio
from etouch_tools import wellknown as wk
from etouch_tools.classes import check_class_names
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.summary import FrameStats, frame_stats
from etouch_tools.tables.columns import Columns

# Session-metadata keys that name the robot or device, most specific first; `source` is the fallback.
ROBOT_KEYS = ("robot_id", "device_id", "robot", "device", "source")


@dataclass
class _Classified:
    """What one classified file holds that the tables need."""

    path: Path
    session: dict[str, str]
    provenance: dict[str, Any]
    start_ns: int
    class_names: list[str]
    model_id: str
    estimates: list[Any]  # ClassEstimate messages, decision order
    behaviours: list[Any]  # BehaviourCommand messages, same order
    labels: list[TouchLabel]

    @property
    def session_id(self) -> str:
        return self.session.get("session_id") or self.path.name.split(".")[0]

    @property
    def robot_id(self) -> str:
        return next((self.session[k] for k in ROBOT_KEYS if self.session.get(k)), "")

    @property
    def day(self) -> date:
        return datetime.fromtimestamp(self.start_ns / 1e9, timezone.utc).date()


def _read(path: Path, reader: SessionReader) -> _Classified:
    channels = reader.channels()
    if wk.TOPIC_CLASS not in channels:
        raise InvalidDataError(f"{path}: not classified yet (no {wk.TOPIC_CLASS}); run `etouch-tools classify` first")
    estimates = [m for _, m in reader.decoded(wk.TOPIC_CLASS)]
    behaviours = [m for _, m in reader.decoded(wk.TOPIC_BEHAVIOUR)]
    if len(behaviours) != len(estimates):
        raise InvalidDataError(f"{path}: {len(estimates)} class estimates but {len(behaviours)} behaviour commands")
    provenance = reader.metadata_json(wk.METADATA_PROVENANCE)
    class_names = (list(check_class_names(estimates[0].class_names, where=f"{path}: {wk.TOPIC_CLASS} class names"))
                   if estimates else _card_classes(path, reader))
    layout_times = [m.log_time_ns for m in reader.iter_raw([wk.TOPIC_LAYOUT])]
    start_ns = layout_times[0] if layout_times else (int(estimates[0].window_start_ns) if estimates else 0)
    model_id = str(estimates[0].model_id) if estimates else str(provenance.get("model_id", ""))
    return _Classified(path, reader.metadata().get(wk.METADATA_SESSION, {}), provenance, int(start_ns), class_names,
                       model_id, estimates, behaviours, reader.labels())


def _card_classes(path: Path, reader: SessionReader) -> list[str]:
    """The class names of the model card a classified file carries (a file from elsewhere: checked)."""
    card = reader.attachments().get("model.json")
    if not card:
        return list(wk.EMOTIONS)
    where = f"{path}: attachment model.json"
    data = jsonio.loads(card, where=where)
    if not isinstance(data, dict) or "class_names" not in data:
        raise InvalidDataError(f"{where}: a model card with class_names expected")
    names = data["class_names"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InvalidDataError(f"{where}: class_names must be a list of strings")
    return list(check_class_names(names, where=f"{where}: class_names"))


def _truth_at(labels: list[TouchLabel], times_ns: np.ndarray) -> list[str | None]:
    """The truth label covering each instant (labels do not overlap; the latest start wins)."""
    if not labels:
        return [None] * len(times_ns)
    labels = sorted(labels, key=lambda lab: lab.start_time_ns)
    starts = np.array([lab.start_time_ns for lab in labels], np.int64)
    ends = np.array([lab.end_time_ns for lab in labels], np.int64)
    times_ns = np.asarray(times_ns, np.int64)
    j = np.searchsorted(starts, times_ns, side="right") - 1
    covered = (j >= 0) & (times_ns < ends[np.clip(j, 0, None)])
    names = np.array([lab.class_name for lab in labels] + [None], dtype=object)
    return names[np.where(covered, j, -1)].tolist()


def decision_table(path: Path | str) -> Columns:
    """One row per decision of a classified file (see docs/fleet.md for the columns)."""
    path = Path(path)
    with SessionReader(path) as reader:
        c = _read(path, reader)
    return _decisions(c)


def _decisions(c: _Classified) -> Columns:
    n = len(c.estimates)
    starts = [int(m.window_start_ns) for m in c.estimates]
    ends = [int(m.window_end_ns) for m in c.estimates]
    probs = np.array([np.asarray(m.probabilities, np.float32) for m in c.estimates], np.float32).reshape(n, len(c.class_names))
    t = Columns()
    t.add("session_id", "string", [c.session_id] * n)
    t.add("robot_id", "string", [c.robot_id] * n)
    t.add("date", "date", [c.day] * n)
    t.add("source_file", "string", [c.path.name] * n)
    t.add("decision", "int32", list(range(n)))
    t.add("window_start_ns", "int64", starts)
    t.add("window_end_ns", "int64", ends)
    t.add("decided_at", "timestamp[ns, UTC]", list(ends))
    t.add("t_s", "float64", [(e - c.start_ns) / 1e9 for e in ends])
    t.add("estimate", "string", [str(m.class_name) for m in c.estimates])
    t.add("estimate_id", "int16", [int(m.class_id) for m in c.estimates])
    t.add("confidence", "float32", [float(m.confidence) for m in c.estimates])
    for k, name in enumerate(c.class_names):
        t.add(f"p_{name}", "float32", [float(v) for v in probs[:, k]])
    b = c.behaviours
    t.add("response_class", "string", [str(m.class_name) for m in b])
    t.add("response_confidence", "float32", [float(m.confidence) for m in b])
    t.add("grip_force_n", "float32", [float(m.grip_force_n) for m in b])
    t.add("response_delay_s", "float32", [float(m.response_delay_s) for m in b])
    t.add("interaction_intensity", "float32", [float(m.interaction_intensity) for m in b])
    t.add("response", "string", [str(m.response) for m in b])
    # the last instant the window covers: the newest touch the estimate saw
    t.add("truth", "string", _truth_at(c.labels, np.asarray(ends, np.int64) - 1))
    t.add("model_id", "string", [c.model_id] * n)
    return t


def session_tables(path: Path | str) -> tuple[Columns, Columns]:
    """(decision_table, session_row) of one file, read once."""
    path = Path(path)
    with SessionReader(path) as reader:
        c = _read(path, reader)
        frames = frame_stats(reader)
        truncated = reader.data_lost
    return _decisions(c), _session(c, frames, truncated=truncated)


def session_row(path: Path | str) -> Columns:
    """One row describing a classified session, for `sessions.parquet`."""
    return session_tables(path)[1]


def _session(c: _Classified, frames: FrameStats, *, truncated: bool) -> Columns:
    from etouch_tools.classify.report import class_share, truth_agreement

    ids = np.array([int(m.class_id) for m in c.estimates], np.int64)
    decided = np.array([int(m.window_end_ns) for m in c.estimates], np.int64)
    hop_ns = round(float(c.provenance.get("hop_s", 0)) * 1e9)
    shares = class_share(decided, ids, hop_ns, c.class_names)  # as classify's report gives it
    first_ns, last_ns = frames.first_ns or 0, frames.last_ns or 0
    period_ns = (last_ns - first_ns) / max(1, frames.frames - 1)
    duration_s = (last_ns - first_ns + period_ns) / 1e9 if frames.frames > 1 else 0.0
    window_ns = round(float(c.provenance.get("window_s", 0)) * 1e9)
    agreement, _ = truth_agreement(decided, ids, hop_ns=hop_ns, window_ns=window_ns, labels=c.labels,
                                   class_names=c.class_names) if hop_ns and window_ns else (None, 0.0)
    t = Columns()
    t.add("session_id", "string", [c.session_id])
    t.add("robot_id", "string", [c.robot_id])
    t.add("date", "date", [c.day])
    t.add("source_file", "string", [c.path.name])
    t.add("started_at", "timestamp[ns, UTC]", [c.start_ns])
    t.add("duration_s", "float64", [duration_s])
    t.add("frames", "int64", [frames.frames])
    t.add("dropped_frames", "int64", [frames.dropped_frames])
    t.add("sequence_gaps", "int64", [frames.sequence_gaps])
    t.add("decisions", "int64", [len(ids)])
    t.add("labelled_s", "float64", [sum(lab.end_time_ns - lab.start_time_ns for lab in c.labels) / 1e9])
    t.add("labels", "string", [",".join(sorted({lab.class_name for lab in c.labels}))])
    t.add("model_id", "string", [c.model_id])
    t.add("model_sha256", "string", [str(c.provenance.get("model_sha256", ""))])
    t.add("window_s", "float64", [float(c.provenance.get("window_s", 0.0))])
    t.add("hop_s", "float64", [float(c.provenance.get("hop_s", 0.0))])
    for name in c.class_names:
        t.add(f"share_{name}", "float64", [shares[name]])
    t.add("dominant", "string", [max(shares, key=lambda name: shares[name]) if len(ids) else None])
    t.add("truth_agreement", "float64", [agreement])
    t.add("truncated", "bool", [bool(truncated)])
    return t
