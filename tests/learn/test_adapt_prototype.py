"""Few-shot adaptation without training (`adapt --mode prototype`, `learn.prototypes`)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.learn import prototypes as P
from etouch_tools.learn.adapt import adapt
from etouch_tools.learn.training import TrainConfig, train
from etouch_tools.snn import load_model
from etouch_tools.snn.model import save_model

runner = CliRunner()
SUBJECT = "d11-s00"
STEPS = 10


def toy(k: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three classes, each firing its own block of hidden neurons (plus noise); one window a shot."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(3), k)
    hidden = rng.poisson(1.0, (len(labels), 128)).astype(float)
    for i, c in enumerate(labels):
        hidden[i, 40 * c:40 * c + 40] += 8.0
    return hidden, np.arange(len(labels)), labels


def currents(w: np.ndarray, b: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    return hidden @ w.T + STEPS * b


def test_mix_zero_is_the_base_readout_and_one_the_prototypes() -> None:
    hidden, session, labels = toy(3)
    rng = np.random.default_rng(1)
    w2, b2 = rng.normal(0, 0.05, (3, 128)), rng.normal(0, 0.05, 3)
    kept = P.fit_prototype_readout(w2, b2, hidden, session, labels, steps=STEPS, mix=0.0)
    assert np.allclose(kept.weight, w2, atol=2**-12) and np.allclose(kept.bias, b2, atol=2**-12)
    only = P.fit_prototype_readout(w2, b2, hidden, session, labels, steps=STEPS, mix=1.0)
    test, _, truth = toy(5, seed=7)  # unseen windows of the same classes
    assert (currents(only.weight, only.bias, test).argmax(1) == truth).all()
    # the base's class-mean level is kept: the output neurons stay in the range they were trained in
    assert currents(only.weight, only.bias, test).mean() == pytest.approx(currents(w2, b2, test).mean(), rel=0.05)


def test_the_mix_is_chosen_on_the_shots_and_k1_takes_the_default() -> None:
    hidden, session, labels = toy(3)
    w2 = np.zeros((3, 128))
    w2[0] = 0.05  # a base readout that answers class 0 to anything
    fit = P.fit_prototype_readout(w2, np.zeros(3), hidden, session, labels, steps=STEPS)
    assert fit.mix_scores is not None and fit.mix_scores[0.0] == pytest.approx(1 / 3)
    assert fit.mix > 0 and fit.mix_scores[fit.mix] == 1.0
    one = P.fit_prototype_readout(w2, np.zeros(3), *toy(1), steps=STEPS)
    assert one.mix_scores is None and one.mix == P.DEFAULT_MIX


def test_a_class_without_shots_keeps_the_base_part() -> None:
    hidden, session, labels = toy(2)
    keep = labels != 2
    rng = np.random.default_rng(2)
    w2, b2 = rng.normal(0, 0.05, (3, 128)), rng.normal(0, 0.05, 3)
    fit = P.fit_prototype_readout(w2, b2, hidden[keep], session[keep], labels[keep], steps=STEPS, mix=0.5)
    assert fit.classes_with_shots == (0, 1)
    w_mean = w2.mean(0)
    assert np.allclose(fit.weight[2], w_mean + 0.5 * (w2[2] - w_mean), atol=2**-12)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("proto") / "data"
    write_dataset(out, seed=11, per_class=6, subjects=3, duration_s=2.0)
    return out


@pytest.fixture(scope="module")
def blind_base(data: Path, tmp_path_factory) -> Path:
    """A model whose readout knows nothing (every output neuron alike, firing): its hidden layer is
    a 1-epoch model's, so what the adapted model gets right the prototypes taught it."""
    trained = tmp_path_factory.mktemp("proto-t") / "m"
    model = train(data, TrainConfig(epochs=1), out_dir=trained)[0]
    arrays = dict(model.arrays, **{"fc2.weight": np.zeros_like(model.arrays["fc2.weight"]),
                                   "fc2.bias": np.full_like(model.arrays["fc2.bias"], 0.25)})
    out = tmp_path_factory.mktemp("proto-b") / "blind"
    save_model(out, arrays, dict(model.card, model_id=""))
    return out


def mine(data: Path) -> dict[str, str]:
    with (data / "manifest.csv").open() as f:
        return {r["file"]: r["label"] for r in csv.DictReader(f) if r["subject"] == SUBJECT}


def test_prototype_adapt_keeps_the_hidden_layer_and_learns_the_shots(blind_base: Path, data: Path, tmp_path: Path) -> None:
    old = load_model(blind_base)
    a, report = adapt(blind_base, data, shots_per_class=3, seed=0, mode="prototype", subject=SUBJECT, out_dir=tmp_path / "a")
    b, _ = adapt(blind_base, data, shots_per_class=3, seed=0, mode="prototype", subject=SUBJECT, out_dir=tmp_path / "b")
    assert a.weights_sha256 == b.weights_sha256 and a.model_id != old.model_id
    assert np.array_equal(a.arrays["fc1.weight"], old.arrays["fc1.weight"])
    assert not np.array_equal(a.arrays["fc2.weight"], old.arrays["fc2.weight"])
    card = load_model(tmp_path / "a").card
    ad = card["adaptation"]
    assert (ad["mode"], ad["shots_per_class"], ad["subject"]) == ("prototype", 3, SUBJECT)
    assert "decision" not in card and a.normalisation == old.normalisation
    labels = mine(data)
    assert all(labels[f] == name for name, fs in ad["files"].items() for f in fs)
    assert sorted(report["files"]) == sorted(f for fs in ad["files"].values() for f in fs)
    # the blind base answers one class to every shot (1/4 of 4 classes); the adapted network more
    assert ad["prototype"]["shots_accuracy"] > 0.5
    assert set(ad["prototype"]["mix_scores"]) == {str(m) for m in P.MIX_GRID}


def test_cli_prototype_writes_and_says_the_mix(blind_base: Path, data: Path, tmp_path: Path) -> None:
    out = tmp_path / "p"
    result = runner.invoke(app, ["adapt", str(blind_base), str(data), "--shots", "1", "--mode", "prototype",
                                 "--subject", SUBJECT, "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert f"mix {P.DEFAULT_MIX:g} (the default" in result.output
    assert load_model(out).card["adaptation"]["mode"] == "prototype"
    again = runner.invoke(app, ["adapt", str(blind_base), str(data), "--shots", "1", "--mode", "prototype",
                                "--subject", SUBJECT, "-o", str(out)])
    assert again.exit_code == 1 and "--overwrite" in again.output


def test_leave_one_shot_out_is_not_biased_against_the_left_out_class() -> None:
    """Weak class signal under a common activity: a prototype of K - 1 shots against K for the
    other classes scored the left-out shot below chance (0.10 of 0.25); equal sizes do not."""
    def weak(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        labels = np.repeat(np.arange(4), 3)
        hidden = rng.poisson(3.0, (len(labels), 128)).astype(float)
        for i, c in enumerate(labels):
            hidden[i, 30 * c:30 * c + 30] += 0.5
        return hidden, np.arange(len(labels)), labels

    scores = [P._leave_one_shot_out(np.zeros((4, 128)), np.zeros(4), *weak(s), steps=STEPS, scale=1.0) for s in range(20)]
    assert np.mean([s[1.0] for s in scores if s is not None]) > 0.25 + 0.03
