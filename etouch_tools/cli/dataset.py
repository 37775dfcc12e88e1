"""`etouch-tools dataset`: labelled segments of long sessions -> a training dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import app, console, guarded, printable, warn
from etouch_tools.cli._options import from_config
from etouch_tools.ingest.cutting import CutConfig  # its fields are the options: defaults and help live there once


@app.command()
@guarded
def dataset(
    sessions: Annotated[list[Path], typer.Argument(help="Labelled session files (see `etouch-tools label`).", show_default=False)],
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Dataset directory: sessions/*.mcap, manifest.csv, label_map.json.", show_default=False)],
    min_s: float = from_config(CutConfig, "min_s", "--min-s"),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing output directory (it then holds exactly the new dataset).")] = False,
) -> None:
    """Cut every labelled segment into its own session file, with a manifest that `train` and `evaluate` read.

    The subject comes from the segment's subject column, else the session's metadata. An existing,
    non-empty output directory is refused (exit 1, left as it is) unless --overwrite.
    """
    from etouch_tools.ingest.cutting import cut_dataset

    report = cut_dataset(sessions, out_dir, min_s=min_s, overwrite=overwrite)
    for note in report.notes:
        warn(note)
    for path in report.unlabelled:
        warn(f"{path}: no labels; left out (label it with `etouch-tools label {path} --segments SEGMENTS.csv`)")
    if report.uncalibrated:
        files = list(dict.fromkeys(report.uncalibrated))
        named = ", ".join(files[:3]) + (f" and {len(files) - 3} more" if len(files) > 3 else "")
        warn(f"{named}: pressure is uncalibrated (no kPa, no full scale) and no peak was recorded at import: "
             "`train` scales each segment by its own running peak, `classify` a whole recording by its running peak, "
             "so a model trained on these segments meets another scale; re-import the source (import records the "
             "recording's peak), or import with --pressure-unit kPa or --pressure-full-scale N")
    classes = ", ".join(f"{name} {count}" for name, count in sorted(report.classes.items()))
    console.print(printable(f"{report.segments} segment(s) ({classes}) -> {out_dir}"), highlight=False, soft_wrap=True)
    if report.too_short:
        console.print(f"left out {report.too_short} segment(s) shorter than {min_s:g} s", highlight=False)
