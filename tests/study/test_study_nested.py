"""`study --nested`: the choice inside each outer fold is made on its training groups alone, the
refit is the chosen candidate's own run, the procedure is deterministic, and a dataset with too
few groups is refused in one line."""

from __future__ import annotations

import csv
import json
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.learn.dataset import load_dataset
from etouch_tools.learn.training import TrainConfig
from etouch_tools.study import group_folds, harness, nested

runner = CliRunner()


def balanced(root: Path, groups: int) -> Path:
    """Each class's sessions dealt over `groups` people in turn, so every inner fold can be fitted."""
    with (root / "manifest.csv").open() as f:
        rows = list(csv.DictReader(f))
    seen: Counter = Counter()
    for row in rows:
        row["subject"] = f"p{seen[row['label']] % groups}"
        seen[row["label"]] += 1
    with (root / "manifest.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("nested") / "data"
    write_dataset(out, seed=5, per_class=8, subjects=4, duration_s=2.0)
    return balanced(out, 4)


def test_inner_folds_split_only_the_outer_training_part(data: Path) -> None:
    cfg = TrainConfig()
    ds = load_dataset(data, step_ns=cfg.step_ns, sub_steps=cfg.sub_steps)
    outer = group_folds(ds, "subject")
    for k, expect in ((0, 3), (2, 2)):
        for fold, inner in zip(outer, nested.inner_folds(ds, "subject", outer, k=k), strict=True):
            assert len(inner) == expect
            covered = []
            for f in inner:
                parts = set(f.train) | set(f.val) | set(f.test)
                assert parts <= set(fold.fit) and not parts & set(fold.test)
                assert fold.held_out not in f.held_out.split("+")
                covered += f.test
            assert sorted(covered) == fold.fit  # each training session is scored once by the inner folds


@pytest.mark.slow
def test_nested_choice_never_sees_the_held_out_group(data: Path, tmp_path: Path, monkeypatch) -> None:
    fitted: list[tuple[str, set[int], set[int]]] = []  # every fit: (who, sessions it learnt from, sessions it predicted)
    real_snn = harness._snn_fold

    def snn_spy(ds, fold, cfg, at_step):
        fitted.append(("snn", set(fold.train) | set(fold.val), set(fold.test)))
        return real_snn(ds, fold, cfg, at_step)

    monkeypatch.setattr(harness, "_snn_fold", snn_spy)
    for name in ("forest", "boost"):
        fn, text = harness.REFERENCES[name]

        def ref_spy(ds, fold, fn=fn, name=name, **kw):
            fitted.append((name, set(fold.fit), set(fold.test)))
            return fn(ds, fold, **kw)
        monkeypatch.setitem(harness.REFERENCES, name, (ref_spy, text))
    out = tmp_path / "nested.json"
    result = runner.invoke(app, ["study", str(data), "--cv", "subject", "--recipe", "paper,rate", "--refs", "summary,forest,boost",
                                 "--epochs", "1", "--nested", "--inner-folds", "2", "--json", str(out)])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    outer = r["folds"]
    # the JSON's inner folds lie inside their outer fold's training part
    for fold, record in zip(outer, r["nested"]["folds"], strict=True):
        assert record["held_out"] == fold["held_out"] and len(record["inner"]) == 2
        for f in record["inner"]:
            assert not set(f["train"] + f["val"] + f["test"]) & set(fold["test"])
    # every fit is an outer fold's, or learnt and predicted inside one outer fold's training part
    outer_parts = [(set(f["train"]) | set(f["val"]), set(f["test"])) for f in outer]
    for who, learnt, predicted in fitted:
        if (learnt, predicted) not in outer_parts:
            assert any(learnt | predicted <= a and not (learnt | predicted) & b for a, b in outer_parts), who
    assert sum(1 for who, *_ in fitted if who == "snn") == 2 * len(outer) * (1 + 2)  # each refit reused, never repeated
    methods = {m["name"]: m for m in r["methods"]}
    assert [m["name"] for m in r["methods"] if m["kind"] == "nested"] == ["forest nested", "boost nested", "SNN nested"]
    snn = methods["SNN nested"]
    assert snn["candidates"] == ["SNN paper", "SNN rate"] and snn["best_fixed"] in snn["candidates"]
    run = snn["runs"][0]
    pred = np.array(run["pred"])
    for fold, choice in zip(outer, run["chosen"], strict=True):
        assert choice["held_out"] == fold["held_out"] and choice["chosen"] in snn["candidates"]
        assert set(choice["inner_balanced_accuracy"]) == set(snn["candidates"])
        own = np.array(methods[choice["chosen"]]["runs"][0]["pred"])
        assert np.array_equal(pred[fold["test"]], own[fold["test"]])  # the refit is the chosen recipe's run
    assert "nested: chosen on the training groups" in result.output and "beside the best fixed row" in result.output


@pytest.mark.slow
def test_nested_is_deterministic(data: Path) -> None:
    def once() -> list:
        r = harness.run_study(data, column="subject", recipes=[], refs=["forest"], seeds=[0, 1], nested=True)
        return [(m["name"], [(run["pred"], run.get("chosen")) for run in m["runs"]]) for m in r["methods"]]
    assert once() == once()


@pytest.mark.parametrize("groups, extra, words", [
    (2, [], "--nested needs at least 3 values of column 'subject'"),
    (4, ["--inner-folds", "4"], "--inner-folds 4: holding out 'p0' leaves 3 groups"),
    (4, ["--inner-folds", "1"], "--inner-folds 1: one fold has nothing to fit on"),
])
def test_too_few_groups_for_inner_folds_is_one_line(data: Path, tmp_path: Path, groups: int, extra: list, words: str) -> None:
    d = tmp_path / "d"
    for path in data.rglob("*"):  # hard links: a manifest may not name files outside its folder
        if path.is_file():
            (d / path.relative_to(data)).parent.mkdir(parents=True, exist_ok=True)
            if path.name == "manifest.csv":
                (d / path.relative_to(data)).write_text(path.read_text())
            else:
                os.link(path, d / path.relative_to(data))
    balanced(d, groups)
    result = runner.invoke(app, ["study", str(d), "--cv", "subject", "--recipe", "paper", "--refs", "forest", "--epochs", "1",
                                 "--nested", *extra])
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], result.output
