"""The foreign-log side of `import` and `info` (bags and MCAP files of other tools)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from etouch_tools.cli._app import EXIT_BAD_INPUT, EXIT_DATA_LOST, EXIT_OK, console, error, printable, warn

SHOWN_COMMANDS = 4


def import_logs(logs: list[Path], out_dir: Path, **options: Any) -> int:
    """Import every log (one session per log, or per --split-s), printing each; the exit code."""
    from etouch_tools.errors import EtouchError

    code = EXIT_OK
    for log in logs:
        try:
            log_code = import_log(log, out_dir, **options)
        except EtouchError as exc:
            if len(logs) == 1:
                raise
            error(f"{exc}")
            log_code = EXIT_BAD_INPUT
        code = EXIT_BAD_INPUT if EXIT_BAD_INPUT in (code, log_code) else max(code, log_code)
    if len(logs) > 1:
        console.print(f"{len(logs)} logs: {'all imported' if code == EXIT_OK else 'see the lines above'}", highlight=False)
    return code


def import_log(source: Path, out_dir: Path, **options: Any) -> int:
    """One log (the library's `import_log`), printed; the exit code (0, or 3 when it was cut or damaged)."""
    from etouch_tools.ingest.logs import import_log as run

    report = run(source, out_dir, **options)
    rows, cols = report.shape
    console.print(printable(
        f"imported {options['topic']} of {source}: {report.frames} frames of {rows}x{cols} taxels, "
        f"{report.duration_s:.1f} s ({report.time_base} times) -> {len(report.sessions)} session(s), unlabelled"),
        highlight=False, soft_wrap=True,
    )
    for path in report.sessions:
        console.print(f"  {printable(path)}", highlight=False, soft_wrap=True)
    for note in report.notes:  # values that do not look like pressure, a tare: they change every result
        warn(f"{source}: {note}")
    if report.damage:
        warn(f"{source}: damaged or cut ({report.damage}); the sessions hold every complete message before it")
    return EXIT_DATA_LOST if report.damage else EXIT_OK


def describe_log(path: Path, *, as_json: bool):
    """Print what a foreign log holds (unless as_json); (description or None, exit code: 0, 1 or 3 when damaged)."""
    from rich.table import Column, Table

    from etouch_tools.errors import EtouchError
    from etouch_tools.ingest.inspect import describe, import_commands

    try:
        desc = describe(path)
    except EtouchError as exc:
        error(f"{exc}")
        return None, EXIT_BAD_INPUT
    code = EXIT_DATA_LOST if desc.damage else EXIT_OK
    if desc.damage:
        warn(f"{path}: damaged or cut ({desc.damage}); the numbers below count what could be read")
    if as_json:
        return desc, code
    total = sum(row.count for row in desc.topics)
    console.rule(f"[bold]{printable(path, newlines=False)}")
    n = len(desc.topics)
    console.print(f"{desc.kind}, not an etouch session: {n} topic{'s' * (n != 1)}, {total} messages", highlight=False)
    console.print(_extent(desc), highlight=False)
    table = Table("topic", Column("type", overflow="fold"), "messages", "median Hz", Column("importable", overflow="fold"),
                  box=None, pad_edge=False)
    for row in desc.topics:
        if row.problem:
            what = f"[dim]no: {printable(row.problem, newlines=False)}[/]"
        elif row.candidates:
            shown = [f"{c.field} ({c.values} values{', ' + c.shape if c.shape_known else ''})" for c in row.candidates]
            what = printable(", ".join(shown[:3]) + (f", and {len(shown) - 3} more" if len(shown) > 3 else ""), newlines=False)
        else:
            what = "[dim]no numeric array[/]" if row.count else "[dim]no messages[/]"
        table.add_row(printable(row.topic, newlines=False), printable(row.msgtype, newlines=False), str(row.count),
                      f"{row.rate_hz:.1f}" if row.rate_hz else "", what)
    console.print(table)
    commands = import_commands(desc)
    if commands:
        console.print("import the most likely tactile array with:", highlight=False)
        for command in commands[:SHOWN_COMMANDS]:
            console.print(f"  {printable(command, newlines=False)}", highlight=False, soft_wrap=True)
        if len(commands) > SHOWN_COMMANDS:
            console.print(f"  ({len(commands) - SHOWN_COMMANDS} more: another --field; `info --json` lists them all)",
                          highlight=False)
    else:
        console.print("no topic with a numeric array or an image: nothing to import", highlight=False)
    return desc, code


def _extent(desc) -> str:
    """Start, end, duration and size, as `ros2 bag info` shows them."""
    from datetime import datetime, timezone

    def stamp(ns: int) -> str:
        when = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
        return f"{when} UTC ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"

    size = f"size {_size_text(desc.size_bytes)}"
    if desc.start_ns is None:
        return f"no messages · {size}"
    return f"duration {desc.duration_s:.3f} s · {size}\nstart {stamp(desc.start_ns)}\nend   {stamp(desc.end_ns)}"


def _size_text(size: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if size >= scale:
            return f"{size / scale:.1f} {unit}"
    return f"{size} B"
