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


def _read_csv(path: Path, grid: tuple[int, int] | None, rate_hz: float | None) -> Capture:
    if grid is None:
        raise InvalidDataError(f"{path}: a .csv capture needs the grid (--grid ROWSxCOLS)")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidDataError(f"{path}: cannot read ({exc})") from None
    if not rows:
        raise InvalidDataError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if any(cell.strip() for cell in r)]
    if any(len(r) != len(header) for r in body):
        line = next(i for i, r in enumerate(rows[1:], start=2) if len(r) != len(header) and any(c.strip() for c in r))
        raise InvalidDataError(f"{path}: line {line} has a different number of columns than the header")
    try:
        table = np.array([[float(cell) for cell in r] for r in body], dtype=np.float64).reshape(len(body), len(header))
    except ValueError as exc:
        raise InvalidDataError(f"{path}: a value is not a number ({exc})") from None
    temp_cols = [i for i, h in enumerate(header) if h.lower().startswith(TEMPERATURE_PREFIX)]
    elec_cols = [i for i, h in enumerate(header) if h.lower().startswith(ELECTROSTATIC_PREFIX)]
    time_col = [i for i, h in enumerate(header) if h == "time_s"]
    taxel_cols = [i for i in range(len(header)) if i not in {*temp_cols, *elec_cols, *time_col}]
    rows_n, cols_n = grid
    if len(taxel_cols) != rows_n * cols_n:
        raise InvalidDataError(
            f"{path}: {len(taxel_cols)} taxel columns, but the grid {rows_n}x{cols_n} needs {rows_n * cols_n}"
        )
    time_s = _times(path, table[:, time_col[0]] if time_col else None, len(body), rate_hz)
    return Capture(
        path,
        time_s,
        table[:, taxel_cols].reshape(len(body), rows_n, cols_n).astype(np.float32),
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


MAX_META_CHARS = 65_536  # the meta JSON is copied into every session's metadata: bounded


def _meta(path: Path, meta: np.ndarray | None) -> dict[str, Any]:
    if meta is None:
        return {}
    text = str(meta.item() if isinstance(meta, np.ndarray) and meta.size == 1 else meta)
    if len(text) > MAX_META_CHARS:
        raise InvalidDataError(f"{path}: meta is {len(text)} characters of JSON; at most {MAX_META_CHARS}")
    try:
        parsed = json.loads(text)
    except ValueError as exc:
        raise InvalidDataError(f"{path}: meta is not a JSON string ({exc})") from None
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
    steps = np.diff(time_s)
    if (steps <= 0).any():
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise InvalidDataError(
            f"{path}: time_s is not strictly increasing (frame {i}: {time_s[i]} s after {time_s[i - 1]} s)"
        )
    time_ns = np.round(time_s * 1e9)
    if (np.diff(time_ns) <= 0).any():
        raise InvalidDataError(f"{path}: two frames are less than 1 ns apart")
