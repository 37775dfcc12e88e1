"""train --label-smoothing / --weight-decay: off is the plain recipe, on changes the weights and the card says so."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.snn import load_model

runner = CliRunner()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("reg") / "data"
    write_dataset(out, seed=5, per_class=6, subjects=4)
    return out


def _train(dataset: Path, out: Path, *extra: str) -> Path:
    result = runner.invoke(app, ["train", str(dataset), "--out", str(out), "--epochs", "1", "--seed", "3", *extra])
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_regularisers_change_the_weights_and_are_recorded(dataset: Path, tmp_path: Path) -> None:
    plain = load_model(_train(dataset, tmp_path / "plain"))
    zero = load_model(_train(dataset, tmp_path / "zero", "--label-smoothing", "0", "--weight-decay", "0"))
    assert zero.weights_sha256 == plain.weights_sha256  # off is bit for bit the recipe without them
    smooth = _train(dataset, tmp_path / "smooth", "--label-smoothing", "0.1")
    decay = _train(dataset, tmp_path / "decay", "--weight-decay", "0.05")
    assert load_model(smooth).weights_sha256 != plain.weights_sha256
    assert load_model(decay).weights_sha256 != plain.weights_sha256
    card = json.loads((decay / "model.json").read_text())["training"]
    assert card["optimizer"] == "AdamW" and card["config"]["weight_decay"] == 0.05
    assert json.loads((smooth / "model.json").read_text())["training"]["config"]["label_smoothing"] == 0.1


def test_out_of_range_smoothing_is_refused(dataset: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["train", str(dataset), "--out", str(tmp_path / "m"), "--label-smoothing", "0.9"])
    assert result.exit_code == 2 and not (tmp_path / "m" / "model.json").exists()
