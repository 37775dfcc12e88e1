"""`etouch-tools record`: a scripted synthetic session, or a live device over UDP or serial."""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from etouch_tools.app.live import LiveConfig  # its fields are the options: defaults and help live there once
from etouch_tools.cli._app import (
    EXIT_DATA_LOST,
    EXIT_INTERRUPTED,
    app,
    bind_address,
    console,
    err_console,
    fail,
    guarded,
    is_interactive,
    warn,
)
from etouch_tools.cli._options import from_config


@app.command()
@guarded
def record(
    *,
    output: Annotated[str, typer.Option("-o", "--output", help="Session file to write (.mcap); with splitting, NAME-001.mcap, ...; a directory (existing, or ending in /): session-YYYYMMDD-HHMMSS.mcap inside it.", show_default=False)],
    source: str = from_config(LiveConfig, "source", "--source"),
    script: str = from_config(LiveConfig, "script", "--script"),
    seed: int = from_config(LiveConfig, "seed", "--seed"),
    fast: bool = from_config(LiveConfig, "fast", "--fast"),
    duration_s: Annotated[float | None, typer.Option("--duration", help="Stop after this many seconds of frames (s); a live source is waited for first.", min=0.0, show_default=False)] = None,
    wait_s: Annotated[float | None, typer.Option("--wait-s", help="Live only: give up (exit 1) when no frame arrived within this many seconds.", min=0.0, show_default=False)] = None,
    layout_file: Annotated[Path | None, typer.Option("--layout", help="Skin layout: a JSON file of SkinLayout fields or a session .mcap to copy it from (default: from the device's first frames, or the canonical skin).", show_default=False)] = None,
    split_s: Annotated[float | None, typer.Option("--split-s", help="Start a new part every this many seconds (s); each part is a whole session.", min=0.1, show_default=False)] = None,
    max_size: Annotated[str | None, typer.Option("--max-size", help="Start a new part when a part reaches this size (e.g. 200MB, 1GiB).", show_default=False)] = None,
    fsync: bool = from_config(LiveConfig, "fsync", "--fsync"),
    overwrite: bool = from_config(LiveConfig, "overwrite", "--overwrite"),
    view: Annotated[list[str] | None, typer.Option("--view", help="Also show the session live (repeatable): rerun (the native viewer), rerun+http://HOST:PORT/proxy (a running viewer), OUT.rrd (save the live stream), foxglove[:PORT] (serve it to Foxglove over WebSocket, port 8765). A viewer failure never stops the recording.", show_default=False)] = None,
    bind: str = from_config(LiveConfig, "bind", "--bind", callback=bind_address),
    classify: bool = from_config(LiveConfig, "classify", "--classify"),
    model_dir: Annotated[str | None, typer.Option("--model", help="With --classify: a model directory (default: the shipped model).", show_default=False)] = None,
    hop_s: Annotated[float | None, typer.Option("--hop-s", help="With --classify: a decision every this many seconds, rounded to whole model steps (default: a quarter of the window).", min=0.0, show_default=False)] = None,
    send: Annotated[str | None, typer.Option("--send", help="With --classify: send every decision to the robot, udp://HOST:PORT or serial:///dev/ttyX?baud=N (wire format: docs/live-recording.md); what the link cannot take is dropped and counted.", show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the final summary as JSON on stdout.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No status line.")] = False,
) -> None:
    """Record a session: the simulator (scripted, real-time paced) or a live e-skin device.

    Ctrl-C or SIGTERM stop it and leave a valid, indexed file. Exit code 0 when every frame
    arrived, 3 when frames were lost (sequence gaps), 1 when the source cannot be used,
    130 when interrupted before the first frame.
    """
    from etouch_tools.app.live import record_live
    from etouch_tools.outpath import recording_output
    from etouch_tools.record.parts import parse_size_bytes
    from etouch_tools.record.recorder import load_layout
    from etouch_tools.record.sources import parse_source

    path = recording_output(output)
    if parse_source(source).kind != "sim" and (fast or script != LiveConfig.script or seed != LiveConfig.seed):
        warn("--script, --seed and --fast apply to --source sim only; ignored for a live device")
    max_size_bytes = parse_size_bytes(max_size) if max_size else None
    if path.suffix != ".mcap":
        warn(f"{path}: session files usually end in .mcap")
    config = LiveConfig(
        output=path, source=source, script=script, seed=seed, fast=fast, duration_s=duration_s, wait_s=wait_s,
        layout=load_layout(layout_file) if layout_file else None, split_s=split_s, max_size_bytes=max_size_bytes,
        fsync=fsync, classify=classify, model_dir=model_dir, hop_s=hop_s, views=tuple(view or ()), bind=bind, send=send,
        overwrite=overwrite,
    )
    stop = threading.Event()
    with _stop_on_signals(stop), _status_line(enabled=not quiet and not as_json and is_interactive()) as on_status:
        result = record_live(config, stop=stop, on_status=on_status, on_ready=_print_lines)
    _report(result, as_json=as_json)
    rec = result.record
    if not rec.paths and rec.interrupted:
        fail("interrupted before the first frame; nothing was written", code=EXIT_INTERRUPTED)
    if not rec.paths:
        fail(f"no frames were recorded from {source}")
    if rec.frames_lost:
        raise typer.Exit(EXIT_DATA_LOST)


def _print_lines(lines: list[str]) -> None:
    for line in lines:  # on stderr: stdout stays the --json summary
        err_console.print(line, highlight=False, soft_wrap=True)


@contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGINT and SIGTERM end the recording cleanly; a second SIGINT aborts at once."""

    def handler(signum: int, _frame: Any) -> None:
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def _status_line(*, enabled: bool) -> Iterator[Any]:
    if not enabled:
        yield None
        return
    from rich.live import Live
    from rich.text import Text

    with Live(Text("waiting for frames ..."), console=err_console, transient=True, refresh_per_second=4) as live:

        def update(s: Any) -> None:
            if s.waiting:
                live.update(Text(f"waiting for the device ... {s.elapsed_s:.0f} s"))
                return
            style = "red" if s.drops or s.malformed else ""
            live.update(Text(
                f"recording {s.elapsed_s:7.1f} s  {s.rate_hz:7.1f} Hz  {s.frames} frames  drops {s.drops}  "
                f"dup {s.duplicates}  malformed {s.malformed}  {s.bytes_written / 1e6:.1f} MB", style=style,
            ))

        yield update


def _report(result: Any, *, as_json: bool) -> None:
    rec = result.record
    stats = dict(rec.stats)
    summary = {
        "paths": [str(p) for p in rec.paths],
        "frames": rec.frames_written,
        "duration_s": round(rec.duration_s, 3),
        "interrupted": rec.interrupted,
        "stats": stats,
        **result.live,
    }
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    for p in rec.paths:
        console.print(f"wrote {p}", highlight=False)
    line = f"{rec.frames_written} frames, {rec.duration_s:.2f} s"
    if "drops" in stats:
        line += (
            f"; drops {stats['drops']}, duplicates {stats['duplicates']}, reordered {stats['reordered']}, "
            f"malformed {stats['malformed']}, pauses {stats['pauses']}"
        )
        if stats.get("device_clock_drift_ppm") is not None:
            line += f", device clock {stats['device_clock_drift_ppm']:+.1f} ppm"
    console.print(line, highlight=False)
    for key, value in result.live.items():
        console.print(f"{key}: {value}", highlight=False)
