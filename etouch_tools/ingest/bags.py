"""Foreign logs opened for reading: ROS 1 `.bag`, ROS 2 bags (folder, `.db3`, `.mcap`), any MCAP
with ros1msg/ros2msg schemas.

ROS 1 bags, `.db3` files and ROS 2 bag folders go through rosbags' own readers (or, cut, through
`bag1`/`db3` salvage); every MCAP file, rosbag2's or another profile's, goes through the file layer's
bounded reader (`session.McapFile`: limits, cut chunks, lying indexes). Message types come from the definitions the
file carries (a standard ROS 2 type store only for old bags that carry none), one type at a time:
a definition that does not parse (a service event, say) makes that one topic unusable, not the file.
"""

from __future__ import annotations

import contextlib
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.errors import CorruptRecordingError, InvalidDataError
from etouch_tools.ingest.bounds import MAX_DEFINITION_BYTES, lean_definition
from etouch_tools.session.mcap_records import MAGIC

BAG1_MAGIC = b"#ROSBAG V2.0"
ROS2_PROFILE = "ros2"
ROS_SCHEMA_ENCODINGS = ("ros1msg", "ros2msg", "ros2idl")
_TIMES_PER_SAMPLE = 65_536  # message times per topic handed to its IntervalSample at once (a strided sample each)


@dataclass
class TopicInfo:
    """One topic of a foreign log."""

    topic: str
    msgtype: str
    count: int
    start_ns: int | None = None  # first message's log time
    end_ns: int | None = None  # last message's log time
    problem: str = ""  # why its messages cannot be decoded ('' when they can)
    rate_hz: float = 0.0  # median message rate (session/timing.py, the one frame-rate rule); set by scan_times


def is_foreign_path(path: Path) -> bool:
    """A bag folder, a `.bag` or `.db3` file, or an MCAP (the caller tells etouch sessions apart)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in (".bag", ".db3", ".mcap")


class ForeignSource:
    """A foreign log, opened. Use as a context manager. Raises InvalidDataError when it is not one."""

    def __init__(self, path: Path | str, *, temp_dir: Path | None = None) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.temp_dir = temp_dir  # where a file-compressed bag is decompressed (beside the output); default: the system's
        self._tmp: Path | None = None
        self._message_zstd = False  # rosbag2 per-message compression, undone here with an output cap
        self.typestore = get_typestore(Stores.EMPTY)
        self._fallback = get_typestore(Stores.ROS2_HUMBLE)  # only for bags without definitions
        self._reader: Any = None
        self._mcap: Any = None  # an MCAP file (any profile) is read by the file layer's bounded reader
        self.kind, self.is_ros1 = self._identify()
        self.topics: dict[str, TopicInfo] = {}
        self._connections: dict[str, list[Any]] = {}  # topic -> rosbags connections / mcap channels
        self.damage = ""  # what of the file could not be read (a cut ROS 1 bag), '' when whole
        self._notes: list[str] = []

    # -- opening ---------------------------------------------------------------------------------

    def _identify(self) -> tuple[str, bool]:
        path = self.path
        if not path.exists():
            raise InvalidDataError(f"{path}: no such file or folder")
        if path.is_dir():
            if not (path / "metadata.yaml").is_file():
                raise InvalidDataError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
            return "ros2 bag", False
        head = path.open("rb").read(16)
        if head.startswith(BAG1_MAGIC):
            return "ros1 bag", True
        if head.startswith(b"SQLite format 3"):
            return "ros2 bag", False
        if head.startswith(MAGIC):
            from etouch_tools.session.mcap_io import McapFile

            self._mcap = McapFile(path)
            profile = getattr(self._mcap.header, "profile", "") or ""
            return ("ros2 bag", False) if profile == ROS2_PROFILE else ("mcap", False)
        raise InvalidDataError(f"{path}: not a ROS 1 bag, a ROS 2 bag (.db3, .mcap) or an MCAP file")

    def __enter__(self) -> ForeignSource:
        try:
            if self._mcap is not None:
                self._open_mcap()
            else:
                _check_mcap_chunks(self.path)  # a ROS 2 bag folder's MCAP storage, read by rosbags
                self._open_bag()
        except (InvalidDataError, CorruptRecordingError):
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags and mcap raise many kinds on bad files
            self.close()
            raise InvalidDataError(f"{self.path}: cannot read this {self.kind} ({_one_line(exc)})") from None
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._reader is not None:
            with contextlib.suppress(Exception):  # a reader whose open() failed says "not open"
                self._reader.close()
        if self._mcap is not None:
            self._mcap.close()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
        self._reader = self._mcap = self._tmp = None

    def _open_bag(self) -> None:
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag2 import Reader as Reader2

        target = self.path if self.is_ros1 or not self.path.is_dir() else self._decompressed_folder()
        self._reader = (Reader1 if self.is_ros1 else Reader2)(target)
        db3 = None if self.is_ros1 else self._db3_file()
        if db3 is not None and _db3_cut(db3):  # rosbags would open it and fail at the first row past the cut
            self._salvage_db3(db3)
        else:
            self._open_or_salvage(db3)
        if not self.is_ros1 and getattr(self._reader, "compression_mode", None) == "message":  # inflated with a cap here
            storage = self._reader.storage
            storage.metadata = storage.metadata._replace(compression_mode=None)
            self._message_zstd = True
        for conn in self._reader.connections:
            self._add(conn.topic, conn.msgtype, conn.msgcount, conn, _definition(conn.msgdef))

    def _decompressed_folder(self) -> Path:
        """A file-compressed bag folder, decompressed with a cap into a temporary folder; else the folder itself."""
        from pathlib import PurePath

        from ruamel.yaml import YAML

        from etouch_tools.ingest.bounds import LimitExceeded, file_limit, zstd_file_bounded
        from etouch_tools.session.atomic import scratch_dir

        meta_path = self.path / "metadata.yaml"
        if meta_path.stat().st_size > 16 << 20:
            raise InvalidDataError(f"{meta_path}: {meta_path.stat().st_size / 2**20:.0f} MiB is not a bag's metadata")
        yaml = YAML(typ="rt")
        meta = yaml.load(meta_path.read_text(encoding="utf-8", errors="replace"))
        info = meta.get("rosbag2_bagfile_information", {}) if isinstance(meta, dict) else {}
        if str(info.get("compression_mode", "")).lower() != "file" or info.get("compression_format") != "zstd":
            return self.path
        folder = scratch_dir(self.path.name, parent=self.temp_dir)
        self._tmp = Path(folder)  # removed by close(), on success or failure
        names = []
        for rel in info.get("relative_file_paths", []):
            source = self.path / PurePath(str(rel)).name
            name = source.name[: -len(".zstd")] if source.name.endswith(".zstd") else source.name
            try:
                zstd_file_bounded(source, Path(folder) / name, limit=file_limit(source))
            except LimitExceeded as exc:
                raise InvalidDataError(f"{self.path}: {exc}; not read") from None
            names.append(name)
        info["relative_file_paths"] = names
        for entry in info.get("files", []) or []:
            if isinstance(entry, dict) and str(entry.get("path", "")).endswith(".zstd"):
                entry["path"] = str(entry["path"])[: -len(".zstd")]
        info["compression_mode"], info["compression_format"] = "", ""
        with (Path(folder) / "metadata.yaml").open("w", encoding="utf-8") as f:
            yaml.dump(meta, f)
        return Path(folder)

    def _salvage(self) -> None:
        from etouch_tools.ingest.bag1 import SalvageReader

        with contextlib.suppress(Exception):
            self._reader.close()
        self._reader = SalvageReader(self.path).open()
        reason = self._reader.damage or "its index does not read"
        self.note(f"{reason}; {self._reader.message_count} complete message(s) read in file order"
                  + (f", {self._reader.messages_cut} cut" if self._reader.messages_cut else ""))

    def _open_or_salvage(self, db3: Path | None) -> None:
        try:
            self._reader.open()
        except Exception:  # noqa: BLE001 - rosbags needs a whole file: read what is left, like `rosbag reindex`
            if self.is_ros1:
                self._salvage()
            elif db3 is not None:
                self._salvage_db3(db3)
            else:
                raise
            return
        if self.is_ros1:
            from etouch_tools.ingest.bag1 import check_chunk_sizes

            check_chunk_sizes(self.path, [chunk.pos for chunk in self._reader.chunk_infos])

    def _db3_file(self) -> Path | None:
        """The one SQLite file of a ROS 2 bag (a .db3, or a folder holding one), else None."""
        files = [self.path] if self.path.is_file() else sorted(self.path.glob("*.db3"))
        if len(files) != 1:
            return None
        with files[0].open("rb") as f:
            return files[0] if f.read(16) == b"SQLite format 3\x00" else None

    def _salvage_db3(self, db3: Path) -> None:
        from etouch_tools.ingest.db3 import SalvageDb3

        with contextlib.suppress(Exception):
            self._reader.close()
        self._reader = SalvageDb3(db3).open()
        reason = self._reader.damage or "SQLite refuses it (damaged)"
        self.note(f"{reason}; {self._reader.message_count} complete message(s) read from its whole pages"
                  + (f", {self._reader.rows_cut} cut" if self._reader.rows_cut else ""))

    def _open_mcap(self) -> None:
        f = self._mcap
        chunk_problems = f.load_chunk_definitions()  # a cut file has no summary: its channels are in its chunks
        for note in [*f.problems, *f.skipped, *chunk_problems]:  # a cut file, records over a limit: the rest is read
            self.note(note)
        counts = f.statistics.channel_message_counts if f.statistics else {}
        self.is_ros1 = {s.encoding for s in f.schemas.values()} == {"ros1msg"}
        for cid, channel in f.channels.items():
            schema = f.schemas.get(channel.schema_id)
            name = _normalized_type(schema.name) if schema else ""
            problem = ""
            if schema is None or schema.encoding not in ROS_SCHEMA_ENCODINGS:
                problem = f"schema encoding {schema.encoding if schema else 'none'!r} is not a ROS message definition"
            elif channel.message_encoding != ("ros1" if self.is_ros1 else "cdr"):
                problem = f"message encoding {channel.message_encoding!r} is not supported"
            definition = (schema.encoding, bytes(schema.data).decode("utf-8", "replace")) if schema and not problem else None
            self._add(channel.topic, name, counts.get(cid, -1), cid, definition, problem=problem)

    def _mcap_messages(self, channel_ids: set[int] | None) -> Iterator[Any]:
        """Messages of the MCAP in log-time order; a damaged chunk is noted and skipped."""
        from etouch_tools.session.mcap_io import iter_in_log_time

        def skip(ref: Any, exc: Exception) -> None:
            self.note(f"chunk at byte {ref.offset:,}: {exc}; skipped")

        yield from iter_in_log_time(self._mcap, channel_ids, on_damage=skip)

    def _add(self, topic: str, msgtype: str, count: int, conn: Any, definition: tuple[str, str] | None,
             *, problem: str = "") -> None:
        if not problem:
            problem = self._register(msgtype, definition)
        info = self.topics.get(topic)
        if info is None:
            self.topics[topic] = TopicInfo(topic, msgtype, count, problem=problem)
        else:  # a ROS 1 bag may hold several connections of one topic
            info.count += count
            info.problem = info.problem or problem
        self._connections.setdefault(topic, []).append(conn)

    def _register(self, msgtype: str, definition: tuple[str, str] | None) -> str:
        """Add one message type to the store; '' or why it cannot be decoded."""
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        if msgtype in self.typestore.fielddefs:
            return ""
        try:
            if definition is None:
                if msgtype not in self._fallback.fielddefs:
                    return "the file carries no definition of this type and it is not a standard ROS 2 type"
                types = {k: v for k, v in self._fallback.fielddefs.items()}
            elif definition[0] == "ros2idl":
                if len(definition[1]) > MAX_DEFINITION_BYTES * 4:
                    return _too_long(definition[1], MAX_DEFINITION_BYTES * 4)
                types = _idl_types(definition[1], get_types_from_idl)
            else:
                text = lean_definition(definition[1])  # the parser's time grows with every line, blank ones too
                if len(text) > MAX_DEFINITION_BYTES:
                    return _too_long(text, MAX_DEFINITION_BYTES)
                types = get_types_from_msg(text, msgtype)
            self.typestore.register(types)
        except Exception as exc:  # noqa: BLE001 - rosbags' parser raises several kinds
            return f"its message definition does not parse ({_one_line(exc)[:80]})"
        return ""

    def scan_times(self) -> None:
        """Fill every topic's first and last log time (and its count) in one pass over the file.

        Neither rosbags nor an MCAP summary gives per-topic times, so this reads every message.
        """
        from etouch_tools.session.timing import IntervalSample

        seen: dict[str, list[int]] = {}
        pending: dict[str, list[int]] = {}  # times not yet handed to the topic's interval sample
        samples: dict[str, IntervalSample] = {}
        if self._mcap is not None:
            topic_of = {cid: ch.topic for cid, ch in self._mcap.channels.items()}
            stream = ((topic_of.get(m.channel_id, ""), m.log_time) for m in self._mcap_messages(None))
        else:
            stream = ((conn.topic, t) for conn, t, _ in self._reader.messages())
        for topic, t in stream:
            entry = seen.get(topic)
            if entry is None:
                seen[topic], pending[topic], samples[topic] = [t, t, 1], [t], IntervalSample()
                continue
            entry[1] = t
            entry[2] += 1
            times = pending[topic]
            times.append(t)
            if len(times) >= _TIMES_PER_SAMPLE:  # bounded: a long topic is sampled block by block
                samples[topic].add(np.array(times, np.int64))
                times.clear()
        for topic, info in self.topics.items():
            first, last, count = seen.get(topic, (None, None, 0))
            info.start_ns, info.end_ns, info.count = first, last, count
            if topic in samples:
                samples[topic].add(np.array(pending[topic], np.int64))
                info.rate_hz = samples[topic].rate_hz()

    # -- reading ---------------------------------------------------------------------------------

    def topic(self, name: str) -> TopicInfo:
        """The topic, or InvalidDataError listing the topics there are."""
        if name not in self.topics:
            listed = ", ".join(sorted(self.topics)) or "none"
            raise InvalidDataError(f"{self.path}: no topic {name!r} (topics: {listed})")
        info = self.topics[name]
        if info.problem:
            raise InvalidDataError(f"{self.path}: topic {name} ({info.msgtype}) cannot be decoded: {info.problem}")
        return info

    def raw_messages(self, topic: str) -> Iterator[tuple[int, bytes]]:
        """(log_time_ns, serialized message) of one topic, in log-time order."""
        if self._mcap is not None:
            for message in self._mcap_messages(set(self._connections[topic])):
                yield message.log_time, message.data
            return
        for i, (_, t, data) in enumerate(self._reader.messages(connections=self._connections[topic])):
            if self._message_zstd:
                data = self._inflate(data, f"message {i} of {topic}")
                if data is None:
                    continue
            yield t, data

    def _inflate(self, data: bytes, what: str) -> bytes | None:
        """A zstd-compressed message, or None (noted as damage) when it is over the limit or broken."""
        from etouch_tools.ingest.bounds import LimitExceeded, max_message_bytes, zstd_bounded

        try:
            return zstd_bounded(data, limit=max_message_bytes(), what=what)
        except LimitExceeded as exc:
            self.note(f"{exc}; skipped")
            return None

    def note(self, text: str) -> None:
        """Damage found while reading: said once, in `damage`."""
        if text not in self._notes:
            self._notes.append(text)
            self.damage = "; ".join(self._notes)

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        if self.is_ros1:
            return self.typestore.deserialize_ros1(raw, msgtype)
        return self.typestore.deserialize_cdr(raw, msgtype)

    def fields(self, msgtype: str) -> list[tuple[str, Any]]:
        """[(name, (nodetype, spec))] of a registered type (rosbags' field definitions)."""
        return list(self.typestore.fielddefs[msgtype][1])


def _check_mcap_chunks(path: Path) -> None:
    """Refuse a bag folder's MCAP storage whose index declares a chunk over the limit (rosbags would
    inflate it whole). A chunk that lies about its size is not caught here: a single MCAP file
    given directly is read through session.McapFile instead, which bounds every chunk."""
    from etouch_tools.ingest.bounds import MIB, max_chunk_bytes
    from etouch_tools.session.mcap_scan import McapDamage, read_summary

    limit = max_chunk_bytes()

    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path] if path.suffix.lower() == ".mcap" else []
    for file in files:
        try:
            summary = read_summary(file, chunks=True)
        except (McapDamage, OSError):  # no readable summary: the readers say what is wrong
            continue
        for offset, uncompressed_size in (summary.chunk_sizes if summary else []):
            if uncompressed_size > limit:
                raise InvalidDataError(
                    f"{file}: the chunk at byte {offset:,} declares {uncompressed_size / MIB:,.0f} MiB "
                    f"uncompressed, over the {limit / MIB:,.0f} MiB limit; not read"
                )


def _db3_cut(path: Path) -> bool:
    from etouch_tools.ingest.db3 import is_cut

    return is_cut(path)


def _too_long(text: str, limit: int) -> str:
    return f"its message definition is {len(text) / 1024:,.0f} KiB, over the {limit / 1024:,.0f} KiB limit"


def _definition(msgdef: Any) -> tuple[str, str] | None:
    from rosbags.interfaces import MessageDefinitionFormat

    if msgdef is None or msgdef.format == MessageDefinitionFormat.NONE or not msgdef.data:
        return None
    return ("ros2idl" if msgdef.format == MessageDefinitionFormat.IDL else "ros2msg"), msgdef.data


def _normalized_type(name: str) -> str:
    """'std_msgs/Float32MultiArray' (ROS 1 style) -> 'std_msgs/msg/Float32MultiArray', as rosbags names types."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _idl_types(text: str, parse: Any) -> dict:
    """One IDL text, or several separated the way rosbag2 concatenates them."""
    sep = "=" * 80 + "\n"
    if not text.startswith(f"{sep}IDL: "):
        return parse(text)
    types: dict = {}
    for part in text.split(sep)[1:]:
        types.update(parse(part.split("\n", 1)[1]))
    return types


def _one_line(exc: BaseException) -> str:
    """A library's exception as words: no tuple or list reprs ("('Header could not be read.',)")."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    text = re.sub(r"""\(['"](.*?)['"],\)""", r"\1", text)
    text = re.sub(r"""\[['"](.*?)['"]\]""", r"\1", text)
    return text[:200]
