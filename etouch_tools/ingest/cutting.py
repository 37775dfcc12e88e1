"""Cutting the labelled segments of long sessions into a training dataset (`etouch-tools dataset`).

Each truth segment of at least `min_s` seconds becomes one session file holding the segment's
frames, the layout and one truth label; `manifest.csv` (file,label,subject,gesture,...) is the
format `train` and `evaluate` read, and `label_map.json` lists the labels found. The subject is
the segment's (set by `label --segments` from a subject column), else the session's metadata.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.classes import unify_labels
from etouch_tools.config import option
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.dataset_dir import LABEL_MAP_NAME, MANIFEST_NAME, SESSIONS_DIR, output_folder_overwrite, write_manifest
from etouch_tools.ingest.segments import METADATA_SEGMENTS, label_map_for
from etouch_tools.outpath import stem_of
from etouch_tools.session.atomic import atomic_directory, write_text
from etouch_tools.session.model import FrameBlock, TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter, session_metadata
COLUMNS = ["file", "label", "subject", "gesture", "source_file", "start_s", "end_s"]


@dataclass(frozen=True)
class CutConfig:
    """Which segments become sessions: `cut_dataset`'s defaults (and `dataset`'s options)."""

    min_s: float = option(0.0, "Leave out segments shorter than this (seconds).")


@dataclass
class DatasetReport:
    out_dir: str
    segments: int = 0
    classes: Counter = field(default_factory=Counter)
    too_short: int = 0  # segments under min_s
    unlabelled: list[str] = field(default_factory=list)  # sessions without truth labels
    uncalibrated: list[str] = field(default_factory=list)  # cut sessions whose pressure has no scale, none recorded
    notes: list[str] = field(default_factory=list)  # labels spelt several ways, made one class


def cut_dataset(sessions: list[Path], out_dir: Path | str, *, min_s: float = CutConfig.min_s, overwrite: bool = False) -> DatasetReport:
    """Cut every labelled segment of SESSIONS into OUT_DIR (sessions/*.mcap, manifest.csv, label_map.json).

    The dataset is made whole in a temporary folder and renamed into place: a bad input leaves no
    dataset; an existing OUT_DIR with anything in it is refused (OutputExistsError) unless
    `overwrite`, and then replaced, so it holds exactly the files its manifest lists.
    """
    out_dir = Path(out_dir)
    if not (np.isfinite(min_s) and min_s >= 0):
        raise InvalidDataError(f"--min-s must be a number of seconds >= 0; got {min_s}")
    replace_dir = output_folder_overwrite(out_dir, overwrite=overwrite, inputs=[Path(p) for p in sessions])
    report = DatasetReport(str(out_dir))
    spelling, report.notes = unify_labels(_all_labels(sessions))
    with atomic_directory(out_dir, overwrite=replace_dir) as tmp_dir:
        (tmp_dir / SESSIONS_DIR).mkdir()
        rows: list[dict[str, str]] = []
        used: set[str] = set()
        for path in sessions:
            rows += _cut_session(Path(path), tmp_dir, min_s=min_s, report=report, used=used, spelling=spelling)
        if not rows:
            raise InvalidDataError(
                f"no labelled segment of at least {min_s:g} s in {len(sessions)} session(s)"
                + (f" ({len(report.unlabelled)} without labels: run `etouch-tools label` first)" if report.unlabelled else "")
            )
        write_manifest(tmp_dir / MANIFEST_NAME, rows, COLUMNS)
        names = sorted(report.classes)
        write_text(tmp_dir / LABEL_MAP_NAME, json.dumps({name: name for name in names}, indent=1) + "\n")
    return report


def _all_labels(sessions: list[Path]) -> list[str]:
    """Every truth label of the sessions (a first, cheap pass: the class set spans all of them)."""
    names: list[str] = []
    for path in sessions:
        with SessionReader(path) as reader:
            names += [lab.class_name for lab in reader.labels()]
    return names


def _cut_session(path: Path, out_dir: Path, *, min_s: float, report: DatasetReport,
                 used: set[str], spelling: dict[str, str]) -> list[dict[str, str]]:
    with SessionReader(path) as reader:
        labels = sorted((replace(lab, class_name=spelling.get(lab.class_name, lab.class_name)) for lab in reader.labels()),
                        key=lambda lab: lab.start_time_ns)
        if not labels:
            report.unlabelled.append(str(path))
            return []
        layout = reader.layout()
        # a segment carries its parent's layout, recorded peak included (one gain for both); without
        # one (a live recording, an older import) each segment is scaled by its own running peak
        if layout.pressure_uncalibrated and not layout.pressure_peak > 0:
            report.uncalibrated.append(str(path))
        session = reader.metadata_json(wk.METADATA_SESSION)
        subjects = reader.metadata_json(METADATA_SEGMENTS).get("subjects", [])
        frames = reader.read_frames()
    if not isinstance(subjects, list) or len(subjects) != len(labels):
        subjects = [""] * len(labels)
    start_ns = int(frames.log_time_ns[0])
    label_map = label_map_for([lab.class_name for lab in labels])
    ids = {name: int(i) for i, name in label_map.items()}
    labels = [replace(lab, class_id=ids[lab.class_name]) for lab in labels]  # the piece's label map's ids
    rows = []
    for index, (label, subject) in enumerate(zip(labels, subjects)):
        if (label.end_time_ns - label.start_time_ns) / 1e9 < min_s:
            report.too_short += 1
            continue
        inside = (frames.log_time_ns >= label.start_time_ns) & (frames.log_time_ns < label.end_time_ns)
        if not inside.any():
            report.too_short += 1
            continue
        piece = frames[int(np.argmax(inside)) : int(len(inside) - np.argmax(inside[::-1]))]
        subject = str(subject or session.get("subject", ""))
        name = _unique(f"{path.stem}-{index:03d}-{_slug(label.class_name)}", used)
        used.add(name)
        _write_piece(out_dir / SESSIONS_DIR / name, piece, layout=layout, label=label, label_map=label_map, source=path,
                     subject=subject, index=index)
        rows.append({
            "file": f"{SESSIONS_DIR}/{name}", "label": label.class_name, "subject": subject,
            "gesture": label.gesture, "source_file": str(path),
            "start_s": f"{(label.start_time_ns - start_ns) / 1e9:.6f}", "end_s": f"{(label.end_time_ns - start_ns) / 1e9:.6f}",
        })
        report.segments += 1
        report.classes[label.class_name] += 1
    return rows


def _write_piece(path: Path, piece: FrameBlock, *, layout, label: TouchLabel, label_map: dict[str, str],
                 source: Path, subject: str, index: int) -> None:
    try:
        with SessionWriter(path) as writer:  # inside the dataset's temporary folder
            writer.write_metadata(wk.METADATA_SESSION, session_metadata(
                session_id=stem_of(path), source="dataset",
                layout=layout, generator=f"etouch-tools dataset {__version__}", source_file=str(source),
                segment_index=str(index), subject=subject, gesture=label.gesture,
            ))
            writer.write_metadata(wk.METADATA_LABEL_MAP, label_map)
            writer.write_layout(layout, log_time_ns=int(piece.log_time_ns[0]))
            writer.write_frames(piece)
            writer.write_label(label)
    except EtouchError as exc:
        raise InvalidDataError(f"{source}: segment {index}: {exc}") from None


def _unique(stem: str, used: set[str]) -> str:
    """STEM.mcap, or STEM-2.mcap, ... when two sessions of the same name (in other folders) are cut."""
    name, n = f"{stem}.mcap", 1
    while name in used:
        n += 1
        name = f"{stem}-{n}.mcap"
    return name


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")[:40] or "label"
