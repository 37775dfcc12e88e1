"""`etouch-tools view`: session files in the Rerun viewer, or as `.rrd` files with the layout embedded.
The library does the viewing (`etouch_tools.app.viewer`); this module parses and prints."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from etouch_tools.app.viewer import ViewConfig  # its fields are the options: defaults and help live there once
from etouch_tools.cli._app import EXIT_BAD_INPUT, EXIT_DATA_LOST, app, bind_address, console, err_console, error, guarded, printable, warn
from etouch_tools.cli._options import from_config
from etouch_tools.errors import EtouchError
from etouch_tools.view.targets import DEFAULT_GRPC_URL


@app.command()
@guarded
def view(
    files: Annotated[list[Path], typer.Argument(help="Session files (.mcap), e.g. NAME.etouch.mcap from classify.", show_default=False)],
    *,
    save: Annotated[
        Path | None,
        typer.Option("--save", help="Write OUT.rrd (one input), or one NAME.rrd per input into the directory OUT.", show_default=False),
    ] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Start (or reuse) the native Rerun viewer and stream to it.")] = False,
    connect: Annotated[
        str | None,
        typer.Option("--connect", help=f"Stream to a running viewer at this gRPC URL, e.g. {DEFAULT_GRPC_URL}.", show_default=False),
    ] = None,
    serve_web: Annotated[bool, typer.Option("--serve-web", help="Serve a web viewer on this machine until Ctrl-C.")] = False,
    screenshot: Annotated[
        Path | None,
        typer.Option("--screenshot", help="Render the view headless (no display needed) and write it as OUT.png (one input).", show_default=False),
    ] = None,
    at_s: Annotated[
        float | None,
        typer.Option("--at-s", min=0.0, help="With --screenshot: put the time cursor here (seconds since the session start); default: the end.", show_default=False),
    ] = None,
    web_port: int = from_config(ViewConfig, "web_port", "--web-port"),
    grpc_port: int = from_config(ViewConfig, "grpc_port", "--grpc-port"),
    bind: str = from_config(ViewConfig, "bind", "--bind", callback=bind_address),
    frames_per_block: int = from_config(ViewConfig, "frames_per_block", "--frames-per-block"),
) -> None:
    """Show sessions in the Rerun viewer, laid out and ready to read.

    Views: pressure heat map, temperature and electrostatic plots, input and hidden spike rasters, class lanes beside the truth, class probabilities, behaviour step plots and a decision log.

    Without a flag the native viewer is spawned when there is a display; otherwise each file is saved as NAME.rrd beside it. With --screenshot OUT.png the view is rendered headless (a Vulkan driver such as Mesa's lavapipe is needed; no display).

    Exit code 1 when a file cannot be read (the others are still shown), 2 for conflicting options, 3 when a file is truncated.
    """  # noqa: E501 - typer keeps line breaks: one line per paragraph
    from etouch_tools.app.viewer import FileViews, screenshot_file, view_mode

    config = ViewConfig(web_port=web_port, grpc_port=grpc_port, bind=bind, frames_per_block=frames_per_block)
    mode, notes = view_mode(save=save, spawn=spawn, connect=connect, serve_web=serve_web, screenshot=screenshot, at_s=at_s)
    for note in notes:
        warn(note)
    if screenshot is not None:  # the mode is then "screenshot"
        report = screenshot_file(files, screenshot, at_s=at_s, config=config)
        _print_report(report)
        raise typer.Exit(EXIT_DATA_LOST if report.truncated else 0)
    views = FileViews(files, mode, save=save, connect=connect, config=config)
    for note in views.notes():
        warn(note)
    code = 0
    for path in views.files:
        try:
            report = _with_progress(path, lambda cb, p=path: views.show(p, on_frames=cb))
        except EtouchError as exc:
            error(f"{exc}")
            code = EXIT_BAD_INPUT
            continue
        _print_report(report)
        if report.truncated and code != EXIT_BAD_INPUT:
            code = EXIT_DATA_LOST
    if mode == "serve" and views.target is not None and views.target.url:
        _serve(views.target.url, config)
    raise typer.Exit(code)


def _with_progress(path: Path, run: Any) -> Any:
    """Run an export with a frame progress bar on stderr when it is a terminal."""
    if not err_console.is_terminal:
        return run(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from etouch_tools.app.viewer import frame_count

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err_console, transient=True) as progress:
        task = progress.add_task(path.name, total=frame_count(path))
        return run(lambda n: progress.advance(task, n))


def _print_report(report: Any) -> None:
    shown = [f"{report.frames} frames ({report.duration_s:.1f} s)"]
    if report.spike_steps:
        shown.append("spikes " + ", ".join(f"{k} {v} steps" for k, v in report.spike_steps.items()))
    if report.class_windows:
        shown.append(f"{report.class_windows} class estimates")
    if report.decisions:
        shown.append(f"{report.decisions} behaviour decisions")
    if report.truth_labels:
        shown.append(f"{report.truth_labels} truth labels")
    where = f" -> {report.out_path}" if report.out_path else ""
    console.print(printable(f"{report.path}{where}: " + ", ".join(shown)), highlight=False, soft_wrap=True)
    missing = report.missing_line()
    if missing:
        warn(missing)
    if report.truncated:
        warn(f"{report.path}: truncated; the view shows every complete chunk")
    for note in report.capped:
        warn(f"{report.path}: {note}")
    if report.out_path and report.out_path.suffix == ".rrd":
        console.print(printable(f"  open it with: rerun {report.out_path}"), highlight=False, soft_wrap=True)


def _serve(grpc_url: str, config: ViewConfig) -> None:
    """Serve the web viewer until Ctrl-C or SIGTERM (both stop the page's process)."""
    import signal

    from etouch_tools.app.viewer import serve_web

    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        serve_web(grpc_url, config, say=lambda line: console.print(line, highlight=False, soft_wrap=True), warn=warn)
    except KeyboardInterrupt:
        console.print("stopped")
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(_signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt
