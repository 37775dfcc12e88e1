"""Imported datasets in training: `--split subject` never puts one subject on two sides."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.ingest import import_dataset
from etouch_tools.learn.dataset import assign_splits, load_dataset

STEP_NS = 125_000_000
SUB_STEPS = 25


def touch(class_id: int, rng: np.random.Generator, frames: int = 30) -> np.ndarray:
    """A crude 6x8 touch at 10 Hz whose intensity and rhythm depend on the class."""
    t = np.arange(frames) / 10.0
    envelope = [np.abs(np.sin(t * 9.0)), np.full(frames, 0.3), 0.5 + 0.5 * np.sin(t * 2.0), np.clip(t / 2, 0, 1)][class_id]
    spot = np.zeros((6, 8))
    spot[1 + class_id % 3: 4 + class_id % 3, 2:6] = 1.0
    amp = [200.0, 40.0, 80.0, 120.0][class_id]
    return (amp * envelope[:, None, None] * spot + rng.normal(0, 1, (frames, 6, 8)).clip(0)).astype(np.float32)


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    rng = np.random.default_rng(0)
    rows = []
    for subject in range(7):
        for class_id, name in enumerate(wk.EMOTIONS):
            for k in range(2):
                file = f"caps/p{subject}_{name}_{k}.npz"
                (src / "caps").mkdir(exist_ok=True)
                pressure = touch(class_id, rng)
                np.savez(src / file, pressure=pressure, time_s=np.arange(len(pressure)) / 10.0)
                rows.append({"file": file, "label": name, "subject": f"person{subject}"})
    with (src / "manifest.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["file", "label", "subject"])
        writer.writeheader()
        writer.writerows(rows)
    out = tmp_path_factory.mktemp("imported")
    report = import_dataset(src, out, options=None)
    assert report.problems == [] and report.imported == len(rows)
    return out


@pytest.fixture(scope="module")
def dataset(imported: Path):
    return load_dataset(imported, step_ns=STEP_NS, sub_steps=SUB_STEPS)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
@pytest.mark.slow
def test_subject_split_keeps_each_subject_on_one_side(dataset, seed: int) -> None:
    split = assign_splits(dataset, mode="subject", seed=seed)
    assigned = sorted(i for part in split.values() for i in part)
    assert assigned == list(range(len(dataset.items)))  # every session exactly once
    sides = {name: {dataset.items[i].subject for i in idx} for name, idx in split.items()}
    assert split["train"] and split["val"] and split["test"]
    assert not (sides["train"] & sides["val"]) and not (sides["train"] & sides["test"]) and not (sides["val"] & sides["test"])


@pytest.mark.slow
def test_train_split_subject_on_imported_sessions(imported: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["train", str(imported), "--out", str(tmp_path / "model"), "--split", "subject",
                                      "--epochs", "1", "--seed", "3"])
    assert result.exit_code == 0, result.output
    card = json.loads((tmp_path / "model" / "model.json").read_text())
    subjects = card["data"]["split_subjects"]
    train, val, test = (set(subjects[s]) for s in ("train", "val", "test"))
    assert train and val and test
    assert not (train & val) and not (train & test) and not (val & test)
    assert train | val | test == {f"person{i}" for i in range(7)}

    # evaluate reads the imported manifest too, and breaks results down by any of its columns.
    result = CliRunner().invoke(app, ["evaluate", str(imported), "--model", str(tmp_path / "model"), "--split", "all",
                                      "--by-column", "source_label", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert 0.0 <= report["balanced_accuracy"] <= 1.0
    groups = report["by_column"]["groups"]
    assert report["by_column"]["column"] == "source_label" and set(groups) == set(wk.EMOTIONS)
    assert sum(g["n"] for g in groups.values()) == report["n"] == 7 * 4 * 2
