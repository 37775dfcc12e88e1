"""`etouch-tools export`: the decisions of classified files as one CSV or Parquet table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import app, console, fail, guarded, printable


@app.command()
@guarded
def export(
    files: Annotated[list[Path], typer.Argument(help="Session files or directories of them (recursive): classified ones (NAME.etouch.mcap) for the decisions, any for --frames.", show_default=False)],
    *,
    csv: Annotated[Path | None, typer.Option("--csv", help="Write the table as CSV (header row; timestamps ISO 8601 UTC).")] = None,
    parquet: Annotated[Path | None, typer.Option("--parquet", help="Write the table as Parquet (needs the [fleet] extra: pyarrow).")] = None,
    frames: Annotated[bool, typer.Option("--frames", help="Export the frames instead of the decisions: one row per frame (--parquet) or arrays (--npz); columns in docs/export.md.")] = False,
    npz: Annotated[Path | None, typer.Option("--npz", help="With --frames: write the frames as NumPy arrays (.npz) with their time and truth-label vectors.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing output file.")] = False,
) -> None:
    """One row per decision of every file: session, robot, window start/end, class probabilities,
    estimate, behaviour command and the truth label where the file has one. Readable by pandas,
    Polars and DuckDB; the columns are listed in docs/fleet.md. With --frames: one row per frame
    (pressure grid, temperature, electrostatic, truth label), or the same as arrays. An existing
    output is refused (exit 1, left as it is) unless --overwrite.
    """
    from etouch_tools.session.atomic import check_new_output
    from etouch_tools.tables import Columns, decision_table, write_csv, write_parquet

    files = _expand(files, classified=not frames)
    if frames:
        _export_frames(files, parquet=parquet, npz=npz, csv=csv, overwrite=overwrite)
        return
    if npz is not None:
        fail("--npz writes frames: add --frames (decisions go to --csv or --parquet)")
    _one_output(csv=csv, parquet=parquet, what="give exactly one of --csv OUT.csv or --parquet OUT.parquet")
    check_new_output(csv if csv is not None else parquet, overwrite=overwrite)  # before reading the inputs
    table = Columns.concat([decision_table(f) for f in files])
    out = (write_csv(table, csv, overwrite=overwrite) if csv is not None
           else write_parquet(table, parquet, overwrite=overwrite))
    console.print(f"{printable(out)}: {len(table)} decisions from {len(files)} file(s)", highlight=False)


def _one_output(*, parquet: Path | None, what: str, **other: Path | None) -> None:
    """Exactly one output format; Parquet's extra checked before anything is read (a missing one is one line)."""
    from etouch_tools.tables.writers import require_pyarrow

    if (parquet is None) == all(v is None for v in other.values()):
        fail(what)
    if parquet is not None:
        require_pyarrow()


def _expand(paths: list[Path], *, classified: bool) -> list[Path]:
    """Files as given; a directory -> its classified files (NAME.etouch.mcap) for the decisions, its
    sessions for --frames (as `classify` reads a directory; its outputs when it holds only those)."""
    from etouch_tools.classify.batch import expand_inputs
    from etouch_tools.errors import InvalidDataError

    out: list[Path] = []
    for path in paths:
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


def _export_frames(files: list[Path], *, parquet: Path | None, npz: Path | None, csv: Path | None,
                   overwrite: bool) -> None:
    from etouch_tools.tables.frames import export_frames_npz, export_frames_parquet

    if csv is not None:
        fail("--frames goes to --parquet OUT.parquet or --npz OUT.npz (a row of 192 values is no CSV)")
    _one_output(npz=npz, parquet=parquet, what="with --frames give exactly one of --parquet OUT.parquet or --npz OUT.npz")
    if parquet is not None:
        report = export_frames_parquet(files, parquet, overwrite=overwrite)
    else:
        report = export_frames_npz(files, npz, overwrite=overwrite)
    rows, cols, k, m = report.shape
    console.print(f"{printable(report.out)}: {report.frames} frames ({rows}x{cols} taxels, {k} temperature, {m} electrostatic) "
                  f"from {report.sessions} session(s)", highlight=False)
