"""The heavy commands the docs show (`<!-- docs: covered-by ... -->`), run here on small sizes.

Each test runs the documented command line with the same subcommands and options as its block,
with sizes cut down (a dataset of a few sessions, one epoch, a second of frames), so
`tests/test_docs.py` can check that the docs and this file name the same things.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
from pathlib import Path

import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from tests.app.test_live_udp import CLI, ENV, finish, free_udp_port, wait_until_bound

runner = CliRunner()


def _ok(args: list[str]) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("docs") / "etouch-train"
    _ok(["synth", "dataset", str(out), "--per-class", "6", "--seed", "1"])
    return out


@pytest.mark.slow
def test_shipped_model_recipe_runs(small_dataset: Path, tmp_path: Path) -> None:
    """docs/snn.md: how the shipped model is made (`--per-class 300` there)."""
    again = tmp_path / "again"
    _ok(["synth", "dataset", str(again), "--per-class", "1", "--seed", "1"])
    first = sorted(p.name for p in (again / "sessions").iterdir())
    assert len(first) == 4 and (again / "manifest.csv").is_file()
    from conftest import write_random_model

    out = write_random_model(tmp_path / "default_model")  # the shipped model is there: replaced, as asked
    _ok(["train", str(small_dataset), "--out", str(out), "--preset", "shipped", "--epochs", "1", "--overwrite"])
    card = json.loads((out / "model.json").read_text())
    config = card["training"]["config"]
    assert (config["warmth_prob"], config["flip_prob"], config["max_shift_taxels"], config["seed"]) == (0.3, 0.5, 1, 0)
    assert config["encoder"] == card["encoder"]["kind"] == "rate+delta" and card["architecture"]["inputs"] == 480


def test_pressure_only_recipe_runs(small_dataset: Path, tmp_path: Path) -> None:
    """docs/snn.md: the pressure-only recipe (200 epochs there)."""
    out = tmp_path / "recipe"
    _ok(["train", str(small_dataset), "--out", str(out), "--seed", "0", "--epochs", "1", "--patience", "40",
         "--flip-prob", "0.5", "--max-shift-taxels", "1", "--zoom-prob", "0.15", "--pressure-only-prob", "0.5",
         "--val-pressure-only-weight", "0.5", "--pressure-knee-kpa", "5"])
    config = json.loads((out / "model.json").read_text())["training"]["config"]
    assert config["flip_prob"] == 0.5 and config["zoom_prob"] == 0.15 and config["pressure_only_prob"] == 0.5


def _record_udp(tmp_path: Path, out: Path, *args: str, seconds: str = "3") -> tuple[int, dict, str]:
    port = free_udp_port()
    rec = subprocess.Popen([*CLI, "record", "--source", f"udp://127.0.0.1:{port}", "-o", str(out), "--json", *args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    wait_until_bound(port, rec)
    emulated = subprocess.run([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", seconds],
                              capture_output=True, text=True, timeout=120, env=ENV)
    assert emulated.returncode == 0, emulated.stderr
    return finish(rec)


@pytest.mark.slow
def test_udp_recording_commands(tmp_path: Path) -> None:
    """docs/live-recording.md: `record --source udp://...` with --duration, --split-s, --classify, --view."""
    code, summary, err = _record_udp(tmp_path, tmp_path / "day.mcap", "--duration", "2", "--split-s", "1")
    assert code == 0, err
    parts = sorted(tmp_path.glob("day-*.mcap"))
    assert [p.name for p in parts] == ["day-001.mcap", "day-002.mcap"]
    code, summary, err = _record_udp(tmp_path, tmp_path / "live.mcap", "--duration", "1.5", "--classify",
                                     "--view", str(tmp_path / "live.rrd"))
    assert code == 0, err
    with SessionReader(tmp_path / "live.mcap") as r:
        assert r.channels()["/etouch/class"][1] >= 1
    assert (tmp_path / "live.rrd").stat().st_size > 0


def _drain(fd: int, into: bytearray) -> None:
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # EIO: the other side closed
            return
        if not chunk:
            return
        into.extend(chunk)


@pytest.mark.slow
def test_serial_recording_with_a_layout_file(tmp_path: Path) -> None:
    """docs/live-recording.md: `emulate --pty` into `record --source serial://...?baud=N --layout FILE`,
    and `emulate --serial DEV --baud N --line-format base64` onto a port we read."""
    layout = {"rows": 12, "cols": 12, "sample_rate_hz": 200.0, "sensor_model": "acme-palm-v2", "taxel_pitch_mm": 3.5,
              "temperature_names": [f"t{i}" for i in range(24)], "electrostatic_names": [f"e{i}" for i in range(24)]}
    (tmp_path / "palm.json").write_text(json.dumps(layout))
    emulator = subprocess.Popen([*CLI, "emulate", "--pty", "--delay-s", "3", "--duration", "1"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        first = emulator.stdout.readline()  # "serial device: /dev/pts/N"
        assert first.startswith("serial device: "), emulator.stderr.read()
        device = first.split(": ", 1)[1].strip()
        out = tmp_path / "live.mcap"
        rec = subprocess.Popen([*CLI, "record", "--source", f"serial://{device}?baud=921600", "--layout",
                                str(tmp_path / "palm.json"), "-o", str(out), "--json", "--duration", "10", "--wait-s", "30"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        code, summary, err = finish(rec)  # ends when the emulator closes the line
        emulator.wait(30)
    finally:
        emulator.kill()
    assert code in (0, 3), err  # 3 if the pty was full and a line was lost
    with SessionReader(out) as r:
        assert r.layout().sensor_model == "acme-palm-v2" and r.channels()["/etouch/skin/frame"][1] > 0

    master, slave = os.openpty()
    received = bytearray()
    reader = threading.Thread(target=_drain, args=(master, received), daemon=True)
    reader.start()
    try:
        sent = subprocess.run([*CLI, "emulate", "--serial", os.ttyname(slave), "--baud", "921600", "--line-format", "base64",
                               "--duration", "0.5"], capture_output=True, text=True, timeout=120, env=ENV)
    finally:
        os.close(slave)
        reader.join(10)
        os.close(master)
    assert sent.returncode == 0, sent.stderr
    lines = bytes(received).splitlines()
    assert len(lines) >= 50 and all(line.startswith(b"$ETSB,") for line in lines[1:-1])


def test_import_then_train_by_subject(tmp_path: Path) -> None:
    """docs/import.md: `import DATASET_DIR -o OUT_DIR --label-map MAP.json`, then `train --split subject`."""
    import numpy as np

    data = tmp_path / "mydata"
    (data / "caps").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = ["file,label,subject"]
    for subject in ("p01", "p02", "p03", "p04", "p05"):
        for label in ("Punch", "Tap", "Stroke", "hug"):
            name = f"caps/{subject}_{label}.npz"
            np.savez(data / name, pressure=rng.random((20, 6, 6)).astype(np.float32), time_s=np.arange(20) / 10.0)
            rows.append(f"{name},{label},{subject}")
    (data / "manifest.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "map.json").write_text(json.dumps({"Punch": "stress", "Tap": "neutral", "Stroke": "comfort", "hug": "affection"}))
    out = tmp_path / "imported"
    _ok(["import", str(data), "-o", str(out), "--label-map", str(tmp_path / "map.json")])
    model = tmp_path / "model"
    _ok(["train", str(out), "--split", "subject", "--out", str(model), "--epochs", "1"])
    sides = json.loads((model / "model.json").read_text())["data"]["split_subjects"]
    assert not set(sides["train"]) & (set(sides["val"]) | set(sides["test"]))
