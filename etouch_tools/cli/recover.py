"""`etouch-tools recover`: a valid, indexed file from a truncated or damaged one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_DATA_LOST, app, console, fail, guarded, warn


@app.command()
@guarded
def recover(
    file: Annotated[Path, typer.Argument(help="The damaged or truncated session file (only read, never changed).", show_default=False)],
    *,
    output: Annotated[str, typer.Option("-o", "--output", help="Where to write the rebuilt file (must not be the input), or a directory (existing, or ending in /) to write NAME.recovered.mcap into.", show_default=False)],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing output file.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON on stdout.")] = False,
) -> None:
    """Rebuild a valid, indexed file: every complete chunk kept, damaged chunks skipped and counted.

    Exit code 0 when the input was whole, 3 when data were lost (a cut tail, damaged chunks),
    1 when nothing could be recovered.
    """
    from etouch_tools.session.recover import recover as run_recover

    if _is_ros1_bag(file):
        _recover_ros1(file, output, overwrite=overwrite, as_json=as_json)
        return
    if _is_ros2_db3(file):
        fail(f"{file}: a ROS 2 bag (.db3); recover rebuilds MCAP files and ROS 1 bags. `etouch-tools import {file} ...` "
             "reads every complete message left in it (`etouch-tools info` first shows what is there)")
    report = run_recover(file, output, overwrite=overwrite)
    if as_json:
        print(json.dumps({
            "source": str(report.source), "output": str(report.output), "messages": report.messages,
            "chunks_kept": report.chunks_kept, "chunks_damaged": report.chunks_damaged, "resyncs": report.resyncs,
            "bytes_skipped": report.bytes_skipped, "orphan_messages": report.orphan_messages,
            "metadata": report.metadata, "attachments": report.attachments, "complete": report.complete,
            "data_lost": report.data_lost, "problems": report.problems,
        }, indent=2))
    else:
        console.print(
            f"wrote {report.output}: {report.messages_kept} messages ({', '.join(f'{t} {n}' for t, n in report.messages.items()) or 'none'}), "
            f"{report.chunks_kept} chunks kept, {report.chunks_damaged} damaged chunks skipped",
            highlight=False, soft_wrap=True,
        )
        for problem in report.problems:
            warn(problem)
        if not report.data_lost:
            console.print("the input was whole: nothing lost", highlight=False)
    if report.data_lost:
        raise typer.Exit(EXIT_DATA_LOST)


def _is_ros1_bag(path: Path) -> bool:
    from etouch_tools.ingest.bag1 import MAGIC

    try:
        with path.open("rb") as f:
            head = f.read(len(MAGIC))
    except OSError:
        return False  # the MCAP path says what is wrong with it
    return bool(head) and (head == MAGIC or (len(head) < len(MAGIC) and MAGIC.startswith(head)))


def _is_ros2_db3(path: Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    try:
        with path.open("rb") as f:
            return f.read(16) == b"SQLite format 3\x00"
    except OSError:
        return False


def _recover_ros1(file: Path, output: str, *, overwrite: bool, as_json: bool) -> None:
    """A ROS 1 bag: every complete message into a fresh, indexed ROS 1 bag (`rosbag reindex`)."""
    from etouch_tools.ingest.bag1 import recover_bag1

    report = recover_bag1(file, output, overwrite=overwrite)
    if as_json:
        print(json.dumps({"source": str(report.source), "output": str(report.output), "messages": report.messages,
                          "data_lost": report.data_lost, "problems": report.problems}, indent=2))
    else:
        kept = ", ".join(f"{t} {n}" for t, n in report.messages.items()) or "none"
        console.print(f"wrote {report.output}: an indexed ROS 1 bag, {report.messages_kept} messages ({kept})",
                      highlight=False, soft_wrap=True)
        if report.problems:
            warn(f"{file}: {'; '.join(report.problems)}")
        else:
            console.print("the input was whole: nothing lost", highlight=False)
    if report.data_lost:
        raise typer.Exit(EXIT_DATA_LOST)
