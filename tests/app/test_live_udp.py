"""Live recording over loopback UDP with real processes: the emulator feeds the recorder."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.record.emulate import frame_source
from etouch_tools.session.reader import SessionReader

CLI = [sys.executable, "-m", "etouch_tools"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until_bound(port: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Until the recorder listens: our own bind to its port fails."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
        time.sleep(0.05)
    raise AssertionError("the recorder never bound its port")


def start_recorder(out: Path, source: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, "record", "--source", source, "-o", str(out), "--json", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )


def run_emulator(*args: str, timeout_s: float = 60) -> dict:
    report = Path(args[args.index("--report-json") + 1])
    res = subprocess.run([*CLI, "emulate", *args], capture_output=True, text=True, timeout=timeout_s, env=ENV)
    assert res.returncode == 0, res.stderr
    return json.loads(report.read_text())


def finish(proc: subprocess.Popen, timeout_s: float = 60) -> tuple[int, dict, str]:
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, (json.loads(out) if out.strip() else {}), err


def read_frames(path: Path):
    with SessionReader(path) as r:
        assert not r.truncated
        return r.read_frames(), r.metadata_json("recorder"), r.layout()


def expected_rows(layout, seed: int, n: int) -> np.ndarray:
    source = frame_source(layout, seed=seed, script="neutral:5,stress:5,comfort:5,affection:5", loop_s=None)
    return np.stack([next(source)[0] for _ in range(n)])


@pytest.mark.slow
def test_faults_every_arrived_frame_is_in_the_file_and_every_drop_counted(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "live.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "5", "--wait-s", "60")
    wait_until_bound(port, rec)
    em = run_emulator(
        "--udp", f"127.0.0.1:{port}", "--duration", "3", "--seed", "7", "--drop", "0.03", "--duplicate", "0.03",
        "--reorder", "0.03", "--malformed", "0.03", "--report-json", str(tmp_path / "em.json"),
    )
    code, summary, err = finish(rec)
    assert code == 3, err  # frames were lost on the wire: exit 3
    lost = set(em["dropped"]) | set(em["malformed"])
    assert len(lost) > 5 and em["duplicated"] and em["reordered"]  # the faults really happened
    arrived = [s for s in range(em["first_sequence"], em["last_sequence"] + 1) if s not in lost]
    frames, recorder_meta, layout = read_frames(out)
    assert sorted(frames.sequence.tolist()) == arrived
    assert frames.sequence.tolist() == arrived  # the reorder buffer put late packets back in place
    stats = summary["stats"]
    assert stats["drops"] == len(lost)
    assert stats["duplicates"] == len(em["duplicated"])
    assert stats["reordered"] == len(em["reordered"])
    assert stats["malformed"] == len(em["malformed"])
    assert stats["frames_written"] == len(arrived) == summary["frames"]
    assert {k: recorder_meta[k] for k in ("drops", "duplicates", "reordered", "malformed")} == {
        k: stats[k] for k in ("drops", "duplicates", "reordered", "malformed")
    }
    # the bytes are the device's: compare with the simulator the emulator streamed
    truth = expected_rows(layout, 7, em["last_sequence"] + 1)
    assert frames.pressure_kpa.tobytes() == truth[frames.sequence.astype(int)].tobytes()
    assert (layout.rows, layout.cols, layout.temperature_count, layout.sample_rate_hz) == (12, 12, 24, 200.0)
    assert np.all(np.diff(frames.log_time_ns) > 0)


@pytest.mark.slow
def test_waits_for_a_late_device_then_records_duration_pause_and_drift(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "late.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "4")
    wait_until_bound(port, rec)
    time.sleep(1.5)  # the device is not there yet
    em = run_emulator(
        "--udp", f"127.0.0.1:{port}", "--duration", "3", "--pause-at-s", "1", "--pause-s", "1.5",
        "--clock-ppm", "4000", "--report-json", str(tmp_path / "em.json"),
    )
    code, summary, err = finish(rec)
    assert code == 0, err
    frames, _meta, _layout = read_frames(out)
    stats = summary["stats"]
    # --duration counts device time (mapped to host time): frames acquired before 4 s after the first,
    # on a clock 4000 ppm fast; the pause (no acquisition, no sequence gap) is inside that span
    acquired_s = [(k / 200 + (1.5 if k >= 200 else 0)) * 1.004 for k in range(em["frames_acquired"])]
    expected = sum(1 for t in acquired_s if t < 4.0)
    assert 480 < expected < 500 and len(frames) == expected == stats["frames_written"] and stats["drops"] == 0
    assert stats["pauses"] == 1 and stats["longest_pause_s"] == pytest.approx(1.5, abs=0.4)
    assert stats["device_clock_drift_ppm"] == pytest.approx(4000, abs=800)
    gaps_ms = np.diff(frames.log_time_ns) / 1e6
    assert np.median(gaps_ms) == pytest.approx(5.0 * 1.004, abs=0.002)  # the device clock, mapped to host time
    assert gaps_ms.max() == pytest.approx(1505 * 1.004, abs=1)


@pytest.mark.slow
def test_sigkill_then_recover_loses_at_most_about_a_second(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "killed.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}")
    wait_until_bound(port, rec)
    emulator = subprocess.Popen([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", "8"], stderr=subprocess.DEVNULL, env=ENV)
    try:
        deadline = time.monotonic() + 30
        while (not out.exists() or out.stat().st_size < 120_000) and time.monotonic() < deadline:
            time.sleep(0.1)  # until a few seconds are on disk
        time.sleep(0.7)  # kill between flushes
        killed_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        emulator.kill()
        emulator.wait(10)
    info = subprocess.run([*CLI, "info", str(out)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 3 and "truncated" in info.stderr and "recover" in info.stderr
    res = subprocess.run([*CLI, "recover", str(out), "-o", str(tmp_path / "fixed.mcap")], capture_output=True, text=True, timeout=60)
    assert res.returncode == 3, res.stderr
    frames, _meta, _layout = read_frames(tmp_path / "fixed.mcap")
    seqs = frames.sequence.astype(int)
    assert len(frames) > 200 and (np.diff(seqs) == 1).all()  # nothing missing before the loss
    lost_s = (killed_ns - int(frames.log_time_ns[-1])) / 1e9
    assert lost_s < 1.5, f"lost {lost_s:.2f} s"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_signals_finish_a_valid_indexed_file(tmp_path, sig) -> None:
    port, out = free_udp_port(), tmp_path / "stopped.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}")
    wait_until_bound(port, rec)
    emulator = subprocess.Popen([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", "6"], stderr=subprocess.DEVNULL, env=ENV)
    try:
        deadline = time.monotonic() + 30
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        rec.send_signal(sig)
        code, summary, err = finish(rec)
    finally:
        emulator.kill()
        emulator.wait(10)
    assert code == 0, err
    frames, meta, _layout = read_frames(out)
    assert len(frames) == summary["frames"] > 50 and meta["frames_written"] == len(frames) and summary["interrupted"]


@pytest.mark.slow
def test_split_parts_are_whole_sessions_and_add_up(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "split.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "3.5", "--split-s", "1")
    wait_until_bound(port, rec)
    em = run_emulator("--udp", f"127.0.0.1:{port}", "--duration", "3", "--report-json", str(tmp_path / "em.json"))
    code, summary, err = finish(rec)
    assert code == 0, err
    assert [Path(p).name for p in summary["paths"]] == ["split-001.mcap", "split-002.mcap", "split-003.mcap"]
    seqs = []
    for p in summary["paths"]:
        frames, meta, _ = read_frames(Path(p))
        assert meta["part_frames"] == len(frames) and (frames.log_time_ns[-1] - frames.log_time_ns[0]) < 1e9
        seqs += frames.sequence.tolist()
    assert seqs == list(range(em["frames_acquired"]))


@pytest.mark.slow
def test_layout_file_and_mismatched_frames(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "lay.mcap"
    layout = {"rows": 12, "cols": 12, "sample_rate_hz": 200.0, "sensor_model": "acme-palm-v2", "taxel_pitch_mm": 3.5,
              "temperature_names": [f"t{i}" for i in range(24)], "electrostatic_names": [f"e{i}" for i in range(24)]}
    (tmp_path / "layout.json").write_text(json.dumps(layout))
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "1.5", "--layout", str(tmp_path / "layout.json"))
    wait_until_bound(port, rec)
    # a device of another shape first (rejected, counted), then the right one
    run_emulator("--udp", f"127.0.0.1:{port}", "--duration", "0.2", "--grid", "8x8", "--report-json", str(tmp_path / "b.json"))
    run_emulator("--udp", f"127.0.0.1:{port}", "--duration", "1", "--report-json", str(tmp_path / "a.json"))
    code, summary, err = finish(rec)
    frames, _meta, lay = read_frames(out)
    assert lay.sensor_model == "acme-palm-v2" and lay.taxel_pitch_mm == 3.5 and lay.temperature_names[3] == "t3"
    assert len(frames) == 200 and summary["stats"]["malformed_reasons"] == {"layout mismatch": 40}


@pytest.mark.slow
def test_no_device_exits_1_and_writes_nothing(tmp_path) -> None:
    port, out = free_udp_port(), tmp_path / "none.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--wait-s", "1")
    code, _summary, err = finish(rec)
    assert code == 1 and "no frames within 1 s" in err and "Traceback" not in err and not out.exists()
    res = subprocess.run([*CLI, "record", "--source", "udp://nohost", "-o", str(out)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "udp://HOST:PORT" in res.stderr
