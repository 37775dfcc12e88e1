"""The real Rerun viewer (headless, offscreen) shows every view of a session with data in it.

Skipped, with the reason, when the viewer cannot run on this machine (no Vulkan driver: install
Debian's `mesa-vulkan-drivers`, as .ci/run does).
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.view import recording_id_for
from etouch_tools.view.screenshot import HeadlessViewer, ViewerUnavailable, image_stats
from view_sessions import write_view_session

pytest.importorskip("PIL", reason="Pillow (the dev extra, via matplotlib) decodes the screenshots")

DATA_VIEWS = {
    "Pressure (kPa)", "Temperature (°C)", "Electrostatic (0-1)", "Input spikes (neuron)", "Hidden spikes (neuron)",
    "Emotion: truth, estimate, gesture", "Class probabilities", "Grip force (N)", "Response delay (s)",
    "Interaction intensity",
}
TEXT_VIEWS = {"Session", "Behaviour decisions"}
# Measured on empty views (same blueprint, no data): coloured fraction 0.0 for plots, lanes and the
# heat map; grey std 3.2 for the session text, 13.1 for the log (its header). With data: >= 0.028
# coloured (step plots), std >= 37 (text).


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
        stats = image_stats(shot.png)
        if shot.name in TEXT_VIEWS:
            assert stats["grey_std"] > 20, (shot.name, stats)
        else:  # series colours, heat map, lanes, log levels: an empty view is grey chrome only
            assert stats["coloured_fraction"] > 0.01, (shot.name, stats)
