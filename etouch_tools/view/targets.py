"""Where a Rerun stream goes: the one place that decides spawn, save, connect or serve.

`view` (files) and `record --view` (live) both attach their `RecordingStream` through a
`RerunTarget`, with the stream's blueprint as its default.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from etouch_tools.errors import EtouchError
from etouch_tools.netbind import DEFAULT_BIND, check_port_free, local_host, url_host

VIEWER_PORT = 9876  # the native viewer's gRPC port (Rerun's default)
DEFAULT_GRPC_URL = f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"
WEB_START_TIMEOUT_S = 20.0


@dataclass
class RerunTarget:
    """`kind`: "spawn" (start or reuse the native viewer), "save" (`path`, an .rrd file),
    "connect" (a running viewer at `url`) or "serve" (a gRPC server on this machine, port
    `grpc_port`; the first stream starts it and sets `url`, later ones connect to it).
    A viewer or server started here listens on `bind` (loopback unless asked)."""

    kind: str
    path: Path | None = None
    url: str | None = None
    grpc_port: int = VIEWER_PORT
    bind: str = DEFAULT_BIND

    @classmethod
    def parse(cls, text: str, *, bind: str = DEFAULT_BIND) -> RerunTarget:
        """`spawn`, a `rerun+http://HOST:PORT/proxy` URL, or a path ending in `.rrd`."""
        if text == "spawn":
            return cls("spawn", bind=bind)
        if text.endswith(".rrd"):
            return cls("save", path=Path(text))
        return cls("connect", url=text)

    @classmethod
    def save(cls, path: Path | str) -> RerunTarget:
        return cls("save", path=Path(path))

    def __call__(self, rec: Any, blueprint: Any) -> None:
        """Attach `rec` (the `connect(rec, blueprint)` of `view.view_session`)."""
        if self.kind == "spawn":
            rec.connect_grpc(spawn_viewer(port=VIEWER_PORT, bind=self.bind), default_blueprint=blueprint)
        elif self.kind == "save":
            rec.save(self.path, default_blueprint=blueprint)
        elif self.kind == "serve" and self.url is None:
            import rerun as rr

            check_port_free(self.bind, self.grpc_port, what="the gRPC server (--grpc-port)")
            rec.set_sinks(rr.GrpcServerSink(bind_ip=self.bind, port=self.grpc_port), default_blueprint=blueprint)
            self.url = f"rerun+http://{url_host(local_host(self.bind))}:{self.grpc_port}/proxy"
        else:
            rec.connect_grpc(self.url, default_blueprint=blueprint)

    def __str__(self) -> str:
        return str(self.path) if self.kind == "save" else (self.url or self.kind)


def spawn_viewer(*, port: int, bind: str) -> str:
    """Start (or reuse, when one listens on `port`) the native viewer; its gRPC server binds `bind`
    (Rerun's own default is every interface). Returns the URL to stream to."""
    import rerun_bindings  # rerun-sdk is pinned: `spawn` with `extra_args` is the one way to pass --bind

    rerun_bindings.spawn(port=port, memory_limit="75%", server_memory_limit="1GiB", hide_welcome_screen=False,
                         detach_process=True, executable_name="rerun", executable_path=None,
                         extra_args=["--bind", bind], extra_env=[("RERUN_APP_ONLY", "true")])
    return f"rerun+http://{url_host(local_host(bind))}:{port}/proxy"


class WebViewer:
    """The Rerun web viewer (the page, not the data) served on `bind`:`port` by a `rerun --serve-web`
    process we start and stop (the SDK's own `serve_web_viewer` always binds every interface)."""

    def __init__(self, *, bind: str, port: int, grpc_url: str) -> None:
        import os
        import subprocess

        self.bind, self.port = bind, port
        check_port_free(bind, port, what="the web viewer (--web-port)")
        self.process = subprocess.Popen(  # noqa: S603 - the rerun-sdk binary, our arguments
            [rerun_executable(), "--serve-web", "--bind", bind, "--web-viewer-port", str(port), grpc_url],
            env={**os.environ, "RERUN_APP_ONLY": "true"}, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True,
        )
        try:
            self._wait_listening()
        except BaseException:
            self.close()
            raise

    def _wait_listening(self) -> None:
        import socket
        import time

        deadline = time.monotonic() + WEB_START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise EtouchError(f"the web viewer could not serve on {self.bind}:{self.port} (is the port taken?)")
            try:
                with socket.create_connection((local_host(self.bind), self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.1)
        raise EtouchError(f"the web viewer did not start on {self.bind}:{self.port} within {WEB_START_TIMEOUT_S:.0f} s")

    def alive(self) -> bool:
        return self.process.poll() is None

    def close(self) -> None:
        import subprocess

        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def rerun_executable() -> str:
    """The viewer binary rerun-sdk ships (not its Python launcher, so stopping it stops the server)."""
    import importlib.util
    import shutil

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.is_file():
            return str(exe)
    found = shutil.which("rerun")
    if found is None:
        raise EtouchError("the `rerun` executable of rerun-sdk is not installed")
    return found


def has_display() -> bool:
    """Whether a native viewer window can open here."""
    import os
    import sys

    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_rrd(path: Path | str) -> bool:
    """Open a saved view in the native viewer, detached; False when `rerun` is not on PATH. The
    viewer also opens its gRPC port for SDKs (every interface by Rerun's default): loopback here."""
    import shutil
    import subprocess

    exe = shutil.which("rerun")
    if exe is None:
        return False
    subprocess.Popen([exe, "--bind", DEFAULT_BIND, str(path)], start_new_session=True)  # noqa: S603 - our own file
    return True
