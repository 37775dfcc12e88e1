"""Screenshots of the real Rerun viewer, with no display: a headless viewer process on localhost.

The viewer renders offscreen (Vulkan; on a machine without a GPU, Mesa's lavapipe from the
Debian package `mesa-vulkan-drivers`). `HeadlessViewer` starts `rerun --headless` bound to
127.0.0.1 on a free port, drives it with `rerun.experimental.ViewerClient`, and stops the process
it started. `ViewerUnavailable` says why a viewer could not run, so tests skip with the reason.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SETTLE_S = 3.0  # lavapipe paints a frame in ~1.5 s at 1920x1080; let a few frames pass


class ViewerUnavailable(RuntimeError):
    """The headless viewer cannot run here (no rerun binary, no Vulkan driver, it crashed)."""


@dataclass
class ViewShot:
    name: str
    view_class: str
    png: bytes


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class HeadlessViewer:
    """A headless Rerun viewer we started; use as a context manager."""

    def __init__(self, *, window_size: str = "1920x1080", startup_timeout_s: float = 30.0) -> None:
        exe = shutil.which("rerun")
        if exe is None:
            raise ViewerUnavailable("the `rerun` executable (rerun-sdk) is not on PATH")
        self.port = free_port()
        self.url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        # Own config dir with analytics off: the viewer never phones home from a test or script.
        self._config = tempfile.TemporaryDirectory(prefix="etouch-rerun-")
        env = {**os.environ, "XDG_CONFIG_HOME": self._config.name, "XDG_DATA_HOME": self._config.name}
        subprocess.run([exe, "analytics", "disable"], env=env, capture_output=True, timeout=30, check=False)
        self._log = open(Path(self._config.name) / "viewer.log", "w+b")  # noqa: SIM115 (closed in close())
        self.process = subprocess.Popen(
            [exe, "--headless", "--bind", "127.0.0.1", "--port", str(self.port), "--window-size", window_size,
             "--hide-welcome-screen"],
            env=env, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True,  # `rerun` is a launcher with the viewer as its child: stop the group
        )
        try:
            self.client = self._connect(startup_timeout_s)
        except Exception:
            self.close()
            raise

    def _connect(self, timeout_s: float) -> Any:
        from rerun.experimental import ViewerClient

        deadline = time.monotonic() + timeout_s
        last = ""
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise ViewerUnavailable(f"the headless viewer exited ({self.process.returncode}): {self._tail()}")
            try:
                client = ViewerClient.connect(self.url)
                client.get_state()
                return client
            except Exception as exc:  # noqa: BLE001 - not listening yet
                last = str(exc)
                time.sleep(0.3)
        raise ViewerUnavailable(f"the headless viewer did not answer within {timeout_s:.0f} s: {last or self._tail()}")

    def _tail(self, lines: int = 3) -> str:
        """Why the viewer stopped: its panic message (e.g. 'Failed to get render context' without a
        Vulkan driver), else its last lines."""
        self._log.flush()
        self._log.seek(0)
        text = [ln.strip() for ln in self._log.read().decode(errors="replace").splitlines() if ln.strip()]
        panic = next((ln for ln in text if "panicked at" in ln), None)
        if panic:
            return panic.split("panicked at", 1)[1].strip(" :'")
        return " | ".join(text[-lines:]) or "no output"

    def wait_for_recording(self, recording_id: str, *, timeout_s: float = 30.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.client.get_state()
            rec = next((r for r in state.recordings if r.store_id.endswith(":" + recording_id)), None)
            if rec is not None and state.views:
                return state
            time.sleep(0.3)
        raise TimeoutError(f"recording {recording_id} did not reach the viewer within {timeout_s:.0f} s")

    def shots(
        self, *, time_s: float | None = None, settle_s: float = SETTLE_S, names: set[str] | None = None
    ) -> tuple[bytes, list[ViewShot]]:
        """(whole viewer PNG, one PNG per view, or per named view) at time_s seconds on `time`.

        Each view capture is a full offscreen paint (~2 s on lavapipe).
        """
        if time_s is not None:
            self.client.set_time("time", duration=float(time_s), play_state="paused")
        time.sleep(settle_s)
        self.client.take_screenshot()  # throw-away: the first capture may still show toasts
        time.sleep(1.0)
        whole = self.client.take_screenshot()
        views = [
            ViewShot(v.name, v.view_class, self.client.take_screenshot(v.view_id))
            for v in self.client.get_state().views
            if names is None or v.name in names
        ]
        return whole, views

    def close(self) -> None:
        """Stop the launcher and the viewer it started (the process group we created), then wait."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.process.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.process.wait(timeout=10)
                deadline = time.monotonic() + 10
                while _group_alive(self.process.pid) and time.monotonic() < deadline:
                    time.sleep(0.1)
                if not _group_alive(self.process.pid):
                    break
            except subprocess.TimeoutExpired:
                continue
        self._log.close()
        self._config.cleanup()

    def __enter__(self) -> HeadlessViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def image_stats(png: bytes) -> dict[str, float]:
    """Grey-level standard deviation and the fraction of coloured pixels (data, not chrome)."""
    import io

    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64) / 255.0
    hi, lo = rgb.max(axis=2), rgb.min(axis=2)
    saturation = np.where(hi > 0, (hi - lo) / np.maximum(hi, 1e-9), 0.0)
    coloured = (saturation > 0.35) & (hi > 0.25)
    return {"grey_std": float(rgb.mean(axis=2).std() * 255.0), "coloured_fraction": float(coloured.mean())}


# Measured on empty views (same blueprint, no data): coloured fraction 0.0 for plots, lanes and the
# heat map; grey std 3.2 for a text document, 13.1 for a text log (its header). With data: >= 0.028
# coloured (step plots), std >= 37 (text).
TEXT_VIEW_CLASSES = ("TextLog", "TextDocument")
MIN_COLOURED_FRACTION = 0.01
MIN_TEXT_GREY_STD = 20.0


def painted(shot: ViewShot) -> bool:
    """Whether a view shows data: colour for plots, lanes and heat maps; contrast for text views."""
    stats = image_stats(shot.png)
    if shot.view_class in TEXT_VIEW_CLASSES:
        return stats["grey_std"] > MIN_TEXT_GREY_STD
    return stats["coloured_fraction"] > MIN_COLOURED_FRACTION


def screenshot_session(path: Path | str, out_png: Path | str, *, time_s: float | None = None,
                       window_size: str = "1920x1080", frames_per_block: int = 4096) -> Any:
    """`view FILE --screenshot OUT.png`: the whole view of one session as a PNG, with no display.

    Returns the ViewReport (`out_path` = the PNG). EtouchError, one line, when no renderer can run
    here (no `rerun` binary, no Vulkan driver) or the viewer fails; the PNG is written to a temp
    file and renamed, so a failed shot leaves no partial file."""
    from etouch_tools.errors import EtouchError
    from etouch_tools.view.export import view_session

    path, out_png = Path(path), Path(out_png)
    if not out_png.parent.is_dir():
        raise EtouchError(f"{out_png.parent}: output directory does not exist")
    try:
        viewer = HeadlessViewer(window_size=window_size)
    except ViewerUnavailable as exc:
        raise EtouchError(
            f"{path}: no renderer for a headless screenshot ({exc}); install a Vulkan driver (Debian: mesa-vulkan-drivers) "
            "or use --save OUT.rrd and open it elsewhere"
        ) from None
    with viewer:
        report = view_session(path, lambda rec, bp: rec.connect_grpc(viewer.url, default_blueprint=bp),
                              frames_per_block=frames_per_block)
        try:
            viewer.wait_for_recording(report.recording_id)
            whole, _ = viewer.shots(time_s=time_s, names=set())
        except (TimeoutError, ViewerUnavailable) as exc:
            raise EtouchError(f"{path}: the headless viewer did not render the view ({exc})") from None
        except Exception as exc:  # noqa: BLE001 - the viewer client's errors are not typed; one line, not a traceback
            raise EtouchError(f"{path}: the headless viewer failed ({type(exc).__name__}: {exc})") from None
    from etouch_tools.session.atomic import write_bytes

    write_bytes(out_png, whole, overwrite=True)  # replacing a screenshot is this command's own rule (not changed here)
    report.out_path = out_png
    return report
