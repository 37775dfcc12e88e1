"""Labels on long recordings: a segments CSV <-> the truth channel of a session file.

SEGMENTS.csv has the columns `start_s,end_s,label` and optionally `gesture,subject`. Times are
seconds from the session start (its first frame) unless `absolute` is asked for, or every start
is at least `EPOCH_THRESHOLD_S` (2001-09-09 in epoch seconds, far beyond any recording's length):
then they are epoch seconds, compared with the frames' own time stamps. Segments are
[start, end), may not overlap and must lie within the recording (end up to one frame period
past the last frame). Labels are free text of at most 64 characters (classes.py, as class
names); the file's `label_map` lists the labels found.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.classes import check_name_length, class_set, label_map_of, shown_name, unify_labels
from etouch_tools.dataset_dir import MAX_CELL_CHARS
from etouch_tools.errors import InvalidDataError, UsageError
from etouch_tools.session import codec
from etouch_tools.session.atomic import atomic_open, atomic_path, check_new_output
from etouch_tools.session.model import TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.mcap_out import SESSION_ZSTD_LEVEL
from etouch_tools.session.rewrite import DerivedMessage, Rewriter, RewriteRules
from etouch_tools.session.writer import metadata_values

EPOCH_THRESHOLD_S = 1e9
METADATA_SEGMENTS = "label_segments"
REQUIRED = ("start_s", "end_s", "label")
OPTIONAL = ("gesture", "subject")
# a labelled copy: every record of the input but its truth labels and what described them; the
# chunks that held old labels are re-chunked (frames mostly): the session files' compression
LABEL_RULES = RewriteRules(tool="label", drop_topics=frozenset({wk.TOPIC_LABEL_TRUTH}),
                           drop_metadata=frozenset({wk.METADATA_LABEL_MAP, METADATA_SEGMENTS}),
                           zstd_level=SESSION_ZSTD_LEVEL)


@dataclass(frozen=True)
class Segment:
    start_s: float
    end_s: float
    label: str
    gesture: str = ""
    subject: str = ""


@dataclass(frozen=True)
class Span:
    """A recording's first frame and its end (one frame period after the last frame), in ns."""

    start_ns: int
    end_ns: int
    period_ns: int


def read_segments(path: Path | str) -> list[Segment]:
    """Parse and check SEGMENTS.csv (one line names the file, the line and what is wrong)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InvalidDataError(f"{path}: no such segments file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidDataError(f"{path}: cannot read ({exc})") from None
    reader = csv.DictReader(io.StringIO(text))
    columns = [c.strip() for c in reader.fieldnames or []]
    reader.fieldnames = columns
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise InvalidDataError(f"{path}: lacks column(s) {', '.join(missing)} (needs start_s,end_s,label[,gesture,subject])")
    try:
        return _segments(path, reader)
    except csv.Error:  # csv's message quotes the text it choked on: the line only
        raise InvalidDataError(f"{path}: line {reader.line_num + 1}: not readable CSV (a cell over "
                               f"{csv.field_size_limit():,} characters, or a stray quote)") from None


def _segments(path: Path, reader: csv.DictReader) -> list[Segment]:
    segments = []
    for row in reader:
        line = reader.line_num
        if None in row or any(v is None for v in row.values()):
            raise InvalidDataError(f"{path}: line {line} has a different number of cells than the header")
        cells = {k: v.strip() for k, v in row.items()}
        long = [k for k, v in cells.items() if len(v) > MAX_CELL_CHARS]
        if long:
            raise InvalidDataError(f"{path}: line {line}: {shown_name(long[0])} is over {MAX_CELL_CHARS} characters")
        if not any(cells.values()):
            continue
        try:
            start, end = float(cells["start_s"]), float(cells["end_s"])
        except ValueError:
            raise InvalidDataError(f"{path}: line {line}: start_s and end_s must be numbers") from None
        if not (np.isfinite(start) and np.isfinite(end)):
            raise InvalidDataError(f"{path}: line {line}: start_s and end_s must be finite")
        if end <= start:
            raise InvalidDataError(f"{path}: line {line}: the segment ends ({end} s) before it starts ({start} s)")
        if not cells["label"]:
            raise InvalidDataError(f"{path}: line {line}: no label (every segment needs a class name)")
        check_name_length(cells["label"], where=f"{path}: line {line}")
        segments.append(Segment(start, end, cells["label"], cells.get("gesture", ""), cells.get("subject", "")))
    if not segments:
        raise InvalidDataError(f"{path}: holds no segments")
    return segments


def recording_span(reader: SessionReader) -> Span:
    first = last = None
    steps: list[np.ndarray] = []
    for block in reader.iter_frame_blocks(check_finite=False):
        first = int(block.log_time_ns[0]) if first is None else first
        last = int(block.log_time_ns[-1])
        if len(steps) < 4:
            steps.append(np.diff(block.log_time_ns))
    if first is None or last is None:  # both set by the first block
        raise InvalidDataError(f"{reader.path}: holds no tactile frames to label")
    diffs = np.concatenate(steps) if steps else np.zeros(0)
    period = int(np.median(diffs)) if len(diffs) else 0
    return Span(first, last + period, period)


def to_labels(segments: list[Segment], span: Span, *, absolute: bool | None, where: str) -> tuple[list[TouchLabel], bool]:
    """(labels in ns, whether times were read as absolute); checks overlap and the recording's span."""
    if absolute is None:
        absolute = all(s.start_s >= EPOCH_THRESHOLD_S for s in segments)
    base_ns = 0 if absolute else span.start_ns
    label_map = label_map_for([s.label for s in segments])
    ids = {name: int(i) for i, name in label_map.items()}
    ordered = sorted(segments, key=lambda s: s.start_s)
    labels = []
    for previous, seg in zip([None, *ordered], ordered):
        if previous is not None and seg.start_s < previous.end_s:
            raise InvalidDataError(
                f"{where}: segments overlap: {_when(previous)} {previous.label!r} and {_when(seg)} {seg.label!r}"
            )
        start_ns = base_ns + int(round(seg.start_s * 1e9))
        end_ns = base_ns + int(round(seg.end_s * 1e9))
        if start_ns < span.start_ns or end_ns > span.end_ns:
            length = (span.end_ns - span.start_ns) / 1e9
            basis = "epoch seconds" if absolute else "seconds from the session start"
            raise InvalidDataError(
                f"{where}: segment {_when(seg)} {seg.label!r} lies outside the recording "
                f"(0-{length:.3f} s from its start; times read as {basis})"
            )
        labels.append(TouchLabel(seg.label, start_ns, end_ns, source=wk.LABEL_SOURCE_ANNOTATOR,
                                 gesture=seg.gesture, class_id=ids[seg.label]))
    return labels, absolute


def label_map_for(labels: list[str]) -> dict[str, str]:
    """id -> name: the four emotions keep their ids; other label sets are numbered in sorted order."""
    return label_map_of(class_set(sorted(set(labels))))


def _when(seg: Segment) -> str:
    return f"{seg.start_s:g}-{seg.end_s:g} s"


def label_file(path: Path | str, segments_csv: Path | str, *, out: Path | str, absolute: bool | None = None,
               overwrite: bool = False, notes: list[str] | None = None) -> list[TouchLabel]:
    """Write a copy of PATH to OUT with the segments as its truth channel (earlier labels dropped).

    An existing OUT is refused (OutputExistsError) unless `overwrite`; OUT may be PATH itself
    (with `overwrite`: `label --in-place`). The copy goes to a temporary file renamed onto OUT.
    Labels spelt differently ('Rest', 'REST', 'rest') are one class: one spelling is written and
    `notes` receives a line naming the spellings.
    """
    path, out = Path(path), Path(out)
    check_new_output(out, overwrite=overwrite)
    segments = read_segments(segments_csv)
    spelling, found = unify_labels(s.label for s in segments)
    segments = [replace(s, label=spelling[s.label]) for s in segments]
    if notes is not None:
        notes.extend(f"{segments_csv}: {note}" for note in found)
    with SessionReader(path) as reader:
        labels, absolute = to_labels(segments, recording_span(reader), absolute=absolute, where=str(segments_csv))
        subjects = [s.subject for s in sorted(segments, key=lambda s: s.start_s)]
        extra = {"time_base": "epoch" if absolute else "session", "subjects": subjects,
                 "segments_file": str(Path(segments_csv).name), "tool_version": __version__}
        _rewrite(reader, out, labels, label_map_for([s.label for s in segments]), extra, overwrite=overwrite)
    return labels


def _rewrite(reader: SessionReader, out: Path, labels: list[TouchLabel], label_map: dict[str, str],
             segments_meta: dict, *, overwrite: bool) -> None:
    """The input copied record by record (chunks without labels verbatim), the new labels merged in by time."""
    derived = (DerivedMessage(wk.TOPIC_LABEL_TRUTH, label.start_time_ns, codec.encode_label(label, frame_id="skin"))
               for label in sorted(labels, key=lambda lab: lab.start_time_ns))

    def finish(writer) -> None:
        writer.add_metadata(wk.METADATA_LABEL_MAP, metadata_values(label_map))
        writer.add_metadata(METADATA_SEGMENTS, metadata_values(segments_meta))

    with atomic_path(out, overwrite=overwrite) as tmp, open(tmp, "wb") as f:
        Rewriter(reader, f, rules=LABEL_RULES, derived=derived).run(finish)


def export_segments(path: Path | str, csv_out: Path | str, *, absolute: bool = False, overwrite: bool = False) -> int:
    """Write the truth labels of PATH as SEGMENTS.csv (seconds from the session start, or epoch);
    an existing CSV only with `overwrite`."""
    path, csv_out = Path(path), Path(csv_out)
    check_new_output(csv_out, overwrite=overwrite)
    with SessionReader(path) as reader:
        labels = sorted(reader.labels(), key=lambda lab: lab.start_time_ns)
        if not labels:
            raise InvalidDataError(f"{path}: holds no labels ({wk.TOPIC_LABEL_TRUTH}) to export")
        base_ns = 0 if absolute else recording_span(reader).start_ns
        subjects = reader.metadata_json(METADATA_SEGMENTS).get("subjects", [])
        if not isinstance(subjects, list) or len(subjects) != len(labels):
            subjects = [str(reader.metadata_json(wk.METADATA_SESSION).get("subject", ""))] * len(labels)
    with atomic_open(csv_out, "w", overwrite=overwrite, newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow([*REQUIRED, *OPTIONAL])
        for label, subject in zip(labels, subjects):
            writer.writerow([_seconds(label.start_time_ns - base_ns), _seconds(label.end_time_ns - base_ns),
                             label.class_name, label.gesture, subject])
    return len(labels)


def _seconds(ns: int) -> str:
    """Exact to the nanosecond, without trailing zeros."""
    whole, frac = divmod(int(ns), 1_000_000_000)
    return f"{whole}.{frac:09d}".rstrip("0").rstrip(".") if frac else str(whole)



def label_target(path: Path | str, *, out: Path | str | None, in_place: bool) -> Path:
    """Where `label` writes: the copy OUT, or the file itself with `in_place`; exactly one of them,
    and a copy never onto its input (UsageError)."""
    if (out is None) == (not in_place):
        raise UsageError(f"{path}: label into a copy (-o OUT) or --in-place, one of them")
    if out is not None and Path(out).resolve() == Path(path).resolve():
        raise UsageError(f"{out}: the output is the input; use --in-place to replace it")
    return Path(path if out is None else out)
