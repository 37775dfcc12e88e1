"""The study harness: folds never share a group, every method sees the same folds, bad input is
one line; `train --preset paper` is the paper's network; Ctrl-C keeps the best model."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import SHARED_DATA
from etouch_tools.cli import app
from etouch_tools.snn import lif, load_model
from etouch_tools.learn.dataset import load_dataset
from etouch_tools.learn.metrics import bootstrap_interval
from etouch_tools.learn.recipes import RECIPES
from etouch_tools.learn.training import TrainConfig
from etouch_tools.study import group_folds, harness

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("study") / "data"
    write_dataset(out, seed=11, per_class=6, subjects=3, duration_s=2.0)
    return out


def rewrite_manifest(src: Path, dst: Path, change) -> Path:
    """A dataset in `dst` holding `src`'s sessions (hard links: a manifest may not name files outside
    its folder), each row passed through change(index, row)."""
    with (src / "manifest.csv").open() as f:
        rows = list(csv.DictReader(f))
    dst.mkdir(parents=True, exist_ok=True)
    for i, row in enumerate(rows):
        (dst / row["file"]).parent.mkdir(parents=True, exist_ok=True)
        if not (dst / row["file"]).exists():
            os.link(src / row["file"], dst / row["file"])
        change(i, row)
    with (dst / "manifest.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return dst


def test_folds_never_put_a_group_on_both_sides(data: Path) -> None:
    cfg = TrainConfig()
    ds = load_dataset(data, step_ns=cfg.step_ns, sub_steps=cfg.sub_steps)
    folds = group_folds(ds, "subject")
    assert len(folds) == 3
    seen = []
    for f in folds:
        test_groups = {ds.items[i].subject for i in f.test}
        fit_groups = {ds.items[i].subject for i in f.train + f.val}
        assert test_groups == {f.held_out} and f.held_out not in fit_groups
        assert not set(f.train) & set(f.val) and sorted(f.train + f.val + f.test) == list(range(len(ds.items)))
        seen += f.test
    assert sorted(seen) == list(range(len(ds.items)))  # every session scored exactly once


@pytest.mark.slow
def test_every_method_sees_the_same_folds(data: Path, tmp_path: Path, monkeypatch) -> None:
    calls: dict[str, list] = {}
    cfg = TrainConfig()
    files = [it.file for it in load_dataset(data, step_ns=cfg.step_ns, sub_steps=cfg.sub_steps).items]

    def spy(name, fn, ds_files):
        def wrapped(ds, fold, **kw):
            calls.setdefault(name, []).append(tuple(tuple(sorted(ds.items[i].file for i in part))
                                                    for part in (fold.train, fold.val, fold.test)))
            return fn(ds, fold, **kw)
        return wrapped

    for name, (fn, text) in list(harness.REFERENCES.items()):
        monkeypatch.setitem(harness.REFERENCES, name, (spy(name, fn, files), text))
    real_snn = harness._snn_fold
    monkeypatch.setattr(harness, "_snn_fold", lambda ds, fold, cfg, at_step: spy("snn", lambda d, f, **k: real_snn(d, f, cfg, at_step), files)(ds, fold))
    result = harness.run_study(data, column="subject", recipes=["paper"], seeds=[0], epochs=1)
    assert set(calls) == {"summary", "forest", "boost", "cnn", "snn"}
    assert all(v == calls["summary"] for v in calls.values())
    names = [m["name"] for m in result["methods"]]
    assert names == ["summary", "forest", "boost", "cnn", "SNN paper"]
    for m in result["methods"]:
        run = m["runs"][0]
        assert min(run["pred"]) >= 0 and len(run["pred"]) == result["sessions"]
        lo, hi = run["pooled"]["ci"]
        assert lo <= run["pooled"]["balanced_accuracy"] <= hi
        assert [f["held_out"] for f in run["folds"]] == [f["held_out"] for f in result["folds"]]


@pytest.mark.slow
def test_study_cli_writes_json_and_plot(data: Path, tmp_path: Path) -> None:
    out, png = tmp_path / "s.json", tmp_path / "s.png"
    result = runner.invoke(app, ["study", str(data), "--cv", "subject", "--recipe", "paper", "--refs", "summary",
                                 "--seeds", "0,1", "--epochs", "1", "--json", str(out), "--plot", str(png)])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    assert [m["name"] for m in r["methods"]] == ["summary", "SNN paper"] and r["seeds"] == [0, 1]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "pooled" in result.output and "SNN paper" in result.output


@pytest.mark.parametrize("case, words", [
    ("one value", "has one value"),
    ("class absent", "leaves no session of class 'stress'"),
    ("too few", "leaves only 1 session of class 'stress'"),
    ("no column", "no column 'site'"),
])
def test_bad_folds_are_one_line(data: Path, tmp_path: Path, case: str, words: str) -> None:
    stress_seen = []

    def change(i, row):
        row["site"] = "A"
        if case in ("class absent", "too few") and row["label"] == "stress":
            stress_seen.append(i)
            # every stress session but (for "too few") one on site B: holding B out leaves 0 or 1 in A
            row["site"] = "A" if case == "too few" and len(stress_seen) == 1 else "B"
        elif case != "one value" and i % 2:
            row["site"] = "B"
        if case == "no column":
            del row["site"]

    d = rewrite_manifest(data, tmp_path / "d", change)
    result = runner.invoke(app, ["study", str(d), "--cv", "site", "--refs", "summary", "--recipe", "paper", "--epochs", "1"])
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], result.output


def test_bootstrap_interval_is_seeded() -> None:
    rng = np.random.default_rng(0)
    y, p = rng.integers(0, 4, 80), rng.integers(0, 4, 80)
    assert bootstrap_interval(y, p, seed=3) == bootstrap_interval(y, p, seed=3)
    assert bootstrap_interval(y, y, seed=3) == (1.0, 1.0)


def test_paper_recipe_names_every_setting() -> None:
    from dataclasses import fields

    # When TrainConfig gains a setting (an encoding, a readout), the paper recipe must pin it.
    assert set(RECIPES["paper"]) == {f.name for f in fields(TrainConfig)}


def test_preset_paper_is_the_papers_network(data: Path, tmp_path: Path) -> None:
    import torch

    from etouch_tools.snn.encode import rate_encode
    from etouch_tools.snn.network import SpikingNet

    out = tmp_path / "paper"
    result = runner.invoke(app, ["train", str(data), "--out", str(out), "--preset", "paper", "--epochs", "1"])
    assert result.exit_code == 0, result.output
    model = load_model(out)
    card = model.card
    assert card["architecture"]["inputs"] == 192 and card["architecture"]["hidden"] == 128 and card["architecture"]["outputs"] == 4
    assert {k: v.shape for k, v in model.arrays.items()} == {"fc1.weight": (128, 192), "fc1.bias": (128,),
                                                             "fc2.weight": (4, 128), "fc2.bias": (4,)}
    assert card["lif_semantics"] == lif.SEMANTICS and card["encoder"]["kind"] == "rate"
    config = card["training"]["config"]
    assert config["split"] == "stratified" and config["lr"] == 1e-3
    assert config["noise_std"] == config["modality_dropout"] == config["pressure_gain_jitter"] == 0.0
    # LIF semantics: integrate h = beta*v + I, fire iff h > threshold, reset to zero in the same step.
    currents = [0.6, 0.6, 0.6, 0.6, 0.0, 1.5]
    expected, v = [], 0.0
    for i in currents:
        h = np.float32(lif.BETA) * np.float32(v) + np.float32(i)
        expected.append(float(h > lif.THRESHOLD))
        v = 0.0 if h > lif.THRESHOLD else h
    cur = torch.tensor(currents, dtype=torch.float32).reshape(-1, 1, 1)
    spikes = lif.lif_train(cur, beta=lif.BETA, threshold=lif.THRESHOLD, alpha=lif.SURROGATE_ALPHA)
    assert spikes[:, 0, 0].tolist() == expected and 1.0 in expected
    # Rate coding: each input fires with the probability of its value.
    x = np.full((2000, 3), [0.1, 0.5, 0.9], np.float32)
    rate = rate_encode(x, np.random.default_rng(0)).mean(axis=0)
    assert np.allclose(rate, [0.1, 0.5, 0.9], atol=0.03)
    counts, hidden = SpikingNet()(torch.zeros(40, 2, 192))
    assert counts.shape == (2, 4) and hidden.shape == (40, 2, 128)


@pytest.mark.slow
def test_named_subjects_and_plot(data: Path, tmp_path: Path) -> None:
    png = tmp_path / "curves.png"
    result = runner.invoke(app, ["train", str(data), "--out", str(tmp_path / "m"), "--epochs", "2", "--val-subjects", "d11-s01",
                                 "--test-subjects", "d11-s02", "--plot", str(png)])
    assert result.exit_code == 0, result.output
    assert "val" in result.output and "subjects: d11-s01" in result.output and "subjects: d11-s02" in result.output
    assert png.read_bytes()[:4] == b"\x89PNG"
    card = load_model(tmp_path / "m").card
    assert card["data"]["split_subjects"] == {"train": ["d11-s00"], "val": ["d11-s01"], "test": ["d11-s02"]}
    # holding out d11-s00 would leave d11-s01 to train on, who never touched with stress: refused
    held = runner.invoke(app, ["train", str(data), "--out", str(tmp_path / "h"), "--val-subjects", "d11-s00",
                               "--test-subjects", "d11-s02"])
    assert held.exit_code == 1 and "has no training session under --split subject" in held.output
    assert not (tmp_path / "h").exists()
    bad = runner.invoke(app, ["train", str(data), "--out", str(tmp_path / "n"), "--test-subjects", "nobody"])
    assert bad.exit_code == 1 and "no subject 'nobody'" in bad.output


def test_train_fits_the_window_to_short_sessions_unless_one_is_asked_for(data: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["train", str(data), "--out", str(tmp_path / "fit"), "--epochs", "1"])
    assert result.exit_code == 0, result.output
    assert "window: 20 x 100 ms = 2 s, fitted to the median training session (2 s)" in result.output  # 2-s sessions
    model = load_model(tmp_path / "fit")
    assert (model.step_ns, model.sub_steps, model.steps_per_window) == (100_000_000, 20, 20)
    assert model.card["training"]["window_fitted_to_median_s"] == 2.0
    kept = runner.invoke(app, ["train", str(data), "--out", str(tmp_path / "kept"), "--epochs", "1", "--step-ms", "125"])
    assert kept.exit_code == 0, kept.output
    assert "window: 40 x 125 ms = 5 s\n" in kept.output
    assert load_model(tmp_path / "kept").card["training"]["config"]["fit_window_steps"] == 0


@pytest.mark.slow
def test_ctrl_c_saves_the_best_model_so_far(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", "from etouch_tools.cli import main; main()", "train", str(data), "--out", str(out), "--epochs", "100000",
                             "--patience", "100000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for line in proc.stderr:  # one line per epoch when stderr is not a terminal
        if line.startswith("epoch 2/"):
            break
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted in epoch" in stderr and str(out) in stderr.replace("\n", "")
    model = load_model(out)
    assert model.card["training"]["interrupted_epoch"] >= 3 and model.card["training"]["best_epoch"] >= 1


def test_missing_extra_is_one_line(data: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "sklearn.ensemble", None)  # as if scikit-learn were not installed
    result = runner.invoke(app, ["study", str(data), "--refs", "forest", "--recipe", "paper", "--epochs", "1"])
    assert result.exit_code == 1
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "pip install 'etouch-tools[study]'" in lines[0], result.output
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    result = runner.invoke(app, ["study", str(data), "--refs", "summary", "--recipe", "none-such"])
    assert result.exit_code == 1 and "unknown recipe 'none-such'" in result.output


REAL_DEV = SHARED_DATA / "real-dev" / "mdethmers"


@pytest.mark.slow
@pytest.mark.shared_data("real-dev/mdethmers")
def test_study_on_the_development_set_with_dates_held_out(tmp_path: Path) -> None:
    """The command docs/study.md shows for the development set, with one epoch and one reference."""
    imported = tmp_path / "real-dev"
    result = runner.invoke(app, ["import", str(REAL_DEV), "-o", str(imported), "--pressure-full-scale", "255"])
    assert result.exit_code == 0, result.output
    out, png = tmp_path / "real-dev-study.json", tmp_path / "real-dev-study.png"
    result = runner.invoke(app, ["study", str(imported), "--cv", "subject", "--recipe", "default,paper", "--refs", "summary",
                                 "--seeds", "0", "--epochs", "1", "--json", str(out), "--plot", str(png)])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    assert [f["held_out"] for f in r["folds"]] == ["20250521", "20250527", "20250528", "20250603"]
    assert r["sessions"] == 285 and png.is_file()
    raw = tmp_path / "real-dev-raw"  # as `import` writes it by default: normalised per recording
    assert runner.invoke(app, ["import", str(REAL_DEV), "-o", str(raw)]).exit_code == 0
    result = runner.invoke(app, ["study", str(raw), "--cv", "subject", "--recipe", "default,shipped", "--refs", "summary",
                                 "--seeds", "0", "--epochs", "1"])
    assert result.exit_code == 0, result.output
    assert "SNN default" in result.output and "SNN shipped" in result.output


def test_the_window_fits_short_sessions_and_stays_for_long_ones() -> None:
    from etouch_tools.learn.training import fitted_window

    cfg = TrainConfig(seed=4)  # 40 x 125 ms, fitted in 20 steps
    fitted = fitted_window(cfg, [6, 8, 24])  # median 8 steps = 1.0 s
    assert (fitted.step_ms, fitted.sub_steps, fitted.steps_per_window, fitted.seed) == (50.0, 10, 20, 4)
    assert fitted_window(cfg, [40, 40, 39]) == cfg  # as long as the window: kept
    assert fitted_window(dataclasses.replace(cfg, fit_window_steps=0), [8]) == dataclasses.replace(cfg, fit_window_steps=0)
    assert fitted_window(dataclasses.replace(cfg, fit_window_steps=40), [8]).step_ms == 25.0


def test_recipes_name_only_training_settings() -> None:
    from etouch_tools.errors import InvalidDataError
    from etouch_tools.learn.recipes import recipe_config

    assert recipe_config("rate").encoder == "rate" and recipe_config("default").encoder == "rate+delta"
    with pytest.raises(InvalidDataError, match="no training setting"):
        recipe_config("default", no_such_setting=1)
    with pytest.raises(InvalidDataError, match="unknown recipe"):
        recipe_config("no-such-recipe")


def test_shipped_recipe_is_how_the_shipped_model_was_trained() -> None:
    from etouch_tools.learn.recipes import recipe_config

    config = load_model().card["training"]["config"]
    recipe = dataclasses.asdict(recipe_config("shipped"))
    assert {k: recipe[k] for k in config} == config  # every setting the card records
    assert set(RECIPES["shipped"]) <= set(config)
