"""`record --classify` (the SNN live) and `record --view` (Rerun live): same results as offline,
and a viewer failure never stops the recording."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from tests.app.test_live_udp import finish, free_udp_port, run_emulator, start_recorder, wait_until_bound

from conftest import write_random_model

runner = CliRunner()


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A real model directory with seeded random weights (the mechanics need no trained net), 1-s windows."""
    return write_random_model(tmp_path_factory.mktemp("model") / "random_model", steps_per_window=8)


def raw(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with SessionReader(path) as r:
        return [(m.log_time_ns, bytes(m.data)) for m in r.iter_raw([topic])]


@pytest.mark.slow
def test_live_classify_equals_offline_classify_bit_for_bit(tmp_path, model_dir) -> None:
    live = tmp_path / "live.mcap"
    res = runner.invoke(app, ["record", "--source", "sim", "--script", "neutral:2,stress:2,comfort:2.3", "--fast",
                              "--seed", "2", "--classify", "--model", str(model_dir), "-o", str(live), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    offline = tmp_path / "offline.mcap"
    res = runner.invoke(app, ["classify", str(live), "--model", str(model_dir), "-o", str(offline)])
    assert res.exit_code == 0, res.output
    for topic in wk.ANNOTATED_TOPICS:
        ours, theirs = raw(live, topic), raw(offline, topic)
        assert len(ours) == 22 and ours == theirs, topic  # (6.3 s - 1 s window) / 0.25 s hop + 1
    assert summary["classified_windows"] == 22
    with SessionReader(live) as r, SessionReader(offline) as o:
        live_prov, offline_prov = r.metadata()[wk.METADATA_PROVENANCE], o.metadata()[wk.METADATA_PROVENANCE]
        assert live_prov["tool"] == "etouch-tools record --classify"
        # one writer of provenance: the same keys, bar the input file's (a live stream has none)
        assert set(offline_prov) - set(live_prov) == {"source_file", "input_size_bytes", "input_mtime_ns"}
        assert set(live_prov) <= set(offline_prov)
        assert int(offline_prov["input_size_bytes"]) == live.stat().st_size
        assert int(offline_prov["input_mtime_ns"]) == live.stat().st_mtime_ns
        # the same attachment name, so re-classifying replaces the card instead of keeping a stale one
        assert list(r.attachments()) == ["model.json"] and list(o.attachments()) == ["model.json"]


@pytest.mark.slow
def test_live_view_saves_every_frame_and_udp_classify_writes_channels(tmp_path, model_dir) -> None:
    from tests.view_sessions import rrd_column

    port, out, rrd = free_udp_port(), tmp_path / "udp.mcap", tmp_path / "live.rrd"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "3.5", "--classify", "--model", str(model_dir),
                         "--view", str(rrd))
    wait_until_bound(port, rec)
    em = run_emulator("--udp", f"127.0.0.1:{port}", "--duration", "3", "--report-json", str(tmp_path / "em.json"))
    code, summary, err = finish(rec)
    assert code == 0, err
    assert summary["frames"] == em["frames_acquired"] == 600
    with SessionReader(out) as r:
        counts = {t: n for t, (_type, n) in r.channels().items()}
    assert counts[wk.TOPIC_CLASS] == counts[wk.TOPIC_BEHAVIOUR] == summary["classified_windows"] == 9  # (3 s - 1) / 0.25 + 1
    times, frames, pressure = rrd_column(rrd, "/skin/pressure", "DepthImage:buffer")
    assert len(times) == 600 and (frames == np.arange(600)).all()
    _t, _f, probs = rrd_column(rrd, "/class/probabilities", "Scalars:scalars")
    assert len(probs) == summary["classified_windows"]


@pytest.mark.parametrize("target", ["rerun+http://127.0.0.1:9/proxy", "/nonexistent-dir/sub/live.rrd"])
@pytest.mark.slow
def test_a_failing_viewer_never_stops_the_recording(tmp_path, target) -> None:
    port, out = free_udp_port(), tmp_path / "v.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "2.5", "--view", target)
    wait_until_bound(port, rec)
    em = run_emulator("--udp", f"127.0.0.1:{port}", "--duration", "2", "--report-json", str(tmp_path / "em.json"))
    code, summary, err = finish(rec)
    assert code == 0, err
    assert summary["frames"] == em["frames_acquired"] == 400
    with SessionReader(out) as r:
        assert not r.truncated and len(r.read_frames()) == 400
    if target.endswith(".rrd"):
        assert "view_error" in summary and "--view stopped" in err
