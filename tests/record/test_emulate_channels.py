"""`emulate --temperature-channels N --electrostatic-channels M` stands in for any robot's skin:
real processes over loopback UDP (as tests/app/test_live_udp.py), then classify says what is absent."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from etouch_tools.record.emulate import device_layout, frame_source
from etouch_tools.errors import InvalidDataError
from tests.app.test_live_udp import CLI, ENV, finish, free_udp_port, read_frames, wait_until_bound


@pytest.mark.slow
def test_a_pressure_only_robot_and_one_with_three_electrodes_over_udp(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "robot.mcap"
    rec = subprocess.Popen([*CLI, "record", "--source", f"udp://127.0.0.1:{port}", "-o", str(out), "--duration", "2",
                            "--wait-s", "60", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    wait_until_bound(port, rec)
    sent = subprocess.run([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", "2", "--grid", "16x16",
                           "--rate-hz", "100", "--temperature-channels", "0", "--electrostatic-channels", "3", "--seed", "5",
                           "--report-json", str(tmp_path / "em.json")], capture_output=True, text=True, timeout=60, env=ENV)
    assert sent.returncode == 0, sent.stderr
    assert "16x16 with 0 temperature and 3 electrostatic channels" in sent.stderr
    em = json.loads((tmp_path / "em.json").read_text())
    code, summary, err = finish(rec)
    assert code == 0, err
    frames, _meta, layout = read_frames(out)
    assert (layout.rows, layout.cols, layout.temperature_count, layout.electrostatic_count) == (16, 16, 0, 3)
    assert frames.temperature_c.shape == (len(frames), 0) and frames.electrostatic.shape == (len(frames), 3)
    assert len(frames) == em["frames_acquired"] == summary["frames"]
    # the bytes are the simulator's on that skin
    truth = frame_source(device_layout(16, 16, rate_hz=100, temperature_channels=0, electrostatic_channels=3),
                         seed=5, script="neutral:5,stress:5,comfort:5,affection:5", loop_s=None)
    rows = [next(truth) for _ in range(len(frames))]
    assert frames.electrostatic.tobytes() == np.stack([r[2] for r in rows]).tobytes()

    from typer.testing import CliRunner

    from etouch_tools.cli import app

    report = tmp_path / "report.json"
    res = CliRunner().invoke(app, ["classify", str(out), "-o", str(tmp_path / "robot.etouch.mcap"), "--report", str(report)])
    assert res.exit_code == 0, res.output
    notes = [n for n in json.loads(report.read_text())[0]["notes"] if n.startswith("modalities:")]
    assert notes == ["modalities: no temperature channels in this file, which the model was trained with: "
                     "those 24 inputs stay silent (absent modality, seen in training)"]


def test_channel_counts_are_checked() -> None:
    with pytest.raises(InvalidDataError, match="0..1024"):
        device_layout(12, 12, rate_hz=200, temperature_channels=-1)
    assert device_layout(12, 12, rate_hz=200).temperature_count == 24  # the canonical skin stays the default
