"""Where a Rerun stream goes: the one place that decides spawn, save, connect or serve.

`view` (files) and `record --view` (live) both attach their `RecordingStream` through a
`RerunTarget`, with the stream's blueprint as its default.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"


@dataclass
class RerunTarget:
    """`kind`: "spawn" (start or reuse the native viewer), "save" (`path`, an .rrd file),
    "connect" (a running viewer at `url`) or "serve" (a gRPC server on this machine, port
    `grpc_port`; the first stream starts it and sets `url`, later ones connect to it)."""

    kind: str
    path: Path | None = None
    url: str | None = None
    grpc_port: int = 9876

    @classmethod
    def parse(cls, text: str) -> RerunTarget:
        """`spawn`, a `rerun+http://HOST:PORT/proxy` URL, or a path ending in `.rrd`."""
        if text == "spawn":
            return cls("spawn")
        if text.endswith(".rrd"):
            return cls("save", path=Path(text))
        return cls("connect", url=text)

    @classmethod
    def save(cls, path: Path | str) -> RerunTarget:
        return cls("save", path=Path(path))

    def __call__(self, rec: Any, blueprint: Any) -> None:
        """Attach `rec` (the `connect(rec, blueprint)` of `view.view_session`)."""
        if self.kind == "spawn":
            rec.spawn(default_blueprint=blueprint)
        elif self.kind == "save":
            rec.save(self.path, default_blueprint=blueprint)
        elif self.kind == "serve" and self.url is None:
            self.url = rec.serve_grpc(grpc_port=self.grpc_port, default_blueprint=blueprint)
        else:
            rec.connect_grpc(self.url, default_blueprint=blueprint)

    def __str__(self) -> str:
        return str(self.path) if self.kind == "save" else (self.url or self.kind)


def has_display() -> bool:
    """Whether a native viewer window can open here."""
    import os
    import sys

    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_rrd(path: Path | str) -> bool:
    """Open a saved view in the native viewer, detached; False when `rerun` is not on PATH."""
    import shutil
    import subprocess

    exe = shutil.which("rerun")
    if exe is None:
        return False
    subprocess.Popen([exe, str(path)], start_new_session=True)  # noqa: S603 - our own file
    return True
