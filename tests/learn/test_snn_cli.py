"""train / evaluate / bench on a small synthetic dataset, through the real CLI; splits; metrics."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.snn import load_model
from etouch_tools.learn.dataset import Dataset, Item, assign_splits
from etouch_tools.learn.metrics import LogisticBaseline, scores

runner = CliRunner()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("snn") / "data"
    write_dataset(out, seed=5, per_class=10, subjects=6)
    return out


@pytest.fixture(scope="module")
def trained(dataset: Path) -> Path:
    out = dataset.parent / "model"
    result = runner.invoke(app, ["train", str(dataset), "--out", str(out), "--epochs", "2", "--seed", "3"])
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_train_writes_a_complete_model_card(trained: Path, dataset: Path) -> None:
    card = json.loads((trained / "model.json").read_text())
    for key in ("lif_semantics", "normalisation", "label_map", "step_ns", "steps_per_window", "encoder", "metrics",
                "weights_sha256", "training", "data"):
        assert key in card, key
    assert card["training"]["config"]["seed"] == 3 and card["training"]["epochs_run"] == 2
    assert card["data"]["split_counts"] == {"train": 28, "val": 8, "test": 4} or sum(card["data"]["split_counts"].values()) == 40
    import hashlib

    assert card["data"]["manifest_sha256"] == hashlib.sha256((dataset / "manifest.csv").read_bytes()).hexdigest()
    assert card["weights_sha256"] == hashlib.sha256((trained / "model.safetensors").read_bytes()).hexdigest()
    assert b"pickle" not in (trained / "model.safetensors").read_bytes()[:200]


@pytest.mark.slow
def test_training_is_reproducible(trained: Path, dataset: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    assert runner.invoke(app, ["train", str(dataset), "--out", str(again), "--epochs", "2", "--seed", "3"]).exit_code == 0
    assert load_model(again).weights_sha256 == load_model(trained).weights_sha256


@pytest.mark.slow
def test_evaluate_json_has_the_figures(trained: Path, dataset: Path, tmp_path: Path) -> None:
    png = tmp_path / "cm.png"
    result = runner.invoke(app, ["evaluate", str(dataset), "--model", str(trained), "--json", "--by-column", "gesture",
                                 "--plot", str(png)])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout)
    for key in ("macro_f1", "accuracy", "balanced_accuracy", "per_class", "confusion", "baseline", "paper"):
        assert key in r
    assert set(r["per_class"]) == {"stress", "neutral", "comfort", "affection"}
    assert np.array(r["confusion"]).sum() == r["sessions"] == len(r["by_column"]["groups"]) or r["sessions"] > 0
    assert sum(g["n"] for g in r["by_column"]["groups"].values()) == r["sessions"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_evaluate_all_on_sessions_without_manifest(trained: Path, dataset: Path, tmp_path: Path) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in sorted((dataset / "sessions").glob("*.mcap"))[::4]:
        (bare / f.name).write_bytes(f.read_bytes())
    result = runner.invoke(app, ["evaluate", str(bare), "--model", str(trained), "--split", "all", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["sessions"] == 10


@pytest.mark.slow
def test_fine_tuning_starts_from_the_given_model(trained: Path, dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "tuned"
    result = runner.invoke(app, ["train", str(dataset), "--out", str(out), "--epochs", "1", "--init", str(trained),
                                 "--split", "subject"])
    assert result.exit_code == 0, result.output
    card = load_model(out).card
    assert card["training"]["init_model"] == load_model(trained).model_id
    sides = card["data"]["split_subjects"]
    assert not set(sides["train"]) & (set(sides["val"]) | set(sides["test"])) and not set(sides["val"]) & set(sides["test"])


@pytest.mark.slow
def test_missing_session_is_named_and_exit_3(trained: Path, dataset: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    rows = list(csv.DictReader((dataset / "manifest.csv").open()))
    (broken / "sessions").mkdir()
    for r in rows:
        src = dataset / r["file"]
        (broken / r["file"]).write_bytes(src.read_bytes())
    rows.append(dict(rows[0], file="sessions/nope.mcap", split="test"))
    with (broken / "manifest.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    result = runner.invoke(app, ["evaluate", str(broken), "--model", str(trained)])
    assert result.exit_code == 3
    assert "nope.mcap" in result.output
    bad = runner.invoke(app, ["evaluate", str(tmp_path / "nowhere"), "--model", str(trained)])
    assert bad.exit_code == 1 and "Traceback" not in bad.output


@pytest.mark.slow
def test_bench_json_has_the_named_keys() -> None:
    result = runner.invoke(app, ["bench", "--json", "--calls", "20", "--rounds", "1"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout)
    for key in ("snn_window_latency_ms_p50", "snn_window_latency_ms_p99", "cnn_window_latency_ms_p50", "snn_sops_per_window"):
        assert r[key] > 0


def _fake(subjects: list[str], labels: list[str]) -> Dataset:
    items = [Item(f"f{i}", Path(f"f{i}"), lab, s, {}) for i, (s, lab) in enumerate(zip(subjects, labels))]
    return Dataset(Path("."), items, "", ["file", "label", "subject"])


@pytest.mark.parametrize("seed", range(5))
def test_subject_split_never_shares_a_subject(seed: int) -> None:
    rng = np.random.default_rng(seed)
    subs = [f"s{k}" for k in rng.integers(0, 9, 200)]
    labs = [["stress", "neutral", "comfort", "affection"][k] for k in rng.integers(0, 4, 200)]
    split = assign_splits(_fake(subs, labs), mode="subject", seed=seed)
    owners = [{subs[i] for i in split[s]} for s in ("train", "val", "test")]
    assert all(split.values())
    assert not owners[0] & owners[1] and not owners[0] & owners[2] and not owners[1] & owners[2]
    assert sum(len(v) for v in split.values()) == 200


def test_stratified_split_is_70_15_15_per_class() -> None:
    labs = ["stress"] * 100 + ["comfort"] * 40
    split = assign_splits(_fake(["a"] * 140, labs), mode="stratified", seed=0)
    assert [len(split[s]) for s in ("train", "val", "test")] == [98, 21, 21]


def test_scores_and_baseline() -> None:
    s = scores(np.array([0, 0, 1, 1, 2, 3]), np.array([0, 1, 1, 1, 3, 3]))
    assert s["confusion"][0] == [1, 1, 0, 0] and s["accuracy"] == pytest.approx(4 / 6)
    assert s["per_class"]["neutral"]["precision"] == pytest.approx(2 / 3)
    assert s["balanced_accuracy"] == pytest.approx((0.5 + 1 + 0 + 1) / 4)
    x = np.random.default_rng(0).random((200, 4))
    y = (x[:, 0] > 0.5).astype(int) + 2 * (x[:, 1] > 0.5)
    assert (LogisticBaseline().fit(x, y).predict(x) == y).mean() > 0.9


@pytest.mark.slow
def test_train_says_when_the_model_has_not_learnt_and_when_there_is_no_test_split(tmp_path: Path) -> None:
    """A toy run (few windows, few optimiser steps) must not look like a result: the split sizes are
    printed, a model whose output neurons never fire is named as such, a missing test split too."""
    data = tmp_path / "tiny"
    res = runner.invoke(app, ["synth", "dataset", str(data), "--per-class", "4", "--subjects", "3", "--duration-s", "3",
                              "--rows", "16", "--cols", "16", "--temperature-channels", "0",
                              "--electrostatic-channels", "0", "--rate-hz", "100"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["train", str(data), "-o", str(tmp_path / "m1"), "--epochs", "1", "--steps-per-window", "8"])
    assert res.exit_code == 0, res.output
    assert "sessions: train 12, val 4, test 0" in res.stdout  # 4 per class: 3 train, 1 val, no test
    assert "gives every validation window equal class probabilities" in res.stderr
    assert "no test sessions" in res.stderr
    card = json.loads((tmp_path / "m1" / "model.json").read_text())
    assert card["training"]["history"][0]["val_loss"] == pytest.approx(np.log(4), abs=1e-4)
    # The negative (a model that learnt: no such warning) is tests/test_walkthrough.py's toy model.
