"""Writers: CSV (stdlib) and Parquet (pyarrow, extra `[fleet]`); a decisions dataset by date.

Every file is written through session/atomic (a temp name beside its target, renamed), so a
reader (or a killed worker) never sees half a table; an existing table is replaced only with
`overwrite` (the decisions dataset's own files are, by design: a re-run replaces its rows).
"""

from __future__ import annotations

import csv
import hashlib
from collections import Counter
from datetime import date, datetime, timezone
from pathlib import Path
from typing import Any

from etouch_tools.errors import EtouchError
from etouch_tools.outpath import stem_of
from etouch_tools.session.atomic import atomic_open
from etouch_tools.tables.columns import Columns

FLEET_EXTRA_HINT = "pip install 'etouch-tools[fleet]'"
DECISIONS_SUBDIR = "decisions"
SESSIONS_FILE = "sessions.parquet"


def require_pyarrow() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401 - the submodule the writers use
    except ImportError:
        raise EtouchError(f"Parquet output needs pyarrow, which is not installed: {FLEET_EXTRA_HINT}") from None
    return pyarrow


# -- CSV -------------------------------------------------------------------------------------------


FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")  # a spreadsheet runs a cell starting so as a formula


def _csv_text(text: str) -> str:
    """A text cell as spreadsheets must not execute it: one leading ' before a formula start (OWASP's
    CSV-injection rule; Excel, LibreOffice and Google Sheets show the text, without the quote)."""
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def _csv_value(value: Any, type_name: str) -> str:
    if value is None:
        return ""
    if type_name == "string":
        return _csv_text(str(value))
    if type_name == "bool":
        return "true" if value else "false"
    if type_name == "date":
        return value.isoformat() if isinstance(value, date) else str(value)
    if type_name.startswith("timestamp"):
        seconds, ns = divmod(int(value), 1_000_000_000)
        return datetime.fromtimestamp(seconds, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S") + f".{ns:09d}Z"
    return repr(value) if isinstance(value, float) else str(value)


def write_csv(table: Columns, path: Path | str, *, overwrite: bool = False) -> Path:
    """A header row, then one row per table row; nulls are empty fields, timestamps ISO 8601 UTC, text
    that a spreadsheet would run as a formula prefixed with ' (`_csv_text`)."""
    path = Path(path)
    types = list(table.types.values())
    with atomic_open(path, "w", overwrite=overwrite, fsync=True, newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow([_csv_text(n) for n in table.names])
        for row in table.rows():
            out.writerow([_csv_value(v, t) for v, t in zip(row, types)])
    return path


# -- Parquet ---------------------------------------------------------------------------------------


def arrow_table(table: Columns) -> Any:
    pa = require_pyarrow()
    arrow_types = {
        "string": pa.string(), "int16": pa.int16(), "int32": pa.int32(), "int64": pa.int64(), "float32": pa.float32(),
        "float64": pa.float64(), "bool": pa.bool_(), "date": pa.date32(),
    }
    arrays, fields = [], []
    for name, type_name in table.types.items():
        values = table.data[name]
        if type_name.startswith("timestamp"):
            array = pa.array(values, pa.int64()).cast(pa.timestamp("ns", tz="UTC"))
        else:
            array = pa.array(values, arrow_types[type_name])
        arrays.append(array)
        fields.append(pa.field(name, array.type))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def write_parquet(table: Columns, path: Path | str, *, overwrite: bool = False) -> Path:
    path = Path(path)
    require_pyarrow()
    import pyarrow.parquet as pq

    arrow = arrow_table(table)
    with atomic_open(path, "wb", overwrite=overwrite, fsync=True) as f:
        pq.write_table(arrow, f, compression="zstd")
    return path


# -- the decisions dataset -------------------------------------------------------------------------


def fragment_path(root: Path, decisions: Columns, *, output: Path) -> Path:
    """DIR/decisions/date=YYYY-MM-DD/<output stem>-<hash of its path>.parquet: one file per classified
    file, so re-running a file replaces its rows and two same-named files in different folders
    do not collide."""
    day = decisions.data["date"][0] if len(decisions) else None
    day_text = day.isoformat() if isinstance(day, date) else "unknown"
    return Path(root) / DECISIONS_SUBDIR / f"date={day_text}" / _fragment_name(output)


def _fragment_name(output: Path) -> str:
    digest = hashlib.sha1(str(Path(output).resolve()).encode()).hexdigest()[:10]
    return f"{stem_of(output)}-{digest}.parquet"


def has_fragment(root: Path | str, *, output: Path) -> bool:
    """Does the dataset hold a fragment of this output (under any date)?"""
    return any((Path(root) / DECISIONS_SUBDIR).glob(f"date=*/{_fragment_name(output)}"))


def write_fragment(root: Path | str, decisions: Columns, *, output: Path) -> Path:
    """Write one file's decisions into the dataset (hive partition `date`; the column lives in the path)."""
    path = fragment_path(Path(root), decisions, output=output)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_parquet(decisions.drop("date"), path, overwrite=True)


def read_sessions(root: Path | str) -> dict[str, Columns]:
    """An earlier run's sessions.parquet as one-row tables by `source_file` (names found once only),
    so a run that skips an up-to-date output can keep its row without reading the output again."""
    path = Path(root) / SESSIONS_FILE
    if not path.is_file():
        return {}
    pa = require_pyarrow()
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    types = {f.name: _type_name(pa, f.type) for f in table.schema}
    data = {name: (table.column(name).cast(pa.int64()) if t.startswith("timestamp") else table.column(name)).to_pylist()
            for name, t in types.items()}
    names = data.get("source_file", [])
    once = {name for name, n in Counter(names).items() if n == 1}
    return {name: Columns(dict(types), {c: [v[k]] for c, v in data.items()}) for k, name in enumerate(names) if name in once}


def _type_name(pa: Any, arrow_type: Any) -> str:
    if pa.types.is_timestamp(arrow_type):
        return "timestamp[ns, UTC]"
    if pa.types.is_date32(arrow_type):
        return "date"
    return {"string": "string", "large_string": "string", "int16": "int16", "int32": "int32", "int64": "int64",
            "float": "float32", "double": "float64", "bool": "bool"}[str(arrow_type)]


def write_sessions(root: Path | str, rows: list[Columns]) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    return write_parquet(Columns.concat(rows), root / SESSIONS_FILE, overwrite=True)
