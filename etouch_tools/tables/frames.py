"""Session frames as a table (Parquet) or as arrays (NPZ), for code that loads data without MCAP.

`export SESSIONS... --frames --parquet OUT` writes one row per frame:

| column | type | what |
|---|---|---|
| `session_id` | string | the session's id (its `session` metadata; else the file name) |
| `source_file` | string | the session file's name |
| `frame` | int64 | index of the frame in its session |
| `log_time_ns` | int64 | acquisition time, ns since the UNIX epoch |
| `time` | timestamp[ns, UTC] | the same instant, typed for SQL engines |
| `t_s` | float64 | seconds since the session's first frame |
| `sequence` | uint64 | the device's frame counter |
| `pressure_kpa` | fixed_size_list<float32>[rows*cols] | the pressure grid, row-major (field metadata: `rows`, `cols`) |
| `temperature_c` | fixed_size_list<float32>[k] | one value per thermal pad |
| `electrostatic` | fixed_size_list<float32>[m] | proximity 0-1, one per electrode |
| `truth` | string (null: unlabelled) | the truth label covering the frame's time |

`--frames --npz OUT` writes the same as arrays: `pressure_kpa` (N, rows, cols), `temperature_c`
(N, k), `electrostatic` (N, m) float32; `log_time_ns` int64, `t_s` float64, `sequence` uint64,
`frame` int64, `session` int32 (index into `session_ids`) and `truth` int16 (index into
`class_names`, -1 unlabelled), all (N,); plus `session_ids`, `source_files` and `class_names`.

Sessions are read through `SessionReader` block by block; the Parquet file is written as it goes
(flat memory), the NPZ arrays are filled in place (memory: the frames themselves, about 0.8 kB a
frame for the canonical skin). Both outputs go through the one atomic write.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Sequence
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.classes import default_classes, names_of_label_map, union_of_label_maps
from etouch_tools.errors import LayoutMismatchError
from etouch_tools.session.atomic import atomic_open, atomic_path, check_new_output
from etouch_tools.session.model import FrameBlock, TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.tables.decisions import _truth_at
from etouch_tools.tables.writers import require_pyarrow

FRAMES_PER_BLOCK = 16384  # ~13 MB of canonical frames per Parquet row group


@dataclass
class FramesReport:
    out: Path
    sessions: int
    frames: int
    shape: tuple[int, int, int, int]  # rows, cols, temperature channels, electrostatic channels


@dataclass
class _Session:
    path: Path
    session_id: str
    labels: list[TouchLabel]
    frames: int
    shape: tuple[int, int, int, int]
    classes: tuple[str, ...]  # its label map's names, in id order


def _open(path: Path, reader: SessionReader) -> _Session:
    layout = reader.layout()
    meta = reader.metadata().get(wk.METADATA_SESSION, {})
    frames = reader.channels().get(wk.TOPIC_FRAME, ("", 0))[1]
    shape = (layout.rows, layout.cols, layout.temperature_count, layout.electrostatic_count)
    label_map = reader.metadata().get(wk.METADATA_LABEL_MAP)
    classes = names_of_label_map(label_map, where=f"{path}: label_map") if label_map else default_classes()
    return _Session(path, str(meta.get("session_id") or path.name.split(".")[0]), reader.labels(), int(frames), shape, classes)


def _check_shape(sessions_shape: tuple | None, s: _Session) -> tuple:
    if sessions_shape is not None and s.shape != sessions_shape:
        raise LayoutMismatchError(
            f"{s.path}: its skin is {s.shape[0]}x{s.shape[1]} taxels, {s.shape[2]} temperature and {s.shape[3]} "
            f"electrostatic channels; the sessions before it have {sessions_shape}: export them separately")
    return s.shape


def _blocks(reader: SessionReader):
    """Frames in blocks; a file whose frames disagree with its layout is refused by the reader's checks."""
    yield from reader.iter_frame_blocks(frames_per_block=FRAMES_PER_BLOCK)


def export_frames_parquet(paths: Sequence[Path | str], out: Path | str, *, overwrite: bool = False) -> FramesReport:
    """One row per frame of every session (see the module docstring for the columns).

    A second thread compresses and writes the row groups while the next frames are read (both
    release the GIL in zstd), so the export costs little more than the slower of the two."""
    pa = require_pyarrow()
    import pyarrow.parquet as pq

    out = check_new_output(out, overwrite=overwrite)
    total, shape = 0, None
    with atomic_path(out, overwrite=overwrite) as tmp, _BatchWriter(pq, tmp) as writer:
        for path in map(Path, paths):
            with SessionReader(path) as reader:
                s = _open(path, reader)
                shape = _check_shape(shape, s)
                done, first_ns = 0, None
                for block in _blocks(reader):
                    first_ns = int(block.log_time_ns[0]) if first_ns is None else first_ns
                    writer.put(_record_batch(pa, s, block, done, first_ns))
                    done += len(block)
                total += done
        if not writer.started:  # no frames anywhere: an empty table with the columns
            writer.put(pa.RecordBatch.from_pylist([], schema=_schema(pa, shape or (0, 0, 0, 0))))
    return FramesReport(out, len(paths), total, shape or (0, 0, 0, 0))


class _BatchWriter:
    """Record batches into one Parquet file on a thread of its own (at most two waiting)."""

    def __init__(self, pq: Any, path: Path) -> None:
        self.pq, self.path, self.started = pq, path, False
        self._queue: queue.Queue = queue.Queue(maxsize=2)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="etouch-parquet-writer", daemon=True)

    def __enter__(self) -> _BatchWriter:
        return self

    def put(self, batch: Any) -> None:
        if not self.started:
            self.started = True
            self._thread.start()
        if self._error is not None:
            raise self._error
        self._queue.put(batch)

    def _run(self) -> None:
        writer = None
        try:
            while (batch := self._queue.get()) is not None:
                if writer is None:
                    writer = self.pq.ParquetWriter(self.path, batch.schema, compression="zstd")
                writer.write_batch(batch)
        except BaseException as exc:  # noqa: BLE001 - raised again on the reading thread
            self._error = exc
            while self._queue.get() is not None:  # let the producer finish
                pass
        finally:
            if writer is not None:
                writer.close()

    def __exit__(self, *exc: object) -> None:
        if self.started:
            self._queue.put(None)
            self._thread.join()
        if self._error is not None and exc[0] is None:
            raise self._error


def _schema(pa: Any, shape: tuple[int, int, int, int]) -> Any:
    rows, cols, k, m = shape
    return pa.schema([
        pa.field("session_id", pa.string()), pa.field("source_file", pa.string()), pa.field("frame", pa.int64()),
        pa.field("log_time_ns", pa.int64()), pa.field("time", pa.timestamp("ns", tz="UTC")), pa.field("t_s", pa.float64()),
        pa.field("sequence", pa.uint64()),
        pa.field("pressure_kpa", pa.list_(pa.float32(), rows * cols), metadata={"rows": str(rows), "cols": str(cols)}),
        pa.field("temperature_c", pa.list_(pa.float32(), k)), pa.field("electrostatic", pa.list_(pa.float32(), m)),
        pa.field("truth", pa.string()),
    ])


def _fixed_list(pa: Any, values: np.ndarray, width: int) -> Any:
    flat = np.ascontiguousarray(values, np.float32).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), width)


def _record_batch(pa: Any, s: _Session, block: FrameBlock, first_frame: int, first_ns: int) -> Any:
    n = len(block)
    rows, cols, k, m = s.shape
    t = np.asarray(block.log_time_ns, np.int64)
    columns = [
        pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)), pa.array([s.session_id])).cast(pa.string()),
        pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)), pa.array([s.path.name])).cast(pa.string()),
        pa.array(np.arange(first_frame, first_frame + n, dtype=np.int64)),
        pa.array(t), pa.array(t).cast(pa.timestamp("ns", tz="UTC")), pa.array((t - first_ns) / 1e9),
        pa.array(np.asarray(block.sequence, np.uint64)),
        _fixed_list(pa, block.pressure_kpa, rows * cols), _fixed_list(pa, block.temperature_c, k),
        _fixed_list(pa, block.electrostatic, m),
        pa.array(_truth_at(s.labels, t), pa.string()),
    ]
    return pa.RecordBatch.from_arrays(columns, schema=_schema(pa, s.shape))


def export_frames_npz(paths: Sequence[Path | str], out: Path | str, *, overwrite: bool = False) -> FramesReport:
    """Every session's frames as arrays in one `.npz` (see the module docstring for the names)."""
    out = check_new_output(out, overwrite=overwrite)
    sessions: list[_Session] = []
    shape = None
    for path in map(Path, paths):  # first the sizes, so the arrays are allocated once
        with SessionReader(path) as reader:
            sessions.append(_open(path, reader))
            shape = _check_shape(shape, sessions[-1])
    rows, cols, k, m = shape or (0, 0, 0, 0)
    n = sum(s.frames for s in sessions)
    class_names = _class_names(sessions)
    arrays: dict[str, Any] = {
        "pressure_kpa": np.zeros((n, rows, cols), np.float32), "temperature_c": np.zeros((n, k), np.float32),
        "electrostatic": np.zeros((n, m), np.float32), "log_time_ns": np.zeros(n, np.int64), "t_s": np.zeros(n),
        "sequence": np.zeros(n, np.uint64), "frame": np.zeros(n, np.int64), "session": np.zeros(n, np.int32),
        "truth": np.full(n, -1, np.int16),
    }
    at = 0
    for index, s in enumerate(sessions):
        with SessionReader(s.path) as reader:
            done, first_ns = 0, None
            for block in _blocks(reader):
                j = slice(at, at + len(block))
                if j.stop > n:
                    raise LayoutMismatchError(f"{s.path}: holds more frames than its summary counts; run `etouch-tools recover`")
                t = np.asarray(block.log_time_ns, np.int64)
                first_ns = int(t[0]) if first_ns is None else first_ns
                arrays["pressure_kpa"][j], arrays["temperature_c"][j] = block.pressure_kpa, block.temperature_c
                arrays["electrostatic"][j], arrays["log_time_ns"][j], arrays["t_s"][j] = block.electrostatic, t, (t - first_ns) / 1e9
                arrays["sequence"][j], arrays["frame"][j] = block.sequence, np.arange(done, done + len(block))
                arrays["session"][j] = index
                arrays["truth"][j] = [-1 if c is None else class_names.index(c) for c in _truth_at(s.labels, t)]
                at, done = at + len(block), done + len(block)
    arrays = {name: a[:at] for name, a in arrays.items()}
    arrays.update(session_ids=np.array([s.session_id for s in sessions]), source_files=np.array([s.path.name for s in sessions]),
                  class_names=np.array(class_names))
    with atomic_open(out, "wb", overwrite=overwrite) as f:
        np.savez(f, **arrays)
    return FramesReport(out, len(sessions), at, shape or (0, 0, 0, 0))


def _class_names(sessions: list[_Session]) -> list[str]:
    """The sessions' class set (their label maps, `classes.union_of_label_maps`), then any label
    name none of them lists, by name."""
    names = list(union_of_label_maps(s.classes for s in sessions))
    seen = {label.class_name for s in sessions for label in s.labels}
    return names + sorted(seen - set(names))
