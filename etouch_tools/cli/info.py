"""`etouch-tools info`: what a session file holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Column, Table

from etouch_tools.cli._app import EXIT_BAD_INPUT, EXIT_DATA_LOST, app, console, error, printable, warn
from etouch_tools import wellknown as wk
from etouch_tools.errors import EtouchError


@app.command()
def info(
    files: Annotated[list[Path], typer.Argument(help="Session files (.mcap) to describe, or foreign logs (bags, MCAP).", show_default=False)],
    *,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list, one object per file.")] = False,
) -> None:
    """Channels with types and counts, duration, frame rate, dropped frames, labels and metadata.

    Exit code 1 when a file cannot be read or holds NaN frames, 3 when a file is truncated.
    """
    from etouch_tools.cli._foreign import describe_log
    from etouch_tools.ingest.inspect import is_foreign_log
    from etouch_tools.session.summary import summarize

    results, code = [], 0
    for path in files:
        if is_foreign_log(path):  # a bag or another tool's MCAP: its topics and how to import them
            described, log_code = describe_log(path, as_json=as_json)
            results += [described] if described is not None else []
            code = EXIT_BAD_INPUT if EXIT_BAD_INPUT in (code, log_code) else max(code, log_code)  # 1 over 3 over 0
            continue
        try:
            summary = summarize(path)
        except EtouchError as exc:
            error(f"{exc}")
            code = EXIT_BAD_INPUT
            continue
        if summary.nonfinite_frames:
            error(f"{path}: {summary.nonfinite_frames} frame(s) hold NaN or infinite values")
            code = EXIT_BAD_INPUT
        if summary.truncated:
            warn(
                f"{path}: truncated or damaged ({summary.damage}); the numbers below count "
                f"every complete chunk. Rebuild an indexed file with `etouch-tools recover {path} -o FIXED.mcap`"
            )
            code = code if code == EXIT_BAD_INPUT else EXIT_DATA_LOST
        results.append(summary)
        if not as_json:
            (_print_summary if summary.has_frames else _print_other)(summary)
    if as_json:
        print(json.dumps([s.to_json() for s in results], indent=2))
    raise typer.Exit(code)


VALUE_MAX_CHARS = 400  # a metadata value longer than this is cut on the console (`--json` has it whole)


def _shown(text: object) -> str:
    """A string from the file, as one line of console text (markup and control characters escaped, bounded)."""
    return printable(text, newlines=False, max_chars=VALUE_MAX_CHARS)


def _heading(path: str) -> None:
    """A rule titled with the path, or the whole path on its own line when a rule would cut it."""
    if len(path) + 6 <= console.width:
        console.rule(f"[bold]{_shown(path)}", characters="─")
    else:
        console.rule(characters="─")
        console.print(f"[bold]{_shown(path)}[/]", overflow="fold", highlight=False)


def _print_summary(s) -> None:
    _heading(str(s.path))
    console.print(
        f"duration {s.duration_s:.2f} s · {s.frames} frames · {s.frame_rate_hz:.5g} Hz (median) · "
        f"{s.size_bytes / 1e6:.2f} MB" + (" · [yellow]TRUNCATED[/]" if s.truncated else "")
    )
    if s.layout:
        lay = s.layout
        console.print(
            f"skin {_shown(lay['sensor_model'])}: {lay['grid']} taxels ({_shown(lay['pressure_unit'])}), "
            f"{lay['temperature_channels']} temperature, {lay['electrostatic_channels']} electrostatic channels"
        )
        scale = _pressure_scale(lay)
        if scale:
            console.print(scale, highlight=False)
    drops = f"{s.sequence_gaps} sequence gaps ({s.dropped_frames} frames dropped), {s.duplicate_frames} duplicates"
    console.print(drops if (s.sequence_gaps or s.duplicate_frames) else "no dropped or duplicate frames")
    table = Table(*(Column(h, overflow="fold") for h in ("topic", "type", "messages")), box=None, pad_edge=False)
    for topic, count in s.channels.items():
        table.add_row(_shown(topic), _shown(s.channel_types.get(topic, "")), str(count))
    console.print(table)
    if s.labels:
        console.print("labels: " + ", ".join(f"{_shown(k)} {v:.1f} s" for k, v in s.labels.items()), highlight=False)
    if not s.annotated:
        console.print("[dim]not classified yet: run `etouch-tools classify` for spikes, class and behaviour channels[/]")
    for name, values in s.metadata.items():
        shown = ", ".join(f"{_shown(k)}={_shown(v)}" for k, v in values.items())
        console.print(f"metadata [bold]{_shown(name)}[/]: {shown}", highlight=False, soft_wrap=True)
    if s.attachments:
        console.print("attachments: " + ", ".join(_shown(a) for a in s.attachments), highlight=False)


def _pressure_scale(lay: dict) -> str:
    """How an uncalibrated recording's pressure is scaled: by the peak recorded at import, or
    (none recorded) by its running peak; '' for calibrated pressure."""
    unit, peak = _shown(lay["pressure_unit"]), lay.get("pressure_peak")
    if peak and lay.get("pressure_uncalibrated"):
        return f"pressure peak {peak:g} {unit}, recorded at import: one gain for the whole recording"
    if peak:
        return f"pressure peak {peak:g} {unit} recorded (unused: the pressure is calibrated)"
    if lay.get("pressure_uncalibrated"):
        return f"pressure in {unit} without calibration and no peak recorded: scaled by its running peak"
    return ""


def _print_other(s) -> None:
    """A file without etouch frames (another tool's MCAP): what it holds, and no frame facts
    (drops, rates, `classify`), which would be wrong for it."""
    console.rule(f"[bold]{_shown(s.path)}")
    console.print(f"{sum(s.channels.values())} messages on {len(s.channels)} topics · {s.size_bytes / 1e6:.2f} MB"
                  + (" · [yellow]TRUNCATED[/]" if s.truncated else ""), highlight=False)
    console.print(f"not an etouch session: no tactile frames ({wk.TOPIC_FRAME})", highlight=False)
    topics = Table("topic", "type", "messages", box=None, pad_edge=False)
    for topic, count in s.channels.items():
        topics.add_row(_shown(topic), _shown(s.channel_types.get(topic, "")), str(count))
    console.print(topics)
    for name, values in s.metadata.items():
        console.print(f"metadata [bold]{_shown(name)}[/]: " + ", ".join(f"{_shown(k)}={_shown(v)}" for k, v in values.items()),
                      highlight=False, soft_wrap=True)
    if s.attachments:
        console.print("attachments: " + ", ".join(_shown(a) for a in s.attachments), highlight=False)
