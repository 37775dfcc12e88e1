"""The dataset folder: the one home of its names, its manifest and its containment rule.

A dataset folder holds `manifest.csv` (columns file,label,subject + any extra columns; `file` is
relative to the folder), usually `sessions/*.mcap` and `label_map.json`. `import` reads one (a
foreign dataset) and writes one, `dataset` and `synth dataset` write one, `train`, `evaluate`
and `study` read one: all through this module, so they agree on what a manifest is.

Every path a manifest names is resolved *inside* the folder (`member_path`): `..`, absolute
paths and symlinks leading out of it are refused, so a dataset from elsewhere cannot make the tool
read (and copy into a session, or print) a file outside it.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path

from etouch_tools.errors import InvalidDataError

MANIFEST_NAME = "manifest.csv"
LABEL_MAP_NAME = "label_map.json"
SESSIONS_DIR = "sessions"
REQUIRED_COLUMNS = ("file", "label", "subject")
# Columns of the synthetic dataset's manifest, kept in this order when present.
STANDARD_COLUMNS = ("file", "label", "subject", "seed", "split")
MAX_CELL_CHARS = 4096  # a longer cell is no file name, label or subject: the manifest is refused


def has_manifest(folder: Path | str) -> bool:
    return (Path(folder) / MANIFEST_NAME).is_file()


def member_path(root: Path | str, name: str, *, where: str = "") -> Path:
    """ROOT/NAME when it stays inside ROOT (after resolving `..` and symlinks); else InvalidDataError.

    The message names the manifest entry, never the target's contents."""
    root = Path(root)
    where = where or str(root / MANIFEST_NAME)
    if not name:
        raise InvalidDataError(f"{where}: empty file name")
    if "\x00" in name or os.path.isabs(name) or Path(name).drive or name.startswith(("/", "\\")):
        raise InvalidDataError(f"{where}: file {_shown(name)} is an absolute path; a manifest names files inside its folder")
    path = root / name
    inside = root.resolve()
    try:
        path.resolve().relative_to(inside)
    except ValueError:
        raise InvalidDataError(f"{where}: file {_shown(name)} lies outside the dataset folder {root}; refused") from None
    except (OSError, RuntimeError):  # a symlink loop
        raise InvalidDataError(f"{where}: file {_shown(name)} cannot be resolved (a symlink loop?)") from None
    return path


def _shown(name: str) -> str:
    return repr(name if len(name) <= 120 else name[:120] + "...")


def read_manifest(
    path: Path | str, *, problems: list[str] | None = None, lines: list[int] | None = None,
    required: tuple[str, ...] = REQUIRED_COLUMNS,
) -> tuple[list[str], list[dict[str, str]]]:
    """(column names, one dict per row, cells stripped). Raises InvalidDataError for a missing or
    malformed file (the line, never a cell's text); with `problems`, a row with the wrong number
    of cells is one line there and is skipped. `lines` receives the file line of each row returned."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InvalidDataError(f"{path}: no manifest (expected a {MANIFEST_NAME} with columns {','.join(required)})") from None
    except UnicodeDecodeError:
        raise InvalidDataError(f"{path}: not a readable CSV manifest (not UTF-8 text)") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows: list[dict[str, str]] = []
    try:
        columns = [c.strip() for c in reader.fieldnames or []]
        reader.fieldnames = columns
        for row in reader:
            line = reader.line_num
            if None in row or any(v is None for v in row.values()):
                message = f"{path}: line {line} has a different number of cells than the header"
                if problems is None:
                    raise InvalidDataError(message)
                problems.append(message)
                continue
            if any(len(v) > MAX_CELL_CHARS for v in row.values()):
                raise InvalidDataError(f"{path}: line {line} has a cell over {MAX_CELL_CHARS} characters")
            rows.append({k: v.strip() for k, v in row.items()})
            if lines is not None:
                lines.append(line)
    except csv.Error:
        # csv's message quotes the text it choked on; a cell may be anything (a secret): the line only
        raise InvalidDataError(f"{path}: not a readable CSV manifest (line {reader.line_num})") from None
    if any(len(c) > MAX_CELL_CHARS for c in columns):
        raise InvalidDataError(f"{path}: the header has a cell over {MAX_CELL_CHARS} characters")
    missing = [c for c in required if c not in columns]
    if missing:
        has = ", ".join(columns) or "none"
        has = has if len(has) <= 200 else f"{len(columns)} column(s)"  # a header is short; a long one is no header
        raise InvalidDataError(f"{path}: manifest lacks column(s) {', '.join(missing)} (has {has})")
    return columns, rows


def ordered_columns(columns: list[str]) -> list[str]:
    """The standard columns first (those present, in their order), then the rest as given."""
    first = [c for c in STANDARD_COLUMNS if c in columns or c in REQUIRED_COLUMNS]
    return list(dict.fromkeys(first + [c for c in columns if c not in first]))  # each column once


def manifest_text(rows: list[dict[str, str]], columns: list[str] | tuple[str, ...]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(columns), extrasaction="raise", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: row.get(c, "") for c in columns})
    return out.getvalue()


def write_manifest(path: Path | str, rows: list[dict[str, str]], columns: list[str] | tuple[str, ...], *,
                   overwrite: bool = False) -> None:
    """Write atomically (session/atomic); an existing manifest only with `overwrite`."""
    from etouch_tools.session.atomic import write_text

    write_text(path, manifest_text(rows, columns), overwrite=overwrite)


def output_folder_overwrite(out_dir: Path | str, *, overwrite: bool, inputs: Sequence[Path] = ()) -> bool:
    """Whether `atomic_directory(out_dir)` may replace what is there: an empty folder always; a
    folder with anything in it only with `overwrite`, and never when an input lies inside it
    (replacing the folder would delete the input). Creates OUT_DIR's parent folders, as `-o a/b/c`
    always did."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    if not out_dir.is_dir():
        return overwrite
    if not any(out_dir.iterdir()):
        return True
    if overwrite:
        inside = out_dir.resolve()
        for path in inputs:
            resolved = Path(path).resolve()
            if resolved == inside or inside in resolved.parents:
                raise InvalidDataError(f"{path}: lies inside the output folder {out_dir}, which --overwrite would "
                                       "replace; write the output elsewhere")
    return overwrite


__all__ = [
    "LABEL_MAP_NAME", "MANIFEST_NAME", "REQUIRED_COLUMNS", "SESSIONS_DIR", "STANDARD_COLUMNS", "has_manifest",
    "manifest_text", "member_path", "ordered_columns", "output_folder_overwrite", "read_manifest", "write_manifest",
]
