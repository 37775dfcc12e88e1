"""`etouch-tools label`: truth segments on a recording, from a CSV and back out."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_USAGE, app, console, fail, guarded, printable, warn


@app.command()
@guarded
def label(
    file: Annotated[Path, typer.Argument(help="Session file (.mcap) to label or to read labels from.", show_default=False)],
    *,
    segments: Annotated[
        Path | None,
        typer.Option("--segments", help="CSV start_s,end_s,label[,gesture,subject]: the new truth channel (replaces earlier labels)."),
    ] = None,
    export: Annotated[Path | None, typer.Option("--export", help="Write the file's truth labels to this CSV (same columns).")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Labelled copy to write (with --segments).")] = None,
    in_place: Annotated[bool, typer.Option("--in-place", help="Replace FILE (atomically: a temporary file renamed over it).")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing -o OUT or --export CSV.")] = False,
    absolute: Annotated[
        bool,
        typer.Option("--absolute", help="Times are epoch seconds (default: seconds from the session start, "
                     "unless every start_s is >= 1e9, which is read as epoch seconds)."),
    ] = False,
) -> None:
    """Write labelled segments into a recording's truth channel, or export them as CSV.

    Segments may not overlap and must lie within the recording; labels are free text (at most 64 characters, as class names), compared ignoring case and spaces (Rest, REST and rest are one class, with a note). Exit 1 on a bad CSV (one line says which line and why), nothing written.
    An existing -o OUT or --export CSV is refused (exit 1, left as it is) unless --overwrite.
    """
    from etouch_tools.ingest.segments import export_segments, label_file, label_target

    if (segments is None) == (export is None):
        fail("give exactly one of --segments CSV (write labels) or --export CSV (read them out)", code=EXIT_USAGE)
    if export is not None:
        count = export_segments(file, export, absolute=absolute, overwrite=overwrite)
        console.print(printable(f"exported {count} segment(s) of {file} -> {export}"), highlight=False, soft_wrap=True)
        return
    assert segments is not None  # exactly one of segments and export, checked above
    target = label_target(file, out=out, in_place=in_place)
    notes: list[str] = []
    labels = label_file(file, segments, out=target, absolute=True if absolute else None, overwrite=overwrite or in_place,
                        notes=notes)
    for note in notes:
        warn(note)
    names = sorted({lab.class_name for lab in labels})
    seconds = sum(lab.end_time_ns - lab.start_time_ns for lab in labels) / 1e9
    console.print(printable(f"labelled {len(labels)} segment(s), {seconds:.1f} s ({', '.join(names)}) -> {target}"),
                  highlight=False, soft_wrap=True)
