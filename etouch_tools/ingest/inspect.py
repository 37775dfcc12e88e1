"""What a foreign log holds, for `info`: topics, types, counts and rates, and which look importable
(numeric arrays, images), each with the exact `etouch-tools import` command."""

from __future__ import annotations

import shlex
from dataclasses import asdict, dataclass, field
from pathlib import Path

from etouch_tools import wellknown as wk
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.ingest.arrays import fitting_shapes, is_image, make_plan, numeric_fields
from etouch_tools.ingest.bags import ROS_SCHEMA_ENCODINGS, ForeignSource, is_foreign_path


@dataclass
class Candidate:
    """One importable array of a topic."""

    topic: str
    field: str
    values: int  # per message
    shape: str  # ROWSxCOLS as the message says it, else a suggestion
    shape_known: bool  # the message says it (layout dims, image size)


@dataclass
class TopicRow:
    topic: str
    msgtype: str
    count: int
    rate_hz: float
    problem: str = ""
    candidates: list[Candidate] = field(default_factory=list)
    array_fields: int = 0  # numeric array fields of the type (an image counts as one)


@dataclass
class LogDescription:
    path: str
    kind: str
    duration_s: float
    topics: list[TopicRow]
    start_ns: int | None = None  # the first message's log time
    end_ns: int | None = None
    size_bytes: int = 0  # the file, or every file of a bag folder
    damage: str = ""  # what could not be read (a cut bag), '' when whole

    def to_json(self) -> dict:
        return asdict(self)


def is_foreign_log(path: Path | str) -> bool:
    """A bag, or an MCAP with ROS message definitions and no etouch frame channel."""
    path = Path(path)
    if not is_foreign_path(path):
        return False
    if path.is_dir() or path.suffix.lower() != ".mcap":
        return True
    from etouch_tools.session.mcap_scan import McapDamage, first_definitions, read_summary

    try:
        summary = read_summary(path)
        schemas, channels = (summary.schemas, summary.channels) if summary is not None and summary.channels else first_definitions(path)
    except (McapDamage, OSError, EtouchError):  # damaged, not MCAP, bad limits: the session reader says what is wrong
        return False
    topics = {ch.topic for ch in channels.values()}
    encodings = {s.encoding for s in schemas.values()}
    return bool(topics) and wk.TOPIC_FRAME not in topics and bool(encodings & set(ROS_SCHEMA_ENCODINGS))


def not_a_session(path: Path | str) -> str:
    """'' for a session file; for a ROS log given where a session belongs, the line saying to import it."""
    from etouch_tools.session.reader import import_hint

    path = Path(path)
    if path.suffix.lower() == ".mcap" and path.is_file() and is_foreign_log(path):
        return f"{path}: {import_hint(path, 'a ROS log (MCAP)')}"
    return ""


def describe(path: Path | str) -> LogDescription:
    path = Path(path)
    with ForeignSource(path) as src:
        try:
            src.scan_times()
        except Exception as exc:  # noqa: BLE001 - a damaged log: say so in one line
            reason = " ".join(str(exc).split())[:160] or type(exc).__name__
            raise InvalidDataError(f"{path}: cannot read its messages ({reason})") from None
        rows = [_row(src, info) for info in sorted(src.topics.values(), key=lambda i: i.topic)]
        starts = [i.start_ns for i in src.topics.values() if i.start_ns is not None]
        ends = [i.end_ns for i in src.topics.values() if i.end_ns is not None]
        duration_s = (max(ends) - min(starts)) / 1e9 if starts else 0.0
        return LogDescription(str(path), src.kind, duration_s, rows, min(starts) if starts else None,
                              max(ends) if ends else None, _size_bytes(path), src.damage)


def _size_bytes(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _row(src: ForeignSource, info) -> TopicRow:
    row = TopicRow(info.topic, info.msgtype, info.count, info.rate_hz, info.problem)
    if info.problem or info.count == 0:
        return row
    try:
        first = next(src.raw_messages(info.topic), None)
        if first is None:
            row.problem = "no message of it could be read"
            return row
        raw = bytes(first[1])
        msg = src.deserialize(memoryview(raw), info.msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on bad bytes
        row.problem = f"its first message does not decode ({' '.join(str(exc).split())[:80]})"
        return row
    paths = ["data"] if is_image(info.msgtype) else [p for p, is_array in numeric_fields(src.fields, info.msgtype) if is_array]
    row.array_fields = len(paths)
    for path in paths:
        candidate = _candidate(src, info, msg, bytes(raw), path)
        if candidate is not None:
            row.candidates.append(candidate)
    row.candidates.sort(key=_rank)
    return row


PREFERRED_LEAVES = ("pressure", "force", "data", "values", "value", "taxels", "z", "fz")


def _rank(c: Candidate) -> tuple:
    """Most likely the tactile reading first: a leaf named like one, a known grid, then more values."""
    leaf = c.field.rsplit(".", 1)[-1].split("[")[0].lower()
    named = PREFERRED_LEAVES.index(leaf) if leaf in PREFERRED_LEAVES else len(PREFERRED_LEAVES)
    counter = leaf in ("id", "ids", "index", "seq", "count")
    return (counter, named, not c.shape_known, -c.values)


def _candidate(src: ForeignSource, info, msg, raw: bytes, path: str) -> Candidate | None:
    try:
        plan = make_plan(info.topic, info.msgtype, msg, raw, field=path, shape=None, fields_of=src.fields,
                         ros1=src.is_ros1)
        return Candidate(info.topic, path, plan.count, f"{plan.shape[0]}x{plan.shape[1]}", True)
    except EtouchError:
        pass
    try:
        plan = make_plan(info.topic, info.msgtype, msg, raw, field=path, shape=None, fields_of=src.fields, grid=False,
                         ros1=src.is_ros1)
    except EtouchError:
        return None  # empty, or not numbers
    return Candidate(info.topic, path, plan.count, fitting_shapes(plan.count, limit=1)[0], False)


def import_commands(desc: LogDescription, *, out_dir: str = "OUT_DIR") -> list[str]:
    """One `etouch-tools import` command per importable array, the most likely first."""
    commands = []
    for row in desc.topics:
        for c in row.candidates:
            words = ["etouch-tools", "import", desc.path, "-o", out_dir, "--topic", c.topic]
            if row.array_fields > 1:
                words += ["--field", c.field]
            if not c.shape_known:
                words += ["--shape", c.shape]
            commands.append(shlex.join(words))
    return commands
