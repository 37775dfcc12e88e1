"""Serial round trip over a pseudo-terminal: the emulator writes lines, the recorder reads them (pyserial)."""

from __future__ import annotations

import os
import subprocess
import tty

import numpy as np
import pytest

from etouch_tools.record.sources import SerialSource
from etouch_tools.record.wire import WireFrame, encode_line
from tests.app.test_live_udp import CLI, ENV, expected_rows, finish, read_frames, start_recorder


@pytest.mark.parametrize("line_format,faults", [("text", []), ("base64", ["--malformed", "0.05", "--drop", "0.02"])])
@pytest.mark.slow
def test_pty_round_trip(tmp_path, line_format, faults) -> None:
    report = tmp_path / "em.json"
    emulator = subprocess.Popen(
        [*CLI, "emulate", "--pty", "--delay-s", "3", "--duration", "2", "--seed", "5", "--line-format", line_format,
         "--report-json", str(report), *faults],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )
    try:
        first = emulator.stdout.readline()  # "serial device: /dev/pts/N"
        assert first.startswith("serial device: "), emulator.stderr.read()
        device = first.split(": ", 1)[1].strip()
        out = tmp_path / "serial.mcap"
        rec = start_recorder(out, f"serial://{device}?baud=921600", "--duration", "10", "--wait-s", "30")
        code, summary, err = finish(rec)  # ends when the emulator closes the line
        emulator.wait(30)
    finally:
        emulator.kill()
    import json

    em = json.loads(report.read_text())
    lost = set(em["dropped"]) | set(em["malformed"]) | set(em["undelivered"])  # undelivered: the pty was full
    frames, meta, layout = read_frames(out)
    assert frames.sequence.tolist() == [s for s in range(em["frames_acquired"]) if s not in lost]
    assert summary["stats"]["drops"] == len(lost) and summary["stats"]["malformed"] == len(em["malformed"])
    assert code == (3 if lost else 0), err
    truth = expected_rows(layout, 5, em["frames_acquired"])
    assert frames.pressure_kpa.tobytes() == truth[frames.sequence.astype(int)].tobytes()
    assert meta["source"].startswith("serial://")


def test_serial_source_skips_comments_garbage_and_a_cut_first_line() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        source = SerialSource(os.ttyname(slave), baud=115200)
        frame = WireFrame(3, 1000, 2, 2, 100.0, np.ones((2, 2), np.float32), np.zeros(1, np.float32), np.zeros(0, np.float32))
        line = encode_line(frame)
        os.write(master, line[10:] + b"# firmware 1.0\n" + b"garbage\n" + line)
        arrivals = []
        for _ in range(20):
            arrivals += source.read(0.05)
            if len(arrivals) >= 2:
                break
        assert [a.error for a in arrivals] == ["unknown line", ""]
        assert arrivals[1].frame.sequence == 3 and arrivals[1].frame.pressure_kpa.sum() == 4
        source.close()
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.slow
def test_missing_serial_device_is_one_line(tmp_path) -> None:
    res = subprocess.run([*CLI, "record", "--source", "serial:///dev/does-not-exist?baud=9600", "-o", str(tmp_path / "x.mcap")],
                         capture_output=True, text=True, timeout=60, env=ENV)
    assert res.returncode == 1 and "cannot open" in res.stderr and "Traceback" not in res.stderr
