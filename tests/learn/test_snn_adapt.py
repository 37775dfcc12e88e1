"""Few-shot adaptation (`learn.adapt`, `etouch-tools adapt`): K touches per class of one person."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.errors import InvalidDataError
from etouch_tools.snn import load_model
from etouch_tools.learn.adapt import adapt
from etouch_tools.learn.dataset import load_dataset
from etouch_tools.snn.features import Normalisation
from etouch_tools.snn.model import WEIGHTS_FILE, sha256_file
from etouch_tools.learn.training import TrainConfig, train

runner = CliRunner()
SUBJECT = "d11-s00"


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("adapt") / "data"
    write_dataset(out, seed=11, per_class=6, subjects=3, duration_s=2.0)
    return out


@pytest.fixture(scope="module")
def base(data: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("adapt-base") / "base"
    train(data, TrainConfig(epochs=1), out_dir=out)
    return out


def rows_of(data: Path, subject: str) -> list[dict[str, str]]:
    with (data / "manifest.csv").open() as f:
        return [r for r in csv.DictReader(f) if r["subject"] == subject]


@pytest.mark.slow
def test_deterministic_hidden_layer_frozen_readout_tuned(base: Path, data: Path, tmp_path: Path) -> None:
    a, _ = adapt(base, data, shots_per_class=2, seed=3, subject=SUBJECT, out_dir=tmp_path / "a", epochs=3)
    b, _ = adapt(base, data, shots_per_class=2, seed=3, subject=SUBJECT, out_dir=tmp_path / "b", epochs=3)
    old = load_model(base)
    assert a.weights_sha256 == b.weights_sha256
    for name in ("fc1.weight", "fc1.bias"):
        assert np.array_equal(a.arrays[name], old.arrays[name])
    assert not np.array_equal(a.arrays["fc2.weight"], old.arrays["fc2.weight"])
    assert a.card["training"]["init_mode"].startswith("readout")


def test_card_records_base_shots_files_seed_mode(base: Path, data: Path, tmp_path: Path) -> None:
    new, report = adapt(base, data, shots_per_class=2, seed=5, subject=SUBJECT, out_dir=tmp_path / "m", epochs=1)
    card = load_model(tmp_path / "m").card["adaptation"]
    assert card["base_model"] == load_model(base).model_id
    assert (card["shots_per_class"], card["seed"], card["mode"], card["subject"]) == (2, 5, "readout", SUBJECT)
    mine = {r["file"]: r["label"] for r in rows_of(data, SUBJECT)}
    assert sorted(card["files"]) == sorted(new.class_names)
    for label, files in card["files"].items():
        assert len(files) == 2 and all(mine[f] == label for f in files)
    assert sorted(report["files"]) == sorted(f for fs in card["files"].values() for f in fs)
    assert new.card["data"]["sessions"] == 8  # the shots, nothing else
    other, _ = adapt(base, data, shots_per_class=2, seed=6, subject=SUBJECT, out_dir=tmp_path / "m6", epochs=1)
    assert other.card["adaptation"]["files"] != card["files"]  # the seed draws the shots


def test_normalisation_kept_or_refitted_on_the_persons_touches(base: Path, data: Path, tmp_path: Path) -> None:
    old = load_model(base)
    kept, _ = adapt(base, data, shots_per_class=1, seed=0, subject=SUBJECT, out_dir=tmp_path / "r", epochs=1)
    assert kept.normalisation == old.normalisation
    refit, _ = adapt(base, data, shots_per_class=1, seed=0, subject=SUBJECT, mode="readout+norm", out_dir=tmp_path / "n",
                     epochs=1)
    ds = load_dataset(data, step_ns=old.step_ns, sub_steps=old.sub_steps)
    mine = [it.raw for it in ds.items if it.subject == SUBJECT]
    expected = Normalisation.fit(mine, present_floor=old.normalisation.present_floor)
    got = refit.normalisation
    assert got.pressure_scale_kpa == pytest.approx(expected.pressure_scale_kpa)
    assert got.temperature_hi_c == pytest.approx(expected.temperature_hi_c)
    assert got.pressure_typical_peak_kpa == old.normalisation.pressure_typical_peak_kpa
    assert got != old.normalisation
    assert np.array_equal(refit.arrays["fc1.weight"], old.arrays["fc1.weight"])  # frozen in this mode too
    assert sorted(refit.card["adaptation"]["normalisation_files"]) == sorted(r["file"] for r in rows_of(data, SUBJECT))


def test_too_many_shots_unknown_subject_and_mode_are_refused(base: Path, data: Path, tmp_path: Path) -> None:
    with pytest.raises(InvalidDataError, match="needs at least 9 per class"):
        adapt(base, data, shots_per_class=9, seed=0, subject=SUBJECT, out_dir=tmp_path / "x")
    with pytest.raises(InvalidDataError, match="no subject 'nobody'"):
        adapt(base, data, shots_per_class=1, seed=0, subject="nobody", out_dir=tmp_path / "x")
    with pytest.raises(InvalidDataError, match="unknown adaptation mode"):
        adapt(base, data, shots_per_class=1, seed=0, mode="all", out_dir=tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_cli_writes_refuses_an_existing_model_and_overwrites_on_request(base: Path, data: Path, tmp_path: Path) -> None:
    out = tmp_path / "new"
    args = ["adapt", str(base), str(data), "--shots", "1", "-o", str(out), "--subject", SUBJECT, "--epochs", "1"]
    ok = runner.invoke(app, args)
    assert ok.exit_code == 0, ok.output
    assert "wrote" in ok.output and load_model(out).card["adaptation"]["shots_per_class"] == 1
    before = sha256_file(out / WEIGHTS_FILE)
    again = runner.invoke(app, [*args, "--seed", "1"])
    assert again.exit_code == 1 and "--overwrite" in again.output and "Traceback" not in again.output
    assert sha256_file(out / WEIGHTS_FILE) == before
    forced = runner.invoke(app, [*args, "--seed", "1", "--mode", "readout+norm", "--overwrite"])
    assert forced.exit_code == 0, forced.output
    assert load_model(out).card["adaptation"]["mode"] == "readout+norm"


def test_cli_refuses_more_shots_than_a_class_has_in_one_line(base: Path, data: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["adapt", str(base), str(data), "--shots", "50", "-o", str(tmp_path / "m"),
                                 "--subject", SUBJECT])
    assert result.exit_code == 1
    assert "--shots 50 needs at least 50 per class" in result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "m").exists()
