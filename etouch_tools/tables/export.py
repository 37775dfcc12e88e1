"""`export`'s decisions: the files it reads (a directory as the files of its kind inside it) and
their decisions as one CSV or Parquet table.

    from etouch_tools.tables.export import export_decisions
    written = export_decisions(["out/"], "decisions.parquet")    # written.path, written.rows
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from etouch_tools.errors import InvalidDataError


def expand_files(paths: Sequence[Path | str], *, classified: bool) -> list[Path]:
    """Files as given; a directory -> its classified files (NAME.etouch.mcap) for the decisions, its
    sessions for the frames (as `classify` reads a directory; its outputs when it holds only those)."""
    from etouch_tools.classify.batch import expand_inputs

    out: list[Path] = []
    for path in map(Path, paths):
        if not path.is_dir():
            out.append(path)
            continue
        found = sorted(p for p in path.rglob("*.etouch.mcap") if not p.name.startswith("."))
        if not classified:
            outputs = set(found)
            if any(not p.name.startswith(".") and p not in outputs for p in path.rglob("*.mcap")):
                found = expand_inputs([path])  # sessions beside the outputs: classify's reading of a folder
        if not found:
            what = "classified files (NAME.etouch.mcap; run classify first)" if classified else ".mcap session files"
            raise InvalidDataError(f"{path}: directory holds no {what}")
        out.extend(found)
    return list(dict.fromkeys(out))


FORMATS = ("csv", "parquet")


@dataclass(frozen=True)
class TableWritten:
    path: Path
    rows: int
    files: int


def export_decisions(files: Sequence[Path | str], out: Path | str, *, file_format: str | None = None,
                     overwrite: bool = False) -> TableWritten:
    """One row per decision of every classified file (directories: their NAME.etouch.mcap files) as
    CSV or Parquet (`file_format`, default OUT's suffix; Parquet needs the [fleet] extra). An
    existing OUT is refused (OutputExistsError) before any input is read, unless `overwrite`."""
    from etouch_tools.session.atomic import check_new_output
    from etouch_tools.tables.columns import Columns
    from etouch_tools.tables.decisions import decision_table
    from etouch_tools.tables.writers import require_pyarrow, write_csv, write_parquet

    out = Path(out)
    kind = file_format or out.suffix.lstrip(".").lower()
    if kind not in FORMATS:
        raise InvalidDataError(f"{out}: write decisions as .csv or .parquet (or name the format)")
    if kind == "parquet":
        require_pyarrow()  # the extra's hint before any work
    check_new_output(out, overwrite=overwrite)
    paths = expand_files(files, classified=True)
    table = Columns.concat([decision_table(f) for f in paths])
    written = write_csv(table, out, overwrite=overwrite) if kind == "csv" else write_parquet(table, out, overwrite=overwrite)
    return TableWritten(Path(written), len(table), len(paths))
