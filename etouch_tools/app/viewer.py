"""Session files in the Rerun viewer: `etouch-tools view` and `etouch_tools.view` as library calls.

    from etouch_tools.app.viewer import FileViews, ViewConfig
    views = FileViews(["a.etouch.mcap", "b.etouch.mcap"], mode="save", save=Path("views/"))
    reports = [views.show(p) for p in views.files]

Where the views go is one mode: `save` (an .rrd per file), `spawn` (the native viewer), `connect`
(a running viewer), `serve` (a gRPC server on this machine; `serve_web` then serves the page) or
`screenshot` (`screenshot_file`, a PNG rendered headless). A foreign log is refused (import it
first). Every option's default lives in `ViewConfig` (the CLI shows them).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from etouch_tools.config import option
from etouch_tools.errors import InvalidDataError, UsageError
from etouch_tools.netbind import DEFAULT_BIND, exposed_line, is_loopback, reachable_addresses, url_host
from etouch_tools.outpath import stem_of
from etouch_tools.view.export import FRAMES_PER_BLOCK, ViewReport
from etouch_tools.view.targets import VIEWER_PORT, RerunTarget, has_display

MODES = ("save", "spawn", "connect", "serve", "screenshot")
NO_DISPLAY_NOTE = "no display: saving each file as NAME.rrd beside it (use --save, --connect or --serve-web to choose)"


@dataclass(frozen=True)
class ViewConfig:
    """How views are read and served: `view`'s options."""

    web_port: int = option(9090, "Port of the web viewer page (with --serve-web).")
    grpc_port: int = option(VIEWER_PORT, "Port of the gRPC server the web viewer reads (with --serve-web).")
    bind: str = option(DEFAULT_BIND, "Address the servers of --serve-web and --spawn listen on; anything but 127.0.0.1 "
                                     "makes the session reachable from the network (no authentication).")
    frames_per_block: int = option(FRAMES_PER_BLOCK, "Frames read and logged at a time; bounds memory.", min=1)


def view_mode(*, save: Path | None = None, spawn: bool = False, connect: str | None = None, serve_web: bool = False,
              screenshot: Path | None = None, at_s: float | None = None) -> tuple[str, list[str]]:
    """The one mode the options ask for, and the notes for the user; with none, `spawn` when there
    is a display, else `save` beside each file. Two modes, or `at_s` without `screenshot`, are a UsageError."""
    given = [(flag, mode) for flag, mode, on in (
        ("--save", "save", save is not None), ("--spawn", "spawn", spawn), ("--connect", "connect", connect is not None),
        ("--serve-web", "serve", serve_web), ("--screenshot", "screenshot", screenshot is not None)) if on]
    if len(given) > 1:
        raise UsageError(f"choose one of {', '.join(flag for flag, _ in given)}")
    if given and given[0][1] == "screenshot":
        return "screenshot", []
    if at_s is not None:
        raise UsageError("--at-s goes with --screenshot")
    if given:
        return given[0][1], []
    return ("spawn", []) if has_display() else ("save", [NO_DISPLAY_NOTE])


def refuse_foreign_log(path: Path | str) -> None:
    """A ROS log is not a session: viewing it would show nothing (say to import it)."""
    from etouch_tools.ingest.inspect import not_a_session

    refusal = not_a_session(Path(path))
    if refusal:
        raise InvalidDataError(refusal)


def save_targets(files: Sequence[Path], save: Path | None) -> dict[Path, Path]:
    """Input -> .rrd path. A `save` ending in .rrd is one file; anything else is a directory (made
    here); None: NAME.rrd beside each input. Never onto an input, never two inputs onto one file."""
    if save is not None and save.suffix == ".rrd":
        if len(files) > 1:
            raise UsageError("--save OUT.rrd takes one input; give a directory for several")
        targets = {files[0]: save}
    else:
        if save is not None:
            save.mkdir(parents=True, exist_ok=True)
        targets = {f: (save if save is not None else f.parent) / (stem_of(f) + ".rrd") for f in files}
    outs = list(targets.values())
    if len({o.resolve() for o in outs}) < len(outs):
        raise UsageError("two inputs have the same name; their .rrd files would collide")
    inputs = {f.resolve() for f in files if f.exists()}
    for out in outs:
        if out.resolve() in inputs:
            raise UsageError(f"{out}: would overwrite an input file")
    return targets


@dataclass
class FileViews:
    """Views of `files` in one `mode` (`view_mode`); `show(path)` views one of them. With `serve`,
    the first file starts the gRPC server (`target.url` is then set) and the streams stay open."""

    files: list[Path]
    mode: str
    save: Path | None = None  # mode save: an .rrd (one file) or a directory; None: beside each file
    connect: str | None = None  # mode connect: the viewer's rerun+http:// URL
    config: ViewConfig = field(default_factory=ViewConfig)
    targets: dict[Path, Path] = field(init=False, default_factory=dict)
    target: RerunTarget | None = field(init=False, default=None)
    streams: list[Any] = field(init=False, default_factory=list)  # served recordings stay open while the server runs

    def __post_init__(self) -> None:
        self.files = [Path(f) for f in self.files]
        if self.mode not in MODES[:4]:
            raise UsageError(f"view mode {self.mode!r}: one of {', '.join(MODES[:4])} (a screenshot: screenshot_file)")
        if self.mode == "save":
            self.targets = save_targets(self.files, self.save)
        else:
            self.target = RerunTarget(self.mode, url=self.connect, grpc_port=self.config.grpc_port, bind=self.config.bind)

    def notes(self) -> list[str]:
        """What the user must know first: a native viewer reachable from the network."""
        if self.mode != "spawn":
            return []
        urls = [f"rerun+http://{url_host(h)}:{VIEWER_PORT}/proxy" for h in reachable_addresses(self.config.bind)]
        line = exposed_line(self.config.bind, "the native viewer's gRPC server", urls=urls)
        return [line] if line else []

    def show(self, path: Path | str, *, on_frames: Callable[[int], None] | None = None) -> ViewReport:
        """View one file (an EtouchError when it cannot be read or is no session)."""
        from etouch_tools.view import export_rrd, view_session

        path = Path(path)
        refuse_foreign_log(path)
        blocks = self.config.frames_per_block
        if self.target is None:
            return export_rrd(path, self.targets[path], frames_per_block=blocks, on_frames=on_frames)
        report = view_session(path, self.target, frames_per_block=blocks, on_frames=on_frames, keep_open=self.mode == "serve")
        self.streams.append(report.stream)
        return report


def frame_count(path: Path | str) -> int | None:
    """How many frames a session holds, from its summary (a progress bar's total); None: unknown."""
    from etouch_tools import wellknown as wk
    from etouch_tools.session.reader import SessionReader

    with SessionReader(path) as reader:
        return reader.channels().get(wk.TOPIC_FRAME, ("", 0))[1] or None


def screenshot_file(files: Sequence[Path], out: Path, *, at_s: float | None = None,
                    config: ViewConfig | None = None) -> ViewReport:
    """One session rendered by a headless viewer into OUT.png (time cursor at `at_s`, default the end)."""
    from etouch_tools.view.screenshot import screenshot_session

    if len(files) != 1:
        raise UsageError("--screenshot OUT.png takes one input")
    if out.suffix.lower() != ".png":
        raise UsageError(f"--screenshot {out}: the output is a .png file")
    if out.exists() and files[0].exists() and out.resolve() == files[0].resolve():
        raise UsageError(f"{out}: would overwrite the input file")
    return screenshot_session(files[0], out, time_s=at_s, frames_per_block=(config or ViewConfig()).frames_per_block)


def serve_web(grpc_url: str, config: ViewConfig | None = None, *, say: Callable[[str], None],
              warn: Callable[[str], None], poll_s: float = 0.5) -> None:
    """The web viewer page beside the gRPC server at `grpc_url`, until the page's process ends (a
    KeyboardInterrupt stops it too, and is raised on). `say` gets the addresses, `warn` the exposure."""
    import time
    import webbrowser
    from urllib.parse import quote

    from etouch_tools.view.targets import WebViewer

    config = config or ViewConfig()
    bind, web_port, grpc_port = config.bind, config.web_port, config.grpc_port
    remote = [] if is_loopback(bind) else reachable_addresses(bind)  # the addresses others open the page at
    page_grpc = f"rerun+http://{url_host(remote[0])}:{grpc_port}/proxy" if remote else grpc_url
    with WebViewer(bind=bind, port=web_port, grpc_url=page_grpc) as web:
        urls = [f"http://{url_host(h)}:{web_port}/?url={quote(f'rerun+http://{url_host(h)}:{grpc_port}/proxy', safe='')}"
                for h in remote]
        if line := exposed_line(bind, "the web viewer and its gRPC server", urls=urls):
            warn(line)
        page = f"http://localhost:{web_port}/?url={quote(grpc_url, safe='')}"
        say(f"web viewer: {page}")
        say(f"gRPC: {grpc_url} (rerun --connect {grpc_url}); Ctrl-C to stop")
        if has_display():
            webbrowser.open(page)
        while web.alive():
            time.sleep(poll_s)
        warn("the web viewer stopped")
