"""`record --source sim`: scripted sessions, real-time pacing, stopping, splitting."""

from __future__ import annotations

import pytest
import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from tests.app.test_live_udp import CLI, ENV

runner = CliRunner()


def record(*args: str):
    return runner.invoke(app, ["record", "--source", "sim", "--json", *args])


def test_fast_scripted_session_labels_seed_and_metadata(tmp_path) -> None:
    res = record("--script", "neutral:1,stress:0.5,comfort:1,affection:1.5", "--seed", "11", "--fast", "-o", str(tmp_path / "a.mcap"))
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["frames"] == 800
    with SessionReader(tmp_path / "a.mcap") as r:
        frames = r.read_frames()
        labels = r.labels()
        session = r.metadata()["session"]
        assert not r.truncated and len(frames) == 800
    assert [(l.class_name, (l.end_time_ns - l.start_time_ns) / 1e9) for l in labels] == [
        ("neutral", 1.0), ("stress", 0.5), ("comfort", 1.0), ("affection", 1.5)]
    assert labels[0].start_time_ns == frames.log_time_ns[0] and labels[-1].end_time_ns == frames.log_time_ns[-1] + 5_000_000
    assert session["seed"] == "11" and session["source"] == "sim" and session["script"].startswith("neutral:1")
    assert (np.diff(frames.log_time_ns) == 5_000_000).all() and (np.diff(frames.sequence.astype(np.int64)) == 1).all()
    again = record("--script", "neutral:1,stress:0.5,comfort:1,affection:1.5", "--seed", "11", "--fast", "-o", str(tmp_path / "b.mcap"))
    assert again.exit_code == 0
    with SessionReader(tmp_path / "b.mcap") as r:
        assert r.read_frames().pressure_kpa.tobytes() == frames.pressure_kpa.tobytes()  # same seed, same touch
    other = record("--script", "neutral:1", "--seed", "12", "--fast", "-o", str(tmp_path / "c.mcap"))
    with SessionReader(tmp_path / "c.mcap") as r:
        assert r.read_frames().pressure_kpa.tobytes() != frames.pressure_kpa[:200].tobytes()
    assert other.exit_code == 0


def test_duration_cuts_the_script(tmp_path) -> None:
    res = record("--script", "stress:5,comfort:5", "--duration", "6.5", "--fast", "-o", str(tmp_path / "d.mcap"))
    assert res.exit_code == 0, res.output
    with SessionReader(tmp_path / "d.mcap") as r:
        assert len(r.read_frames()) == 1300
        assert [(l.class_name, (l.end_time_ns - l.start_time_ns) / 1e9) for l in r.labels()] == [("stress", 5.0), ("comfort", 1.5)]


@pytest.mark.slow
def test_real_time_pacing_and_ctrl_c_leaves_a_valid_file_with_honest_labels(tmp_path) -> None:
    out = tmp_path / "rt.mcap"
    started = time.monotonic()
    proc = subprocess.Popen([*CLI, "record", "--source", "sim", "--script", "neutral:1.2,stress:10", "-o", str(out), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    deadline = time.monotonic() + 30
    while not out.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    elapsed_s = time.monotonic() - started
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    with SessionReader(out) as r:
        assert not r.truncated
        frames, labels = r.read_frames(), r.labels()
    recorded_s = len(frames) / 200
    assert summary["interrupted"] and 1.5 < recorded_s <= elapsed_s  # paced: never ahead of the wall clock
    end_ns = int(frames.log_time_ns[-1]) + 5_000_000
    assert [l.class_name for l in labels] == ["neutral", "stress"] and labels[-1].end_time_ns == end_ns  # clipped to the data


def test_max_size_splits_into_whole_parts(tmp_path) -> None:
    res = record("--script", "stress:20", "--fast", "--max-size", "300kB", "-o", str(tmp_path / "big.mcap"))
    assert res.exit_code == 0, res.output
    paths = [Path(p) for p in json.loads(res.stdout)["paths"]]
    assert len(paths) >= 3 and paths[0].name == "big-001.mcap"
    total, seqs = 0, []
    for p in paths:
        with SessionReader(p) as r:
            assert not r.truncated and r.layout().rows == 12 and r.labels()[0].class_name == "stress"
            seqs += r.read_frames().sequence.tolist()
        total += 1
        assert p.stat().st_size < 300_000 + 300 * 1024
    assert seqs == list(range(4000))


def test_existing_output_and_bad_options_are_one_line(tmp_path) -> None:
    out = tmp_path / "x.mcap"
    out.write_bytes(b"precious")
    res = record("--script", "neutral:1", "--fast", "-o", str(out))
    assert res.exit_code == 1 and "--overwrite" in res.stderr and out.read_bytes() == b"precious"
    assert record("--script", "neutral:1", "--fast", "-o", str(out), "--overwrite").exit_code == 0
    bad = record("--script", "happy:3", "--fast", "-o", str(tmp_path / "y.mcap"))
    assert bad.exit_code == 1 and "bad script segment" in bad.stderr
    assert record("--script", "neutral:1", "--fast", "--max-size", "lots", "-o", str(tmp_path / "z.mcap")).exit_code == 1
    assert runner.invoke(app, ["record", "--source", "tcp://x:1", "-o", str(tmp_path / "w.mcap")]).exit_code == 1
