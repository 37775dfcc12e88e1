"""`etouch-tools import`: a foreign dataset (npz/csv captures + manifest.csv) or a foreign log
(ROS 1/2 bag, MCAP) -> session files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_BAD_INPUT, EXIT_OK, app, bad_value, console, err_console, error, grid_text, guarded, is_interactive, one_of, positive_number, printable, warn
from etouch_tools.cli._options import from_config
# their fields' defaults are the options' (the help stays here: those modules are the importers')
from etouch_tools.ingest.bagimport import TIME_BASES, BagImportOptions
from etouch_tools.ingest.importer import ImportOptions
from etouch_tools.ingest.shaping import ShapingOptions


def _known_unit(ctx: typer.Context, param: typer.CallbackParam, value: str | None) -> str | None:
    """A unit of the documented list (ingest/shaping.py), else a usage error (exit 2) listing them."""
    from etouch_tools.ingest.shaping import PRESSURE_UNITS, UNIT_LIST

    if value is not None and value.strip().lower() not in (*PRESSURE_UNITS, ""):
        raise bad_value(f"{value!r} is not a known unit; use one of {UNIT_LIST}", ctx, param)
    return value


@app.command("import")
@guarded
def import_(
    sources: Annotated[
        list[Path],
        typer.Argument(
            metavar="SOURCE",
            help="Dataset directory holding manifest.csv and the captures it names, or foreign logs: "
            "ROS 1 .bag files, ROS 2 bags (folder, .db3, .mcap), MCAP files with ROS message definitions, "
            "or folders of them (one session per log).",
            show_default=False,
        ),
    ],
    *,
    out_dir: Annotated[
        Path, typer.Option("--out", "-o", help="Output directory: sessions/*.mcap, manifest.csv, import.json; for a log NAME.mcap (NAME-001.mcap, ... with --split-s).", show_default=False)
    ],
    label_map: Annotated[
        Path | None,
        typer.Option(
            "--label-map",
            help="JSON object: source label -> class name (your own 2-16 classes, or the four emotions), or null to "
            "exclude. Default: DATASET_DIR/label_map.json when it exists, else labels must be the four emotions.",
        ),
    ] = None,
    rate_hz: float | None = from_config(
        ImportOptions, "rate_hz", "--rate-hz", help="Nominal frame rate (Hz) for the layout; times frames of captures without time_s.", callback=positive_number,
    ),
    grid: str | None = from_config(
        ImportOptions, "grid", "--grid", help="Taxel grid ROWSxCOLS of .csv captures (taxel columns in row-major order).", callback=grid_text
    ),
    pressure_unit: str | None = from_config(
        ShapingOptions, "pressure_unit", "--pressure-unit", help="Unit of the pressure values: kPa, Pa, MPa, bar, mbar, psi (converted to kPa), N, mN, g (force), V, mV, or raw (counts; the default, unless a capture's meta says).", show_default=False, callback=_known_unit,
    ),
    pressure_full_scale: float | None = from_config(
        ShapingOptions, "pressure_full_scale", "--pressure-full-scale", help="Full scale of the pressure values in their unit, > 0 (e.g. 255 for 8-bit counts).", show_default=False, callback=positive_number,
    ),
    tare_s: float | None = from_config(
        ShapingOptions, "tare_s", "--tare-s", help="Subtract each taxel's rest level: its median over the first S seconds (after --invert).", show_default=False, callback=positive_number,
    ),
    invert: bool = from_config(ShapingOptions, "invert", "--invert", help="Negate the values: for sensors whose reading falls when pressed."),
    topic: Annotated[str | None, typer.Option("--topic", help="Log: the pressure topic (numeric array or image).")] = None,
    field: str | None = from_config(BagImportOptions, "field", "--field", help="Log: path of the array in the message (default: its only numeric array)."),
    shape: str | None = from_config(BagImportOptions, "shape", "--shape", help="Log: taxel grid ROWSxCOLS (default: a MultiArray's dims, an Image's size).", callback=grid_text),
    temperature_topic: str | None = from_config(BagImportOptions, "temperature_topic", "--temperature-topic", help="Log: temperature topic, TOPIC or TOPIC:FIELD."),
    proximity_topic: str | None = from_config(BagImportOptions, "proximity_topic", "--proximity-topic", help="Log: proximity (electrostatic) topic, TOPIC or TOPIC:FIELD."),
    time_base: str | None = from_config(BagImportOptions, "time_base", "--time", help="Log: frame times from the message 'header' stamp or the 'log' time (default: header when there is one).", callback=one_of(*TIME_BASES)),
    split_s: float | None = from_config(BagImportOptions, "split_s", "--split-s", help="Log: one session per this many seconds (default: one per log).", callback=positive_number),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing outputs (a dataset: the whole output directory; a log: its NAME.mcap or NAME-NNN.mcap).")] = False,
) -> None:
    """Write one session file per capture (frames, layout, truth label) and a manifest for train/evaluate.

    Foreign logs (bags or MCAP, several, or folders of them) give one unlabelled session per log (or per --split-s): see
    `etouch-tools info LOG` for its topics and the command to use, `etouch-tools label` for labels.
    An existing output is refused (exit 1, left as it is) unless --overwrite.
    Bad captures (missing file, inconsistent shapes, non-monotonic times, NaN, a label with no map entry) get one line each and the rest are imported; the exit code is then 1. Captures whose label maps to null are excluded and counted; a capture with an empty label is imported unlabelled.
    """
    from rich.progress import Progress

    from etouch_tools.cli._foreign import import_logs
    from etouch_tools.ingest import import_dataset, parse_grid
    from etouch_tools.ingest.logs import log_sources

    logs = log_sources(sources)  # None: one capture dataset
    if logs is not None:
        raise typer.Exit(import_logs(
            logs, out_dir, topic=topic, field=field, shape=shape, temperature_topic=temperature_topic,
            proximity_topic=proximity_topic, time_base=time_base, split_s=split_s,
            pressure_unit=pressure_unit, pressure_full_scale=pressure_full_scale, tare_s=tare_s, invert=invert,
            overwrite=overwrite))
    dataset_dir = sources[0]

    options = ImportOptions(
        rate_hz=rate_hz,
        grid=parse_grid(grid) if grid else None,
        pressure_unit=pressure_unit,
        pressure_full_scale=pressure_full_scale,
        tare_s=tare_s,
        invert=invert,
    )
    with Progress(console=err_console, transient=True, disable=not is_interactive()) as progress:
        task = progress.add_task("importing", total=None)

        def on_capture(index: int, total: int) -> None:
            progress.update(task, completed=index, total=total)

        report = import_dataset(dataset_dir, out_dir, label_map=label_map, options=options, on_capture=on_capture,
                                overwrite=overwrite)
    for problem in report.problems:
        error(f"{problem}")
    for note in report.notes:
        warn(note)
    if report.label_map_path:
        console.print(printable(f"label map: {report.label_map_path}"), highlight=False)
    classes = ", ".join(f"{name} {count}" for name, count in sorted(report.classes.items()))
    console.print(
        printable(f"imported {report.imported} capture(s), {report.frames} frames ({classes or 'none'}) -> {out_dir}"),
        highlight=False,
    )
    if report.excluded:
        by_label = ", ".join(f"{label} {count}" for label, count in sorted(report.excluded.items()))
        console.print(printable(f"excluded by the label map: {report.excluded_count} ({by_label})"), highlight=False)
    for note in report.notes:
        warn(note)
    if report.problems:
        console.print(f"{len(report.problems)} capture(s) not imported (see the errors above)", highlight=False)
    raise typer.Exit(EXIT_BAD_INPUT if report.problems else EXIT_OK)
