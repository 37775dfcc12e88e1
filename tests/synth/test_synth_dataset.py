"""The synthetic dataset (manifest, split, files) and the `synth` commands."""

from __future__ import annotations

import pytest
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
from typer.testing import CliRunner

from conftest import interruptible

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from etouch_tools.synth import SkinSimulator
from etouch_tools.dataset_dir import read_manifest as _read_manifest
from etouch_tools.synth.dataset import plan_dataset, subjects_for, write_dataset


def read_manifest(path):
    return _read_manifest(path)[1]

runner = CliRunner()


def test_plan_is_stratified_70_15_15():
    items = plan_dataset(seed=3, per_class=300, subjects=24)
    assert len(items) == 1200
    counts = Counter((it.label, it.split) for it in items)
    for name in wk.EMOTIONS:
        assert (counts[(name, "train")], counts[(name, "val")], counts[(name, "test")]) == (210, 45, 45)
    assert len({it.file for it in items}) == 1200
    assert len({it.seed for it in items}) == 1200  # one session seed each
    used = Counter(it.subject.subject_id for it in items)
    assert len(used) == 24 and min(used.values()) > 20


def test_plan_is_deterministic_and_seeds_give_other_subjects():
    a = plan_dataset(seed=5, per_class=20, subjects=10)
    assert a == plan_dataset(seed=5, per_class=20, subjects=10)
    ids5 = {s.subject_id for s in subjects_for(5, 30)}
    ids6 = {s.subject_id for s in subjects_for(6, 30)}
    assert not ids5 & ids6
    assert {s.hand_scale for s in subjects_for(5, 30)}.isdisjoint({s.hand_scale for s in subjects_for(6, 30)})


@pytest.mark.slow
def test_write_dataset_files_manifest_and_info(tmp_path):
    info = write_dataset(tmp_path / "ds", seed=9, per_class=4, subjects=3, jobs=1)
    rows = read_manifest(tmp_path / "ds" / "manifest.csv")
    assert list(rows[0]) == ["file", "label", "subject", "seed", "split", "gesture"]
    assert len(rows) == 16 and Counter(r["label"] for r in rows) == {c: 4 for c in wk.EMOTIONS}
    assert {r["split"] for r in rows} <= {"train", "val", "test"}
    assert info["counts"]["stress"] == {"train": 3, "val": 1, "test": 0}
    on_disk = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert on_disk["seed"] == 9 and on_disk["generator_version"] and on_disk["sessions"] == 16
    row = rows[5]
    with SessionReader(tmp_path / "ds" / row["file"]) as r:
        first = next(r.iter_raw())
        assert first.topic == wk.TOPIC_LAYOUT
        assert r.layout().rows == 12
        labels = r.labels()
        assert len(labels) == 1 and labels[0].class_name == row["label"] and labels[0].gesture == row["gesture"]
        assert labels[0].end_time_ns - labels[0].start_time_ns == 5_000_000_000
        meta = r.metadata()
        assert meta[wk.METADATA_SESSION]["seed"] == row["seed"]
        assert meta[wk.METADATA_SESSION]["subject"] == row["subject"]
        assert meta[wk.METADATA_SESSION]["generator"].startswith("etouch-synth ")
        assert meta[wk.METADATA_LABEL_MAP] == wk.LABEL_MAP
        frames = r.read_frames()
    assert len(frames) == 1000
    # the file holds exactly what the simulator makes from the recorded seed and subject
    item = next(it for it in plan_dataset(seed=9, per_class=4, subjects=3) if it.file == row["file"])
    again, _ = SkinSimulator(seed=int(row["seed"]), subject=item.subject).generate(row["label"], 5.0)
    assert again.pressure_kpa.tobytes() == frames.pressure_kpa.tobytes()


@pytest.mark.slow
def test_workers_write_the_same_dataset(tmp_path):
    write_dataset(tmp_path / "a", seed=2, per_class=3, subjects=2, jobs=1)
    write_dataset(tmp_path / "b", seed=2, per_class=3, subjects=2, jobs=2)
    assert (tmp_path / "a" / "manifest.csv").read_text() == (tmp_path / "b" / "manifest.csv").read_text()
    for row in read_manifest(tmp_path / "a" / "manifest.csv"):
        with SessionReader(tmp_path / "a" / row["file"]) as ra, SessionReader(tmp_path / "b" / row["file"]) as rb:
            fa, fb = ra.read_frames(), rb.read_frames()
        assert np.array_equal(fa.pressure_kpa, fb.pressure_kpa) and np.array_equal(fa.electrostatic, fb.electrostatic)


# -- CLI -----------------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_dataset(tmp_path):
    res = runner.invoke(app, ["synth", "dataset", str(tmp_path / "d"), "--per-class", "2", "--seed", "4", "--subjects", "2"])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "d" / "sessions").glob("*.mcap"))) == 8
    assert "wrote 8 sessions" in res.output


def test_cli_dataset_other_layout(tmp_path):
    res = runner.invoke(app, ["synth", "dataset", str(tmp_path / "d"), "--per-class", "1", "--rows", "8", "--cols", "20",
                              "--temperature-channels", "4", "--electrostatic-channels", "0", "--rate-hz", "100",
                              "--duration-s", "2"])
    assert res.exit_code == 0, res.output
    row = read_manifest(tmp_path / "d" / "manifest.csv")[0]
    with SessionReader(tmp_path / "d" / row["file"]) as r:
        lay, frames = r.layout(), r.read_frames()
    assert (lay.rows, lay.cols, lay.temperature_count, lay.electrostatic_count) == (8, 20, 4, 0)
    assert frames.pressure_kpa.shape == (200, 8, 20)


def test_cli_session(tmp_path):
    out = tmp_path / "s.mcap"
    res = runner.invoke(app, ["synth", "session", str(out), "--script", "neutral:2,stress:3", "--seed", "5"])
    assert res.exit_code == 0, res.output
    with SessionReader(out) as r:
        labels = r.labels()
        frames = r.read_frames()
        meta = r.metadata()[wk.METADATA_SESSION]
    assert [lab.class_name for lab in labels] == ["neutral", "stress"]
    assert len(frames) == 1000 and meta["seed"] == "5" and meta["script"] == "neutral:2,stress:3"


def test_cli_session_bad_script_is_one_line(tmp_path):
    res = runner.invoke(app, ["synth", "session", str(tmp_path / "s.mcap"), "--script", "joy:5"])
    assert res.exit_code == 1
    assert "joy:5" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "s.mcap").exists()


@pytest.mark.slow
def test_cli_examples(tmp_path):
    res = runner.invoke(app, ["synth", "examples", str(tmp_path / "rec")])
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in (tmp_path / "rec").glob("*.mcap"))
    assert names == ["affection.mcap", "comfort.mcap", "mixed.mcap", "neutral.mcap", "stress.mcap"]
    assert sum(p.stat().st_size for p in (tmp_path / "rec").glob("*.mcap")) < 4_000_000
    with SessionReader(tmp_path / "rec" / "mixed.mcap") as r:
        assert [lab.class_name for lab in r.labels()] == ["neutral", "stress", "comfort", "affection"]


@pytest.mark.slow
def test_ctrl_c_stops_the_dataset_cleanly(tmp_path):
    """Ctrl-C in a terminal signals the whole process group: one line, exit 130, no traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "etouch_tools", "synth", "dataset", str(tmp_path / "d"), "--per-class", "300", "--jobs", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=interruptible,
    )
    deadline = time.monotonic() + 60
    # the folder is built under a temporary name beside d and renamed when whole
    while not list(tmp_path.glob("*/sessions/*.mcap")) and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not (tmp_path / "d" / "manifest.csv").exists()
    assert list(tmp_path.iterdir()) == []  # neither a half-made d nor its temporary folder is left
