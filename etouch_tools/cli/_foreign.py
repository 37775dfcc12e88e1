"""The foreign-log side of `import` and `info` (bags and MCAP files of other tools)."""

from __future__ import annotations

from pathlib import Path

import typer

from etouch_tools.cli._app import EXIT_OK, console, fail

SHOWN_COMMANDS = 4


def is_log(path: Path) -> bool:
    """A bag or MCAP, not a dataset directory (those hold a manifest.csv)."""
    from etouch_tools.ingest.bags import is_foreign_path

    from etouch_tools.dataset_dir import has_manifest

    return not (path.is_dir() and has_manifest(path)) and is_foreign_path(path)


def import_log(source: Path, out_dir: Path, *, topic: str | None, field: str | None, shape: str | None,
               temperature_topic: str | None, proximity_topic: str | None, time_base: str | None,
               split_s: float | None, pressure_unit: str | None, pressure_full_scale: float | None,
               overwrite: bool = False) -> None:
    from etouch_tools.ingest import parse_grid
    from etouch_tools.ingest.bagimport import BagImportOptions, import_bag
    from etouch_tools.ingest.inspect import describe, import_commands

    if topic is None:
        commands = import_commands(describe(source), out_dir=str(out_dir))
        hint = f"; for example: {commands[0]}" if commands else "; this log has no importable topic"
        fail(f"{source}: a log needs --topic{hint}")
    options = BagImportOptions(
        topic=topic, field=field, shape=parse_grid(shape) if shape else None, temperature_topic=temperature_topic,
        proximity_topic=proximity_topic, time_base=time_base, split_s=split_s, pressure_unit=pressure_unit,
        pressure_full_scale=pressure_full_scale,
    )
    report = import_bag(source, out_dir, options, overwrite=overwrite)
    rows, cols = report.shape
    console.print(
        f"imported {topic} of {source}: {report.frames} frames of {rows}x{cols} taxels, "
        f"{report.duration_s:.1f} s ({report.time_base} times) -> {len(report.sessions)} session(s), unlabelled",
        highlight=False, soft_wrap=True,
    )
    for path in report.sessions:
        console.print(f"  {path}", highlight=False, soft_wrap=True)
    raise typer.Exit(EXIT_OK)


def describe_log(path: Path, *, as_json: bool):
    """Print what a foreign log holds (unless as_json); (description or None, readable)."""
    from rich.table import Table

    from etouch_tools.cli._app import err_console
    from etouch_tools.errors import EtouchError
    from etouch_tools.ingest.inspect import describe, import_commands

    try:
        desc = describe(path)
    except EtouchError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return None, False
    if as_json:
        return desc, True
    total = sum(row.count for row in desc.topics)
    console.rule(f"[bold]{path}")
    n = len(desc.topics)
    console.print(f"{desc.kind}, not an etouch session: {n} topic{'s' * (n != 1)}, {total} messages, "
                  f"{desc.duration_s:.2f} s", highlight=False)
    table = Table("topic", "type", "messages", "rate Hz", "importable", box=None, pad_edge=False)
    for row in desc.topics:
        if row.problem:
            what = f"[dim]no: {row.problem}[/]"
        elif row.candidates:
            shown = [f"{c.field} ({c.values} values{', ' + c.shape if c.shape_known else ''})" for c in row.candidates]
            what = ", ".join(shown[:3]) + (f", and {len(shown) - 3} more arrays" if len(shown) > 3 else "")
        else:
            what = "[dim]no numeric array[/]" if row.count else "[dim]no messages[/]"
        table.add_row(row.topic, row.msgtype, str(row.count), f"{row.rate_hz:.1f}" if row.rate_hz else "", what)
    console.print(table)
    commands = import_commands(desc)
    if commands:
        console.print("import a tactile topic with:", highlight=False)
        for command in commands[:SHOWN_COMMANDS]:
            console.print(f"  {command}", highlight=False, soft_wrap=True, markup=False)
        if len(commands) > SHOWN_COMMANDS:
            console.print(f"  ({len(commands) - SHOWN_COMMANDS} more: another --field; `info --json` lists them all)",
                          highlight=False)
    else:
        console.print("no topic with a numeric array or an image: nothing to import", highlight=False)
    return desc, True
