"""`study --shots`: few-shot adaptation measured leave one person out (study/fewshot.py)."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import two_people_dataset

from etouch_tools.cli import app
from etouch_tools.study import run_study
from etouch_tools.study.fewshot import run_fewshot

runner = CliRunner()


@pytest.fixture(scope="module")
def people(tmp_path_factory) -> Path:
    return two_people_dataset(tmp_path_factory.mktemp("shots") / "data")


@pytest.fixture(scope="module")
def result(people: Path) -> dict:
    return run_fewshot(people, shots=[0, 1, 3], draws=2, epochs=1, adapt_epochs=2)


@pytest.mark.slow
def test_scored_touches_never_include_the_shots(result: dict) -> None:
    files, groups = result["files"], {i: f["held_out"] for f in result["folds"] for i in f["test"]}
    row = next(r for r in result["shots"] if r["shots"] == 1)
    assert row["people"] == ["p0", "p1"] and len(row["runs"]) == 2
    for run in row["runs"]:
        scored = {files[int(i)] for i in run["pred"]}
        shots = set(run["shot_files"])
        assert len(shots) == 2 * 4  # one per class and person
        assert not scored & shots
        assert scored | shots == set(files)  # every other touch of the two people is scored
        assert run["pooled"]["n"] == len(files) - 8
    assert {groups[int(i)] for i in row["runs"][0]["pred"]} == {"p0", "p1"}
    assert row["runs"][0]["shot_files"] != row["runs"][1]["shot_files"]  # each draw its own shots


def test_a_k_no_person_can_give_is_excluded_and_said(result: dict, capsys) -> None:
    from etouch_tools.cli._fewshot import print_shots

    row = next(r for r in result["shots"] if r["shots"] == 3)
    assert row["runs"] == [] and row["median_balanced_accuracy"] is None
    assert len(row["excluded"]) == 2 and all("3 or fewer touches" in e for e in row["excluded"])
    print_shots(result)
    assert "K=3: 2 excluded (a class with 3 or fewer touches): p0, p1" in " ".join(capsys.readouterr().out.split())


def test_k0_is_the_base_models_predictions(people: Path, result: dict) -> None:
    study = run_study(people, recipes=["default"], refs=[], epochs=1)
    base = study["methods"][0]["runs"][0]["pred"]
    k0 = result["shots"][0]
    assert k0["shots"] == 0 and k0["people"] == ["p0", "p1"]
    assert [k0["runs"][0]["pred"][str(i)] for i in range(len(base))] == base
    row = next(r for r in result["shots"] if r["shots"] == 1)
    for run in row["runs"]:  # the paired score is the base model's on exactly the touches scored
        idx = [int(i) for i in run["pred"]]
        assert run["base_same_touches"]["n"] == len(idx)
        assert run["base_same_touches"]["confusion"] != [[0] * 4] * 4


@pytest.mark.slow
def test_cli_prints_the_table_and_writes_json(people: Path, tmp_path: Path) -> None:
    out = tmp_path / "shots.json"
    ok = runner.invoke(app, ["study", str(people), "--shots", "0,1", "--draws", "1", "--recipe", "default", "--epochs", "1",
                             "--json", str(out)])
    assert ok.exit_code == 0, ok.output
    assert "few-shot" in ok.output and "base*" in ok.output
    assert "K=1: 1 excluded" not in ok.output  # both people have 3 touches per class
    assert [r["shots"] for r in json.loads(out.read_text())["shots"]] == [0, 1]
    two = runner.invoke(app, ["study", str(people), "--shots", "1", "--recipe", "default,paper"])
    assert two.exit_code == 2 and "one recipe" in two.output


@pytest.mark.shared_data("real-dev/shearsense-aug", "real-dev/shearsense-mar")
@pytest.mark.slow
def test_shearsense_shots_as_the_docs_show(tmp_path: Path) -> None:
    """docs/adapt.md's commands on two people of shearsense-aug (one epoch, one draw); and the
    docs' claim that shearsense-mar has at most two touches of a class per person but P2's."""
    from conftest import shared_data_path

    imported = tmp_path / "ss-aug"
    result = runner.invoke(app, ["import", str(shared_data_path("real-dev", "shearsense-aug")), "-o", str(imported)])
    assert result.exit_code == 0, result.output
    with (imported / "manifest.csv").open() as f:
        rows = list(csv.DictReader(f))
    two = [r for r in rows if r["subject"] in ("P1", "P2")]
    with (imported / "manifest.csv").open("w", newline="") as f:  # our own copy: two folds keep the test short
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(two)
    out = tmp_path / "fewshot-aug.json"
    result = runner.invoke(app, ["study", str(imported), "--shots", "0,1", "--draws", "1", "--recipe", "default",
                                 "--shots-mode", "readout+norm", "--epochs", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    k1 = r["shots"][1]
    assert r["mode"] == "readout+norm"
    assert k1["people"] == ["P1", "P2"] and k1["runs"][0]["pooled"]["n"] == len(two) - 2 * 9
    with (shared_data_path("real-dev", "shearsense-mar") / "manifest.csv").open() as f:
        per: dict[tuple[str, str], int] = defaultdict(int)
        for r in csv.DictReader(f):
            per[r["subject"], r["label"]] += 1
    assert max(n for (subject, label), n in per.items() if subject != "P2" and label != "no") == 2


def test_mode_norm_is_refused_before_any_training(people: Path) -> None:
    """`norm` reads no labels, so it has no shots to measure: one line up front, not a failure
    inside adapt after the first fold's base model was trained."""
    result = runner.invoke(app, ["study", str(people), "--cv", "subject", "--shots", "0,1", "--shots-mode", "norm",
                                 "--recipe", "default", "--seeds", "0", "--epochs", "1"])
    assert result.exit_code != 0
    assert "mode norm uses no shots" in result.output and "person-norm" in result.output
    assert "held out" not in result.output  # nothing was trained
