"""`etouch-tools view`: session files in the Rerun viewer, or as `.rrd` files with the layout embedded."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from etouch_tools.cli._app import EXIT_BAD_INPUT, EXIT_DATA_LOST, EXIT_USAGE, app, bind_address, console, err_console, error, guarded, printable, warn
from etouch_tools.errors import EtouchError
from etouch_tools.netbind import DEFAULT_BIND, exposed_line, is_loopback, reachable_addresses, url_host
from etouch_tools.outpath import stem_of
from etouch_tools.view.targets import DEFAULT_GRPC_URL, VIEWER_PORT, has_display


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
    web_port: Annotated[int, typer.Option("--web-port", help="Port of the web viewer page (with --serve-web).")] = 9090,
    grpc_port: Annotated[int, typer.Option("--grpc-port", help="Port of the gRPC server the web viewer reads (with --serve-web).")] = 9876,
    bind: Annotated[
        str, typer.Option("--bind", help="Address the servers of --serve-web and --spawn listen on; anything but 127.0.0.1 makes the session reachable from the network (no authentication).", callback=bind_address)
    ] = DEFAULT_BIND,
    frames_per_block: Annotated[
        int, typer.Option("--frames-per-block", min=1, help="Frames read and logged at a time; bounds memory.")
    ] = 4096,
) -> None:
    """Show sessions in the Rerun viewer, laid out and ready to read.

    Views: pressure heat map, temperature and electrostatic plots, input and hidden spike rasters, class lanes beside the truth, class probabilities, behaviour step plots and a decision log.

    Without a flag the native viewer is spawned when there is a display; otherwise each file is saved as NAME.rrd beside it. With --screenshot OUT.png the view is rendered headless (a Vulkan driver such as Mesa's lavapipe is needed; no display).

    Exit code 1 when a file cannot be read (the others are still shown), 2 for conflicting options, 3 when a file is truncated.
    """  # noqa: E501 - typer keeps line breaks: one line per paragraph
    from etouch_tools.view import export_rrd, view_session
    from etouch_tools.view.targets import RerunTarget

    modes = [m for m, on in (("--save", save is not None), ("--spawn", spawn), ("--connect", connect), ("--serve-web", serve_web),
                             ("--screenshot", screenshot is not None)) if on]
    if len(modes) > 1:
        error(f"choose one of {', '.join(modes)}")
        raise typer.Exit(EXIT_USAGE)
    if screenshot is not None:
        raise typer.Exit(_screenshot(files, screenshot, at_s=at_s, frames_per_block=frames_per_block))
    if at_s is not None:
        error("--at-s goes with --screenshot")
        raise typer.Exit(EXIT_USAGE)
    if not modes:
        if has_display():
            spawn = True
        else:
            warn("no display: saving each file as NAME.rrd beside it (use --save, --connect or --serve-web to choose)")
    targets = _save_targets(files, save) if (save is not None or not (spawn or connect or serve_web)) else {}

    code = 0
    kind = "spawn" if spawn else ("connect" if connect else "serve")
    sink = RerunTarget(kind, url=connect, grpc_port=grpc_port, bind=bind)
    if spawn and (line := exposed_line(bind, "the native viewer's gRPC server",
                                       urls=[f"rerun+http://{url_host(h)}:{VIEWER_PORT}/proxy" for h in reachable_addresses(bind)])):
        warn(line)
    streams: list[Any] = []  # served recordings stay open while the server runs
    for path in files:
        try:
            _refuse_foreign_log(path)
            if path in targets:
                report = _with_progress(path, lambda cb, p=path: export_rrd(p, targets[p], frames_per_block=frames_per_block, on_frames=cb))
            else:
                report = _with_progress(
                    path, lambda cb, p=path: view_session(p, sink, frames_per_block=frames_per_block, on_frames=cb, keep_open=serve_web)
                )
                streams.append(report.stream)
        except EtouchError as exc:
            error(f"{exc}")
            code = EXIT_BAD_INPUT
            continue
        _print_report(report)
        if report.truncated and code != EXIT_BAD_INPUT:
            code = EXIT_DATA_LOST
    if serve_web and sink.url:
        _serve_forever(sink.url, web_port=web_port, grpc_port=grpc_port, bind=bind)
    raise typer.Exit(code)


def _refuse_foreign_log(path: Path) -> None:
    """A ROS log is not a session: viewing it would show nothing (say to import it)."""
    from etouch_tools.errors import InvalidDataError
    from etouch_tools.ingest.inspect import not_a_session

    refusal = not_a_session(path)
    if refusal:
        raise InvalidDataError(refusal)


def _screenshot(files: list[Path], out: Path, *, at_s: float | None, frames_per_block: int) -> int:
    """One session rendered by a headless viewer into a PNG; an EtouchError is one line, exit 1."""
    from etouch_tools.view.screenshot import screenshot_session

    if len(files) != 1:
        error("--screenshot OUT.png takes one input")
        return EXIT_USAGE
    if out.suffix.lower() != ".png":
        error(f"--screenshot {out}: the output is a .png file")
        return EXIT_USAGE
    if out.exists() and files[0].exists() and out.resolve() == files[0].resolve():
        error(f"{out}: would overwrite the input file")
        return EXIT_USAGE
    report = screenshot_session(files[0], out, time_s=at_s, frames_per_block=frames_per_block)
    _print_report(report)
    return EXIT_DATA_LOST if report.truncated else 0


def _save_targets(files: list[Path], save: Path | None) -> dict[Path, Path]:
    """Input -> .rrd path. A --save ending in .rrd is one file; anything else is a directory."""
    if save is not None and save.suffix == ".rrd":
        if len(files) > 1:
            error("--save OUT.rrd takes one input; give a directory for several")
            raise typer.Exit(EXIT_USAGE)
        targets = {files[0]: save}
    else:
        if save is not None:
            save.mkdir(parents=True, exist_ok=True)
        targets = {f: (save if save is not None else f.parent) / (stem_of(f) + ".rrd") for f in files}
    outs = list(targets.values())
    if len(set(o.resolve() for o in outs)) < len(outs):
        error("two inputs have the same name; their .rrd files would collide")
        raise typer.Exit(EXIT_USAGE)
    inputs = {f.resolve() for f in files if f.exists()}
    for out in outs:
        if out.resolve() in inputs:
            error(f"{out}: would overwrite an input file")
            raise typer.Exit(EXIT_USAGE)
    return targets


def _with_progress(path: Path, run: Any) -> Any:
    """Run an export with a frame progress bar on stderr when it is a terminal."""
    if not err_console.is_terminal:
        return run(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from etouch_tools.session.reader import SessionReader
    from etouch_tools import wellknown as wk

    with SessionReader(path) as reader:
        total = reader.channels().get(wk.TOPIC_FRAME, ("", 0))[1] or None
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err_console, transient=True) as progress:
        task = progress.add_task(path.name, total=total)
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


def _serve_forever(grpc_url: str, *, web_port: int, grpc_port: int, bind: str) -> None:
    """The web viewer page beside the gRPC server until Ctrl-C or SIGTERM (both stop the page's process)."""
    import signal
    import webbrowser
    from urllib.parse import quote

    from etouch_tools.view.targets import WebViewer

    remote = [] if is_loopback(bind) else reachable_addresses(bind)  # the addresses others open the page at
    page_grpc = f"rerun+http://{url_host(remote[0])}:{grpc_port}/proxy" if remote else grpc_url
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with WebViewer(bind=bind, port=web_port, grpc_url=page_grpc) as web:
            urls = [f"http://{url_host(h)}:{web_port}/?url={quote(f'rerun+http://{url_host(h)}:{grpc_port}/proxy', safe='')}"
                    for h in remote]
            if line := exposed_line(bind, "the web viewer and its gRPC server", urls=urls):
                warn(line)
            page = f"http://localhost:{web_port}/?url={quote(grpc_url, safe='')}"
            console.print(f"web viewer: {page}", highlight=False, soft_wrap=True)
            console.print(f"gRPC: {grpc_url} (rerun --connect {grpc_url}); Ctrl-C to stop", highlight=False, soft_wrap=True)
            if has_display():
                webbrowser.open(page)
            while web.alive():
                time.sleep(0.5)
            warn("the web viewer stopped")
    except KeyboardInterrupt:
        console.print("stopped")
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(_signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt
