"""Reading one capture of a foreign dataset (.npz or .csv) and checking it.

Every problem raises InvalidDataError with one line naming the file and what is wrong;
the importer reports it and goes on with the next capture.
"""

from __future__ import annotations

import csv
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.session import limits

MAX_TIME_S = 2**31 - 1  # the seconds of builtin_interfaces/Time (int32): ~68 years
MAX_GRID_SIDE = 2**16 - 1  # SkinLayout rows and cols are uint16
NPZ_MEMBERS = 64
TEMPERATURE_PREFIX = "temperature"
ELECTROSTATIC_PREFIX = "electrostatic"


@dataclass
class Capture:
    """One recorded touch, as the source gives it (times in seconds, its own units)."""

    path: Path
    time_s: np.ndarray  # (T,) float64, strictly increasing
    pressure: np.ndarray  # (T, rows, cols) float32
    temperature: np.ndarray  # (T, k) float32, k may be 0
    electrostatic: np.ndarray  # (T, m) float32, m may be 0
    meta: dict[str, Any] = field(default_factory=dict)
    temperature_names: tuple[str, ...] = ()
    electrostatic_names: tuple[str, ...] = ()

    @property
    def frame_count(self) -> int:
        return len(self.time_s)


def parse_grid(text: str) -> tuple[int, int]:
    """'19x27' -> (19, 27)."""
    parts = text.lower().replace("*", "x").split("x")
    try:
        rows, cols = (int(p) for p in parts)
    except ValueError:
        raise InvalidDataError(f"grid {text!r} is not ROWSxCOLS (for example 19x27)") from None
    if rows < 1 or cols < 1:
        raise InvalidDataError(f"grid {text!r} must have at least one row and one column")
    return rows, cols


def read_capture(path: Path, *, grid: tuple[int, int] | None = None, rate_hz: float | None = None) -> Capture:
    """Read and check a capture; `grid` is needed for .csv, `rate_hz` when there is no time_s."""
    if not path.is_file():
        raise InvalidDataError(f"{path}: file not found")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        capture = _read_npz(path, rate_hz)
    elif suffix == ".csv":
        capture = _read_csv(path, grid, rate_hz)
    else:
        raise InvalidDataError(f"{path}: unknown capture format {suffix!r} (expected .npz or .csv)")
    check_capture(capture)
    return capture


def _read_npz(path: Path, rate_hz: float | None) -> Capture:
    if not zipfile.is_zipfile(path):
        raise InvalidDataError(f"{path}: not a readable .npz (not a zip archive)")
    _check_npz_sizes(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise InvalidDataError(f"{path}: not a readable .npz ({exc})") from None
    if "pressure" not in arrays:
        raise InvalidDataError(f"{path}: no 'pressure' array (has {', '.join(sorted(arrays)) or 'nothing'})")
    pressure = _numeric(path, "pressure", arrays["pressure"])
    if pressure.ndim != 3:
        raise InvalidDataError(f"{path}: pressure must be (T, rows, cols); got shape {pressure.shape}")
    frames = pressure.shape[0]
    time_s = _times(path, arrays.get("time_s"), frames, rate_hz)
    temperature = _channels(path, "temperature", arrays.get("temperature"), frames)
    electrostatic = _channels(path, "electrostatic", arrays.get("electrostatic"), frames)
    meta = _meta(path, arrays.get("meta"))
    return Capture(
        path,
        time_s,
        pressure.astype(np.float32),
        temperature,
        electrostatic,
        meta,
        _names(path, meta, "temperature_names", temperature.shape[1], "T"),
        _names(path, meta, "electrostatic_names", electrostatic.shape[1], "E"),
    )


def _check_npz_sizes(path: Path) -> None:
    """Every member's inflated size and every `.npy` header's shape checked before numpy allocates
    (a few MB of zip can inflate to GiB; a header can claim TiB)."""
    cap = limits.current().array_bytes
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            if len(infos) > NPZ_MEMBERS:
                raise InvalidDataError(f"{path}: {len(infos)} members; a capture .npz holds a few arrays")
            total = sum(info.file_size for info in infos)
            if total > cap:
                raise InvalidDataError(f"{path}: its arrays inflate to {total} bytes, over the "
                                       f"{cap >> 20} MiB array limit (raise it with {limits.env_name('array')})")
            for info in infos:
                with zf.open(info) as fh:
                    _check_npy_header(path, info, fh)
    except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError) as exc:
        raise InvalidDataError(f"{path}: not a readable .npz ({exc})") from None


def _check_npy_header(path: Path, info: zipfile.ZipInfo, fh: Any) -> None:
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        shape, _fortran, dtype = (fmt.read_array_header_1_0(fh) if version == (1, 0) else fmt.read_array_header_2_0(fh))
    except (ValueError, SyntaxError, TypeError) as exc:
        raise InvalidDataError(f"{path}: {info.filename} is not a readable .npy ({str(exc)[:120]})") from None
    need = int(np.prod([int(n) for n in shape], dtype=object)) * dtype.itemsize if shape else dtype.itemsize
    held = info.file_size - fh.tell()
    if dtype.hasobject or need != held:
        raise InvalidDataError(f"{path}: {info.filename} says shape {tuple(shape)} of {dtype} ({need} bytes) "
                               f"but holds {held} bytes")


def _csv_lines(f: Any, path: Path) -> Any:
    """A text file's lines, each bounded (a 'very wide row' is refused before it is split)."""
    cap = limits.CSV_FIELD_BYTES * 16
    for number in range(1, 1 << 62):
        line = f.readline(cap + 1)
        if not line:
            return
        if len(line) > cap:
            raise InvalidDataError(f"{path}: line {number} is longer than {cap >> 20} MiB")
        yield line


def _read_csv_table(path: Path) -> tuple[list[str], np.ndarray]:
    """Header and the (rows, columns) float64 table; numbers parsed a row at a time (bounded memory)."""
    cap = limits.current().array_bytes
    rows: list[np.ndarray] = []
    header: list[str] | None = None
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.reader(_csv_lines(f, path))
            for r in reader:
                if header is None:
                    header = [h.strip() for h in r]
                    if len(header) > limits.CSV_COLUMNS:
                        raise InvalidDataError(f"{path}: {len(header)} columns; at most {limits.CSV_COLUMNS}")
                    continue
                if not any(cell.strip() for cell in r):
                    continue
                if len(r) != len(header):
                    raise InvalidDataError(f"{path}: line {reader.line_num} has a different number of columns than the header")
                rows.append(_numbers(path, r, header, reader.line_num))
                if len(rows) * len(header) * 8 > cap:
                    raise InvalidDataError(f"{path}: more than {cap >> 20} MiB of numbers, over the array limit "
                                           f"(raise it with {limits.env_name('array')})")
    except csv.Error as exc:
        raise InvalidDataError(f"{path}: not a readable CSV ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidDataError(f"{path}: cannot read ({exc})") from None
    if header is None:
        raise InvalidDataError(f"{path}: empty file")
    return header, np.array(rows, np.float64).reshape(len(rows), len(header))


def _numbers(path: Path, row: list[str], header: list[str], line: int) -> np.ndarray:
    try:
        return np.array(row, dtype=np.float64)
    except ValueError:
        col = next(i for i, cell in enumerate(row) if not _is_number(cell))
        # the column is named, never the cell: it may hold anything
        raise InvalidDataError(f"{path}: line {line}, column {col + 1} ({header[col][:40]!r}): not a number") from None


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_csv(path: Path, grid: tuple[int, int] | None, rate_hz: float | None) -> Capture:
    if grid is None:
        raise InvalidDataError(f"{path}: a .csv capture needs the grid (--grid ROWSxCOLS)")
    header, table = _read_csv_table(path)
    temp_cols = [i for i, h in enumerate(header) if h.lower().startswith(TEMPERATURE_PREFIX)]
    elec_cols = [i for i, h in enumerate(header) if h.lower().startswith(ELECTROSTATIC_PREFIX)]
    time_col = [i for i, h in enumerate(header) if h == "time_s"]
    other = {*temp_cols, *elec_cols, *time_col}  # once: a set per column is quadratic in a 70,000-wide file
    taxel_cols = [i for i in range(len(header)) if i not in other]
    rows_n, cols_n = grid
    if len(taxel_cols) != rows_n * cols_n:
        raise InvalidDataError(
            f"{path}: {len(taxel_cols)} taxel columns, but the grid {rows_n}x{cols_n} needs {rows_n * cols_n}"
        )
    time_s = _times(path, table[:, time_col[0]] if time_col else None, len(table), rate_hz)
    return Capture(
        path,
        time_s,
        table[:, taxel_cols].reshape(len(table), rows_n, cols_n).astype(np.float32),
        table[:, temp_cols].astype(np.float32),
        table[:, elec_cols].astype(np.float32),
        {},
        tuple(header[i] for i in temp_cols),
        tuple(header[i] for i in elec_cols),
    )


def _numeric(path: Path, name: str, array: np.ndarray) -> np.ndarray:
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise InvalidDataError(f"{path}: {name} is {array.dtype}, not numbers")
    return array


def _times(path: Path, time_s: np.ndarray | None, frames: int, rate_hz: float | None) -> np.ndarray:
    if time_s is None:
        if rate_hz is None:
            raise InvalidDataError(f"{path}: no time_s; give --rate-hz to time the frames")
        return np.arange(frames, dtype=np.float64) / rate_hz
    time_s = _numeric(path, "time_s", np.asarray(time_s))
    if time_s.shape != (frames,):
        raise InvalidDataError(f"{path}: time_s has shape {time_s.shape}, but pressure has {frames} frames")
    return time_s.astype(np.float64)


def _channels(path: Path, name: str, values: np.ndarray | None, frames: int) -> np.ndarray:
    if values is None:
        return np.zeros((frames, 0), np.float32)
    values = _numeric(path, name, values)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] != frames:
        raise InvalidDataError(f"{path}: {name} must be (T, k) with T = {frames} frames; got shape {values.shape}")
    return values.astype(np.float32)


def _meta(path: Path, meta: np.ndarray | None) -> dict[str, Any]:
    if meta is None:
        return {}
    try:
        parsed = json.loads(str(meta.item() if isinstance(meta, np.ndarray) else meta))
    except ValueError as exc:
        raise InvalidDataError(f"{path}: meta is not a JSON string ({exc})") from None
    except RecursionError:
        raise InvalidDataError(f"{path}: meta is nested too deeply to be read") from None
    if not isinstance(parsed, dict):
        raise InvalidDataError(f"{path}: meta must be a JSON object")
    return parsed


def _names(path: Path, meta: dict[str, Any], key: str, count: int, prefix: str) -> tuple[str, ...]:
    names = meta.get(key)
    if names is None:
        return tuple(f"{prefix}{i:02d}" for i in range(count))
    if not isinstance(names, list) or len(names) != count:
        raise InvalidDataError(f"{path}: meta {key} must list {count} names")
    return tuple(str(n) for n in names)


def check_capture(capture: Capture) -> None:
    """Raise InvalidDataError for an empty capture, NaN/inf values or times that do not increase."""
    path, time_s = capture.path, capture.time_s
    if capture.frame_count == 0:
        raise InvalidDataError(f"{path}: holds no frames")
    for name, values in (
        ("time_s", time_s),
        ("pressure", capture.pressure),
        ("temperature", capture.temperature),
        ("electrostatic", capture.electrostatic),
    ):
        finite = np.isfinite(values).reshape(len(values), -1).all(axis=1)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            raise InvalidDataError(
                f"{path}: {name} holds NaN or infinite values in {len(bad)} frame(s), first frame {int(bad[0])}"
            )
    if time_s[0] < 0:
        raise InvalidDataError(f"{path}: time_s starts at {time_s[0]} s; times must be >= 0")
    if time_s[-1] > MAX_TIME_S or time_s.max() > MAX_TIME_S:
        raise InvalidDataError(f"{path}: time_s reaches {time_s.max():.6g} s; times must stay below {MAX_TIME_S} s (int32 seconds)")
    _, rows, cols = capture.pressure.shape
    if rows > MAX_GRID_SIDE or cols > MAX_GRID_SIDE:
        raise InvalidDataError(f"{path}: a {rows}x{cols} grid; rows and cols must be at most {MAX_GRID_SIDE} (uint16)")
    steps = np.diff(time_s)
    if (steps <= 0).any():
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise InvalidDataError(
            f"{path}: time_s is not strictly increasing (frame {i}: {time_s[i]} s after {time_s[i - 1]} s)"
        )
    time_ns = np.round(time_s * 1e9)
    if (np.diff(time_ns) <= 0).any():
        raise InvalidDataError(f"{path}: two frames are less than 1 ns apart")
