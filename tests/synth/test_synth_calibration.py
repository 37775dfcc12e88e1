"""Calibration statistics: one function for synthetic and real touch, relative to each person."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.session.reader import SessionReader
from etouch_tools.synth import SkinSimulator, Subject
from etouch_tools.synth.calibration import (
    STATS, Trial, block_stats, calib_trials, capture_trials, relative_table, synthetic_trials, touch_stats,
)
from conftest import SHARED_DATA as SHARED
from etouch_tools.synth.dataset import write_scripted_session

REPO = Path(__file__).resolve().parents[2]
REAL_CALIB = SHARED / "real-calib"
REAL_DEV = SHARED / "real-dev" / "mdethmers"


def test_same_touch_same_numbers_from_a_session_file_and_a_real_format_capture(tmp_path: Path) -> None:
    sim = SkinSimulator(seed=5, subject=Subject.from_seed(5))
    in_memory, label = sim.generate("stress", 5.0)
    direct = block_stats(in_memory, full_scale=sim.full_scale_kpa)

    # the same touch as a session file (what synth writes) ...
    mcap = tmp_path / "stress.mcap"
    write_scripted_session(mcap, [("stress", 5.0)], seed=5, subject=Subject.from_seed(5))
    with SessionReader(mcap) as reader:
        from_file = block_stats(reader.read_frames(), full_scale=reader.layout().pressure_full_scale)

    # ... and as a real-format capture in a development-style dataset (npz + manifest + label map)
    (tmp_path / "dev" / "captures").mkdir(parents=True)
    np.savez(tmp_path / "dev" / "captures" / "one.npz", pressure=in_memory.pressure_kpa,
             time_s=in_memory.log_time_ns / 1e9)
    with open(tmp_path / "dev" / "manifest.csv", "w", newline="") as f:
        csv.writer(f).writerows([["file", "label", "subject"], ["captures/one.npz", "Punch", "p1"]])
    (tmp_path / "dev" / "label_map.json").write_text(json.dumps({"Punch": "stress"}))
    [trial] = capture_trials(tmp_path / "dev", full_scale=sim.full_scale_kpa)

    assert trial.label == label.class_name == "stress" and trial.subject == "p1"
    for name in STATS:
        assert from_file[name] == pytest.approx(direct[name], rel=1e-9, abs=1e-9), name
        assert trial.stats[name] == pytest.approx(direct[name], rel=1e-9, abs=1e-9), name
    assert direct["touches"] >= 1 and 0 < direct["contact_area"] <= 1 and direct["peak_pressure"] > 0


def test_stats_of_a_known_touch() -> None:
    # 10 Hz, 4x5 grid, full scale 100: a 2x2 patch pressed at 50 for 0.3 s, twice
    p = np.zeros((20, 4, 5))
    p[2:5, :2, :2] = 50.0
    p[10:13, :2, :2] = 50.0
    s = touch_stats(p, np.arange(20) / 10.0, full_scale=100.0)
    assert s["peak_pressure"] == 50.0 and s["mean_pressure"] == 50.0
    assert s["contact_area"] == pytest.approx(4 / 20)
    assert s["peak_load"] == 200.0
    assert s["touches"] == 2 and s["contact_s"] == pytest.approx(0.6) and s["mean_touch_s"] == pytest.approx(0.3)


def test_relative_to_each_person_removes_the_persons_scale() -> None:
    def trials(person: str, scale: float) -> list[Trial]:
        values = {"stress": 3.0, "neutral": 2.0, "comfort": 1.0, "affection": 2.0}
        return [Trial(person, c, {name: v * scale for name in STATS}) for c, v in values.items()]

    one = relative_table(trials("a", 1.0))
    both = relative_table(trials("a", 1.0) + trials("b", 40.0))
    assert one == both
    assert one["stress"]["peak_pressure"] == pytest.approx(1.5) and one["comfort"]["peak_pressure"] == pytest.approx(0.5)


@pytest.mark.shared_data("real-calib/icub_touch_features.csv")
@pytest.mark.slow
def test_real_calib_matches_its_readme() -> None:
    icub = relative_table(calib_trials(REAL_CALIB, "icub"))
    pepper = relative_table(calib_trials(REAL_CALIB, "pepper"))
    assert icub["stress"]["peak_pressure"] == pytest.approx(1.43, abs=0.06)
    assert icub["comfort"]["peak_pressure"] == pytest.approx(0.87, abs=0.03)
    assert pepper["stress"]["peak_pressure"] == pytest.approx(1.07, abs=0.03)
    assert pepper["comfort"]["peak_pressure"] == pytest.approx(0.87, abs=0.03)


@pytest.mark.slow
def test_the_calibrated_generator_looks_like_real_touch() -> None:
    """Generator 2.0's targets (docs/calibration.md): small class differences in peak pressure,
    a stress touch smaller, lighter in total load and shorter than a comfort touch."""
    syn = relative_table(synthetic_trials(seed=3, per_class=12, subjects=6))
    assert 1.0 <= syn["stress"]["peak_pressure"] <= 1.5  # real: 1.1-1.4x the person's median
    assert 0.7 <= syn["comfort"]["peak_pressure"] <= 0.95  # real: about 0.87x
    assert syn["stress"]["contact_area"] < 0.7 * syn["comfort"]["contact_area"]
    assert syn["stress"]["peak_load"] < 0.8 * syn["comfort"]["peak_load"]
    assert syn["stress"]["mean_touch_s"] < 0.5 * syn["comfort"]["mean_touch_s"]
    assert syn["stress"]["load_rate"] > syn["comfort"]["load_rate"]


@pytest.mark.shared_data("real-dev/mdethmers/manifest.csv")
def test_development_captures_say_what_the_issue_says() -> None:
    dev = list(capture_trials(REAL_DEV))
    stress = [t.stats for t in dev if t.label == "stress"]
    comfort = [t.stats for t in dev if t.label == "comfort"]
    ratio = np.median([s["peak_load"] for s in stress]) / np.median([s["peak_load"] for s in comfort])
    assert 0.25 < ratio < 0.45  # a punch: about 0.35x a stroke's load
    assert np.median([s["contact_area"] for s in stress]) < np.median([s["contact_area"] for s in comfort])
    assert all(s["peak_pressure"] > 200 for s in stress + comfort)  # the sensor saturates (255 raw)


@pytest.mark.slow
def test_compare_command_prints_sources_side_by_side() -> None:
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "synth_calibration.py"), "--compare",
                          "--per-class", "3", "--data", str(SHARED)], capture_output=True, text=True, check=True,
                         cwd=REPO).stdout
    assert "| class |" in out and "synthetic 2.0" in out and "peak_pressure" in out
    if (REAL_DEV / "manifest.csv").is_file():
        assert "real-dev" in out
