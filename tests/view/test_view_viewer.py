"""The real Rerun viewer (headless, offscreen) shows every view of a session with data in it.

Skipped, with the reason, when the viewer cannot run on this machine (no Vulkan driver: install
Debian's `mesa-vulkan-drivers`, as .ci/run does).
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.view import recording_id_for
from etouch_tools.view.screenshot import HeadlessViewer, ViewerUnavailable, image_stats, painted
from view_sessions import write_view_session

pytest.importorskip("PIL", reason="Pillow (the dev extra, via matplotlib) decodes the screenshots")

DATA_VIEWS = {
    "Pressure (kPa)", "Temperature (°C)", "Electrostatic (0-1)", "Input spikes (neuron)", "Hidden spikes (neuron)",
    "Class: truth, estimate, response", "Class probabilities", "Grip force (N)", "Response delay (s)",
    "Interaction intensity",
}
TEXT_VIEWS = {"Session", "Behaviour decisions"}


@pytest.fixture(scope="module")
def viewer():
    try:
        v = HeadlessViewer()
    except ViewerUnavailable as exc:
        pytest.skip(f"headless Rerun viewer cannot run here: {exc}")
    with v:
        yield v


@pytest.mark.slow
def test_connect_streams_to_the_viewer_and_every_view_paints(viewer, tmp_path):
    path = tmp_path / "shown.etouch.mcap"
    write_view_session(path, segments=(("comfort", 2.0), ("stress", 2.0)), seed=5)
    result = CliRunner().invoke(app, ["view", str(path), "--connect", viewer.url])
    assert result.exit_code == 0, result.output
    state = viewer.wait_for_recording(recording_id_for(path, path.stem))
    names = {v.name for v in state.views}
    assert names == DATA_VIEWS | TEXT_VIEWS  # the embedded blueprint, not Rerun's heuristics
    assert all(not v.reports for v in state.views), [(v.name, v.reports) for v in state.views if v.reports]
    whole, shots = viewer.shots(time_s=2.5)
    assert image_stats(whole)["coloured_fraction"] > 0.02
    assert {s.name for s in shots} == names
    for shot in shots:
        assert painted(shot), (shot.name, shot.view_class, image_stats(shot.png))
    assert {s.view_class for s in shots if s.name in TEXT_VIEWS} == {"TextLog", "TextDocument"}


@pytest.mark.slow
def test_the_paint_check_fails_on_empty_views(viewer, tmp_path):
    """The same blueprint with no data in it: every view must count as not painted."""
    import rerun as rr

    from etouch_tools.view import entities as ent
    from etouch_tools.view.blueprint import build_blueprint

    views = dict.fromkeys(("frames", "temperature", "electrostatic", "input_spikes", "hidden_spikes", "class",
                           "truth", "behaviour"), True)
    rec = rr.RecordingStream(ent.APP_ID, recording_id="empty-views")
    rec.save(tmp_path / "empty.rrd", default_blueprint=build_blueprint(views))
    rec.send_columns("/elsewhere", indexes=[rr.TimeColumn("time", duration=[0.0, 4.0])],
                     columns=rr.Scalars.columns(scalars=[0.0, 1.0]))
    rec.flush()
    rec.disconnect()
    viewer.client.open(str(tmp_path / "empty.rrd"))
    viewer.wait_for_recording("empty-views")
    # one view of each kind (each capture is a full offscreen paint, ~2 s)
    sample = {"Pressure (kPa)", "Input spikes (neuron)", "Class: truth, estimate, response", "Grip force (N)",
              "Behaviour decisions", "Session"}
    _, shots = viewer.shots(time_s=2.0, names=sample)
    assert {s.name for s in shots} == sample
    assert [s.name for s in shots if painted(s)] == []


@pytest.mark.slow
def test_serve_web_serves_the_page_and_the_recording(viewer, tmp_path):
    """A real `view --serve-web` process: the web page answers and a viewer receives the recording."""
    import os
    import subprocess
    import sys
    import time
    import urllib.request

    from etouch_tools.view.screenshot import free_port

    path = tmp_path / "served.etouch.mcap"
    write_view_session(path, segments=(("affection", 1.0),), seed=2)
    web_port, grpc_port = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "etouch_tools", "view", str(path), "--serve-web", "--web-port", str(web_port),
         "--grpc-port", str(grpc_port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "DISPLAY": ""},
    )
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(line.startswith("gRPC:") for line in lines):
            lines.append(proc.stdout.readline())
            assert proc.poll() is None, "".join(lines)
        assert any(line.startswith("web viewer: http://localhost:") for line in lines), "".join(lines)
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read().lower()
        viewer.client.open(f"rerun+http://127.0.0.1:{grpc_port}/proxy")
        state = viewer.wait_for_recording(recording_id_for(path, path.stem))
        assert {v.name for v in state.views} >= {"Pressure (kPa)", "Class: truth, estimate, response"}
    finally:
        proc.terminate()
        proc.wait(timeout=20)


@pytest.mark.slow
def test_closing_stops_the_viewer_and_its_launcher():
    """`rerun` is a launcher with the viewer binary as its child: both must be gone after close."""
    import os

    try:
        v = HeadlessViewer()
    except ViewerUnavailable as exc:
        pytest.skip(f"headless Rerun viewer cannot run here: {exc}")
    pgid = v.process.pid
    v.close()
    with pytest.raises(ProcessLookupError):
        os.killpg(pgid, 0)
