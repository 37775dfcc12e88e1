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
    from etouch_tools.tables.export import expand_files, export_decisions

    files = expand_files(files, classified=not frames)
    if frames:
        _export_frames(files, parquet=parquet, npz=npz, csv=csv, overwrite=overwrite)
        return
    if npz is not None:
        fail("--npz writes frames: add --frames (decisions go to --csv or --parquet)")
    targets = [p for p in (csv, parquet) if p is not None]
    if len(targets) != 1:
        fail("give exactly one of --csv OUT.csv or --parquet OUT.parquet")
    written = export_decisions(files, targets[0], file_format="csv" if csv is not None else "parquet", overwrite=overwrite)
    console.print(f"{printable(written.path)}: {written.rows} decisions from {written.files} file(s)", highlight=False)


def _one_output(*, parquet: Path | None, what: str, **other: Path | None) -> None:
    """Exactly one output format; Parquet's extra checked before anything is read (a missing one is one line)."""
    from etouch_tools.tables.writers import require_pyarrow

    if (parquet is None) == all(v is None for v in other.values()):
        fail(what)
    if parquet is not None:
        require_pyarrow()


def _export_frames(files: list[Path], *, parquet: Path | None, npz: Path | None, csv: Path | None,
                   overwrite: bool) -> None:
    from etouch_tools.tables.frames import export_frames_npz, export_frames_parquet

    if csv is not None:
        fail("--frames goes to --parquet OUT.parquet or --npz OUT.npz (a row of 192 values is no CSV)")
    _one_output(npz=npz, parquet=parquet, what="with --frames give exactly one of --parquet OUT.parquet or --npz OUT.npz")
    if parquet is not None:
        report = export_frames_parquet(files, parquet, overwrite=overwrite)
    elif npz is not None:
        report = export_frames_npz(files, npz, overwrite=overwrite)
    else:
        fail("with --frames give exactly one of --parquet OUT.parquet or --npz OUT.npz")
    rows, cols, k, m = report.shape
    console.print(f"{printable(report.out)}: {report.frames} frames ({rows}x{cols} taxels, {k} temperature, {m} electrostatic) "
                  f"from {report.sessions} session(s)", highlight=False)
