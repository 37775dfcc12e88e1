"""`study --shots K --shots-mode prototype`: the prototype readout measured leave one person out."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import pytest

from conftest import two_people_dataset

from etouch_tools.study.fewshot import run_fewshot


@pytest.fixture(scope="module")
def people(tmp_path_factory) -> Path:
    return two_people_dataset(tmp_path_factory.mktemp("proto-shots") / "data")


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


@pytest.mark.shared_data("real-dev/shearsense-mar")
@pytest.mark.slow
def test_shearsense_prototype_shots_as_the_docs_show(tmp_path: Path) -> None:
    """docs/adapt.md's prototype commands on two people of shearsense-mar who have two touches of
    every class they performed (one epoch, one draw): K = 1 scores them, K = 2 excludes both."""
    import json

    from typer.testing import CliRunner

    from conftest import shared_data_path
    from etouch_tools.cli import app

    runner = CliRunner()
    imported = tmp_path / "ss-mar"
    result = runner.invoke(app, ["import", str(shared_data_path("real-dev", "shearsense-mar")), "-o", str(imported)])
    assert result.exit_code == 0, result.output
    with (imported / "manifest.csv").open() as f:
        rows = list(csv.DictReader(f))
    two = [r for r in rows if r["subject"] in ("P6", "P7")]
    with (imported / "manifest.csv").open("w", newline="") as f:  # our own copy: two folds keep the test short
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(two)
    out = tmp_path / "fewshot-mar-proto.json"
    result = runner.invoke(app, ["study", str(imported), "--shots", "0,1,2", "--draws", "1", "--recipe", "global",
                                 "--shots-mode", "prototype", "--epochs", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    k0, k1, k2 = r["shots"]
    assert r["mode"] == "prototype" and r["recipe"] == "global"
    per_class = defaultdict(int)
    for row in two:
        per_class[row["subject"], row["label"]] += 1
    n_classes = {s: sum(1 for (who, _), n in per_class.items() if who == s) for s in ("P6", "P7")}
    assert k1["people"] == ["P6", "P7"] and k1["runs"][0]["pooled"]["n"] == len(two) - sum(n_classes.values())
    assert k2["people"] == [] and len(k2["excluded"]) == 2 and not k2["runs"]
