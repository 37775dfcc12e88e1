"""Dataset manifests: `manifest.csv` with columns file,label,subject (+ any extra columns).

The same format is read by `import` (a foreign dataset), written by `import` and `synth dataset`,
and read by `train` and `evaluate`. `file` is relative to the manifest's directory.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from etouch_tools.errors import InvalidDataError

REQUIRED_COLUMNS = ("file", "label", "subject")
# Columns of the synthetic dataset's manifest, kept in this order when present.
STANDARD_COLUMNS = ("file", "label", "subject", "seed", "split")


def read_manifest(
    path: Path | str, *, problems: list[str] | None = None, lines: list[int] | None = None
) -> tuple[list[str], list[dict[str, str]]]:
    """(column names, one dict per row). Raises InvalidDataError for a missing or malformed file;
    with `problems`, a row with the wrong number of cells is one line there and is skipped.
    `lines` receives the file line number of each row returned."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            columns = [c.strip() for c in reader.fieldnames or []]
            reader.fieldnames = columns
            rows = []
            for row in reader:
                line = reader.line_num
                if None in row or any(v is None for v in row.values()):
                    message = f"{path}: line {line} has a different number of cells than the header"
                    if problems is None:
                        raise InvalidDataError(message)
                    problems.append(message)
                    continue
                rows.append({k: v.strip() for k, v in row.items()})
                if lines is not None:
                    lines.append(line)
    except FileNotFoundError:
        raise InvalidDataError(f"{path}: no manifest (expected a manifest.csv with columns file,label,subject)") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InvalidDataError(f"{path}: not a readable CSV manifest ({exc})") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise InvalidDataError(f"{path}: manifest lacks column(s) {', '.join(missing)} (has {', '.join(columns) or 'none'})")
    return columns, rows


def ordered_columns(columns: list[str]) -> list[str]:
    """The standard columns first (those present, in their order), then the rest as given."""
    first = [c for c in STANDARD_COLUMNS if c in columns or c in REQUIRED_COLUMNS]
    return list(dict.fromkeys(first + [c for c in columns if c not in first]))  # each column once


def write_manifest(path: Path | str, rows: list[dict[str, str]], columns: list[str]) -> None:
    """Write atomically (a temporary file renamed over the target)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="raise", lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({c: row.get(c, "") for c in columns})
    os.replace(tmp, path)
