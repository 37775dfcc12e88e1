"""`view FILE --screenshot OUT.png`: the view rendered by a real headless viewer (real processes).

The shot itself is skipped, with the reason, when no renderer can run here; the no-renderer path
is tested for real by hiding the Vulkan driver from the viewer (VK_ICD_FILENAMES naming a file
that does not exist: the Vulkan loader then finds no driver, and the viewer cannot render).
"""

from __future__ import annotations

import io
import os
import subprocess
import sys

import pytest

from etouch_tools.view.screenshot import image_stats
from view_sessions import write_view_session

CLI = [sys.executable, "-m", "etouch_tools"]


def run(*args, env=None, timeout_s: float = 180):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, **(env or {})})


@pytest.mark.slow
def test_screenshot_writes_the_whole_view_as_png(tmp_path):
    pytest.importorskip("PIL", reason="Pillow decodes the screenshot")
    from PIL import Image

    path = tmp_path / "shown.etouch.mcap"
    write_view_session(path, segments=(("comfort", 2.0), ("stress", 2.0)), seed=5)
    out = tmp_path / "view.png"
    res = run("view", path, "--screenshot", out, "--at-s", "2.5")
    if res.returncode == 1 and "no renderer" in res.stderr:
        pytest.skip(f"no headless renderer here: {res.stderr.strip()}")
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr and "800 frames (4.0 s)" in res.stdout and str(out) in res.stdout
    png = out.read_bytes()
    image = Image.open(io.BytesIO(png))
    assert image.format == "PNG" and image.size == (1920, 1080)
    assert image_stats(png)["coloured_fraction"] > 0.02  # plots, lanes and the heat map painted
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_without_a_renderer_one_line_and_exit_1(tmp_path):
    path = tmp_path / "shown.etouch.mcap"
    write_view_session(path, segments=(("comfort", 1.0),), seed=2)
    out = tmp_path / "view.png"
    res = run("view", path, "--screenshot", out, env={"VK_ICD_FILENAMES": str(tmp_path / "no-driver.json")})
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "no renderer for a headless screenshot" in lines[0]
    assert "Traceback" not in res.stderr and not out.exists()


@pytest.mark.slow
def test_screenshot_usage_errors(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for p in (a, b):
        write_view_session(p, segments=(("neutral", 1.0),), seed=1)
    res = run("view", a, b, "--screenshot", tmp_path / "x.png")
    assert res.returncode == 2 and "takes one input" in res.stderr
    res = run("view", a, "--screenshot", tmp_path / "x.png", "--save", tmp_path / "x.rrd")
    assert res.returncode == 2 and "choose one of --save, --screenshot" in res.stderr
    res = run("view", a, "--at-s", "1", "--save", tmp_path / "x.rrd")
    assert res.returncode == 2 and "--at-s goes with --screenshot" in res.stderr
    res = run("view", a, "--screenshot", tmp_path / "x.jpg")
    assert res.returncode == 2 and "is a .png file" in res.stderr
