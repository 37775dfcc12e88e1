"""Importing a foreign dataset: one session file per capture plus a manifest train/evaluate read."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.classes import label_map_of
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.ingest.captures import Capture, read_capture
from etouch_tools.ingest.labels import LabelMap
from etouch_tools.dataset_dir import (
    LABEL_MAP_NAME, MANIFEST_NAME, SESSIONS_DIR, member_path, ordered_columns, output_folder_overwrite, read_manifest,
    write_manifest,
)
from etouch_tools.ingest.shaping import (
    PRESSURE_UNITS, PressureShaper, ShapingOptions, pressure_unit, uncalibrated_note, with_recorded_peak,
)
from etouch_tools.session.atomic import atomic_directory, atomic_path, write_text
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.session.timing import median_rate_hz
from etouch_tools.session.writer import SessionWriter, session_metadata

REPORT_NAME = "import.json"
UNLABELLED = "(unlabelled)"  # the report's name for captures without a label


@dataclass
class ImportOptions(ShapingOptions):
    """How to read the source: options the format cannot carry itself."""

    rate_hz: float | None = None  # nominal frame rate; times frames that have no time_s
    grid: tuple[int, int] | None = None  # rows, cols of .csv captures


@dataclass
class ImportReport:
    """What an import did; `problems` holds one line per capture that could not be imported."""

    dataset_dir: str
    out_dir: str
    imported: int = 0
    frames: int = 0
    excluded: Counter = field(default_factory=Counter)  # source label -> captures excluded by the map
    problems: list[str] = field(default_factory=list)
    classes: Counter = field(default_factory=Counter)
    label_map_path: str = ""
    grids: Counter = field(default_factory=Counter)  # "19x27" -> captures
    notes: list[str] = field(default_factory=list)  # for the console: labels spelt several ways, values that do not look like pressure, ...

    @property
    def excluded_count(self) -> int:
        return sum(self.excluded.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "dataset_dir": self.dataset_dir,
            "out_dir": self.out_dir,
            "imported": self.imported,
            "frames": self.frames,
            "classes": dict(self.classes),
            "excluded": self.excluded_count,
            "excluded_by_label": dict(self.excluded),
            "problems": list(self.problems),
            "label_map": self.label_map_path,
            "grids": dict(self.grids),
            "notes": list(self.notes),
            "tool_version": __version__,
        }


def find_label_map(dataset_dir: Path, label_map: Path | None) -> Path | None:
    """The label map to use: the one given, else DATASET_DIR/label_map.json when it exists (and
    stays inside the dataset folder)."""
    if label_map is not None:
        return label_map
    default = dataset_dir / LABEL_MAP_NAME
    if not (default.is_file() or default.is_symlink()):
        return None
    return member_path(dataset_dir, LABEL_MAP_NAME)


def import_dataset(
    dataset_dir: Path | str,
    out_dir: Path | str,
    *,
    label_map: Path | None = None,
    options: ImportOptions | None = None,
    on_capture: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
) -> ImportReport:
    """Import every capture of DATASET_DIR/manifest.csv into OUT_DIR (sessions/, manifest.csv, import.json).

    OUT_DIR is made whole in a temporary folder and renamed into place: an existing OUT_DIR with
    anything in it is refused (OutputExistsError) unless `overwrite`, and then replaced, so it
    holds exactly what this import wrote. Raises EtouchError only when nothing can be done (no
    manifest, a bad label map, the output would overwrite the input); a bad capture becomes one
    line in `report.problems`.
    """
    dataset_dir, out_dir = Path(dataset_dir), Path(out_dir)
    options = options or ImportOptions()
    if options.rate_hz is not None and not (np.isfinite(options.rate_hz) and options.rate_hz > 0):
        raise InvalidDataError(f"--rate-hz must be a positive number; got {options.rate_hz}")
    options.shaping().check()
    manifest_problems: list[str] = []
    lines: list[int] = []
    columns, rows = read_manifest(dataset_dir / MANIFEST_NAME, problems=manifest_problems, lines=lines)
    map_path = find_label_map(dataset_dir, label_map)
    labels = LabelMap.load(map_path) if map_path else LabelMap()
    if out_dir.resolve() == dataset_dir.resolve():
        raise InvalidDataError(f"{out_dir}: the output directory is the dataset itself; choose another")
    replace = output_folder_overwrite(out_dir, overwrite=overwrite, inputs=[dataset_dir])
    report = ImportReport(str(dataset_dir), str(out_dir), label_map_path=str(map_path or ""), problems=manifest_problems,
                          notes=list(labels.notes))
    with atomic_directory(out_dir, overwrite=replace) as tmp_dir:
        (tmp_dir / SESSIONS_DIR).mkdir()
        out_rows = _import_rows(dataset_dir, tmp_dir, rows, lines, labels=labels, options=options, report=report,
                                on_capture=on_capture)
        out_columns = ordered_columns([*columns, "source_file", "source_label"])
        write_manifest(tmp_dir / MANIFEST_NAME, out_rows, out_columns)
        write_text(tmp_dir / REPORT_NAME, json.dumps(report.as_dict(), indent=1) + "\n")
    return report


def _import_rows(dataset_dir: Path, out_dir: Path, rows: list[dict[str, str]], lines: list[int], *,
                 labels: LabelMap, options: ImportOptions, report: ImportReport,
                 on_capture: Callable[[int, int], None] | None) -> list[dict[str, str]]:
    out_rows: list[dict[str, str]] = []
    used_names: set[str] = set()
    seen_files: set[str] = set()
    odd: list[str] = []  # captures whose values do not look like pressure
    uncalibrated: Counter = Counter()  # note -> captures
    for index, row in enumerate(rows):
        if on_capture:
            on_capture(index, len(rows))
        where = f"{dataset_dir / MANIFEST_NAME}: line {lines[index]}"
        name = row["file"]
        if not name:
            report.problems.append(f"{where}: empty file name")
            continue
        if name in seen_files:
            report.problems.append(f"{where}: {name} is listed twice; imported once")
            continue
        seen_files.add(name)
        # An empty label is an unlabelled capture: imported without a truth channel, never a made-up class.
        class_name, why = labels.resolve(row["label"]) if row["label"] else (None, "")
        if why:
            report.problems.append(f"{dataset_dir / name}: {why}")
            continue
        if class_name is None and row["label"]:
            report.excluded[row["label"]] += 1
            continue
        try:
            source = member_path(dataset_dir, name, where=where)
            capture = read_capture(source, grid=options.grid, rate_hz=options.rate_hz)
            session_name = _unique_name(Path(name), used_names)
            layout = capture_layout(capture, dataset_name=dataset_dir.resolve().name, options=options)
            odd += _shape_pressure(capture, options, unit=layout.pressure_unit)
            layout = with_recorded_peak(layout, capture.pressure)  # uncalibrated: the whole capture's peak, once
            if (note := uncalibrated_note(layout.pressure_unit, layout.pressure_full_scale)):
                uncalibrated[note] += 1
            write_session(
                out_dir / SESSIONS_DIR / session_name,
                capture,
                layout=layout,
                class_name=class_name,
                row=row,
                source_file=name,
                dataset_name=dataset_dir.resolve().name,
                labels=labels,
            )
        except EtouchError as exc:
            report.problems.append(str(exc))
            continue
        out_rows.append(
            {**row, "file": f"{SESSIONS_DIR}/{session_name}", "label": class_name or "",
             "source_file": name, "source_label": row["label"]}
        )
        report.imported += 1
        report.frames += capture.frame_count
        report.classes[class_name or UNLABELLED] += 1
        report.grids[f"{layout.rows}x{layout.cols}"] += 1
    if odd:
        report.notes.append(odd[0] if len(odd) == 1 else f"{len(odd)} captures do not look like pressure, e.g. {odd[0]}")
    report.notes += [f"{count} capture(s): {note}" for note, count in uncalibrated.items()]
    return out_rows


def _unique_name(source: Path, used: set[str]) -> str:
    """sessions/<capture stem>.mcap; a second capture of the same stem gets a numbered name."""
    stem = source.stem or "capture"
    name, n = f"{stem}.mcap", 1
    while name.lower() in used:
        n += 1
        name = f"{stem}-{n}.mcap"
    used.add(name.lower())
    return name


def _shape_pressure(capture: Capture, options: ImportOptions, *, unit: str) -> list[str]:
    """Unit, sign and tare of one capture's pressure, in place; its notes (at most one)."""
    shaper = PressureShaper(options.shaping(), factor=_unit_of(capture, options)[1], source=str(capture.path))
    blocks = shaper.feed(np.round(capture.time_s * 1e9).astype(np.int64), capture.pressure) + shaper.flush()
    capture.pressure = np.concatenate([v for _, v in blocks]) if blocks else capture.pressure
    return [n for n in shaper.notes(unit) if "does not look like pressure" in n]


def _unit_of(capture: Capture, options: ImportOptions) -> tuple[str, float]:
    """The option's unit (one of the list), else the capture's meta (kept as written when unknown)."""
    if options.pressure_unit is not None:
        return pressure_unit(options.pressure_unit)
    meta_unit = str(capture.meta.get("pressure_unit") or "raw")
    return PRESSURE_UNITS.get(meta_unit.strip().lower(), (meta_unit, 1.0))


def capture_layout(capture: Capture, *, dataset_name: str, options: ImportOptions) -> SkinLayout:
    """The foreign skin as the capture describes it; pressure stays in its own unit (pressure
    units other than kPa are converted to kPa by `_shape_pressure`)."""
    meta = capture.meta
    _, rows, cols = capture.pressure.shape
    unit, factor = _unit_of(capture, options)
    rate_hz = options.rate_hz or _meta_number(capture, "sample_rate_hz") or _rate_from_times(capture.time_s)
    return SkinLayout(
        rows=rows,
        cols=cols,
        sample_rate_hz=float(rate_hz),
        sensor_model=str(meta.get("sensor_model") or meta.get("sensor") or dataset_name),
        taxel_pitch_mm=_meta_number(capture, "taxel_pitch_mm"),  # 0: unknown
        temperature_names=capture.temperature_names,
        electrostatic_names=capture.electrostatic_names,
        pressure_unit=unit,
        pressure_full_scale=float(options.pressure_full_scale or _meta_number(capture, "pressure_full_scale")) * factor,
        temperature_unit=str(meta.get("temperature_unit", "degC")),
        electrostatic_unit=str(meta.get("electrostatic_unit", "1")),
    )


def _meta_number(capture: Capture, key: str) -> float:
    """A non-negative number from the capture's meta; 0 when absent."""
    value = capture.meta.get(key, 0.0)
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidDataError(f"{capture.path}: meta {key} is {value!r}, not a number") from None
    if not (np.isfinite(number) and number >= 0):
        raise InvalidDataError(f"{capture.path}: meta {key} is {value!r}; it must be a finite number >= 0")
    return number


def _rate_from_times(time_s: np.ndarray) -> float:
    return median_rate_hz(np.round(np.asarray(time_s, np.float64) * 1e9).astype(np.int64))


def capture_frames(capture: Capture) -> FrameBlock:
    """The capture as frames: log time = round(time_s * 1e9) ns, sequence = frame index."""
    n = capture.frame_count
    return FrameBlock(
        np.round(capture.time_s * 1e9).astype(np.int64),
        np.arange(n, dtype=np.uint64),
        np.ascontiguousarray(capture.pressure, np.float32),
        np.ascontiguousarray(capture.temperature, np.float32),
        np.ascontiguousarray(capture.electrostatic, np.float32),
    )


def write_session(
    path: Path,
    capture: Capture,
    *,
    layout: SkinLayout,
    class_name: str | None,
    row: dict[str, str],
    source_file: str,
    dataset_name: str,
    labels: LabelMap,
) -> None:
    """One session file: layout, frames, the truth label over the whole capture (none when
    class_name is None: an unlabelled capture), metadata."""
    block = capture_frames(capture)
    times = block.log_time_ns
    period_ns = int(np.median(np.diff(times))) if len(times) > 1 else 1
    label = None if class_name is None else TouchLabel(
        class_name,
        int(times[0]),
        int(times[-1]) + period_ns,  # end is exclusive: one frame period after the last frame
        source=wk.LABEL_SOURCE_IMPORTED,
        gesture=row["label"],
        class_id=labels.class_names.index(class_name),
    )
    extra = {k: v for k, v in row.items() if k not in ("file", "label")}
    with atomic_path(path) as tmp:
        with SessionWriter(tmp) as writer:
            writer.write_metadata(
                wk.METADATA_SESSION,
                session_metadata(
                    session_id=path.stem,
                    source="import",
                    layout=layout,
                    generator=f"etouch-tools import {__version__}",
                    dataset=dataset_name,
                    source_file=source_file,
                    source_sha256=_sha256(capture.path),
                    source_label=row["label"],
                    subject=row.get("subject", ""),
                    manifest=extra,
                    capture_meta=capture.meta,
                    label_map_file=labels.path,
                    source_label_map=labels.as_dict(),
                ),
            )
            if label is not None:
                writer.write_metadata(wk.METADATA_LABEL_MAP, label_map_of(labels.class_names))
            writer.write_layout(layout, log_time_ns=int(times[0]))
            writer.write_frames(block)
            if label is not None:
                writer.write_label(label)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
