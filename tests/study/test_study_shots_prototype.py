"""`study --shots K --shots-mode prototype`: the prototype readout measured leave one person out."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import pytest

from etouch_tools.study.fewshot import run_fewshot


@pytest.fixture(scope="module")
def people(tmp_path_factory) -> Path:
    """Two people with 3 sessions of each class (the generator's subjects, regrouped by turn)."""
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("proto-shots") / "data"
    write_dataset(out, seed=11, per_class=6, subjects=3, duration_s=2.0)
    with (out / "manifest.csv").open() as f:
        rows = list(csv.DictReader(f))
    turn: dict[str, int] = defaultdict(int)
    for row in rows:
        row["subject"] = f"p{turn[row['label']] % 2}"
        turn[row["label"]] += 1
    with (out / "manifest.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return out


def test_prototype_shots_score_the_rest_never_the_shots(people: Path) -> None:
    r = run_fewshot(people, shots=[0, 2], draws=2, epochs=1, mode="prototype")
    assert r["mode"] == "prototype"
    files = r["files"]
    k0, k2 = r["shots"]
    assert k0["shots"] == 0 and k2["people"] == ["p0", "p1"] and len(k2["runs"]) == 2
    for run in k2["runs"]:
        scored, shots = {files[int(i)] for i in run["pred"]}, set(run["shot_files"])
        assert len(shots) == 2 * 2 * 4 and not scored & shots and scored | shots == set(files)
        assert run["pooled"]["n"] == len(files) - 16
    assert k2["runs"][0]["shot_files"] != k2["runs"][1]["shot_files"]
