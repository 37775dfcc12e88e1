"""The calibrated decision (snn/decision.py): identity by default, deterministic fitting, carried
in the card, unsure windows held still by the behaviour layer, old cards unchanged."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.classify.behaviour import HOLD_STILL, BehaviourConfig, BehaviourGenerator
from etouch_tools.cli import app
from etouch_tools.errors import InvalidDataError, ModelError
from etouch_tools.snn.decision import Decision, fit_decision
from etouch_tools.snn.model import default_model_dir, load_model, save_model, softmax

runner = CliRunner()
HOP_NS = 250_000_000


def _counts(seed: int = 0, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Spike-count-like logits: the true class leads by a noisy amount, class 0 inflated (a bias)."""
    rng = np.random.default_rng(seed)
    y = np.arange(n) % 4
    z = rng.poisson(6.0, (n, 4)).astype(np.float64)
    z[np.arange(n), y] += rng.poisson(5.0, n)
    z[:, 0] += 4.0
    return z, y


def test_identity_decision_is_the_softmax_of_the_counts_bit_for_bit() -> None:
    counts = np.random.default_rng(1).integers(0, 41, (64, 4)).astype(np.int32)
    for d in (Decision(), Decision(1.0, (0.0, 0.0, 0.0, 0.0), 0.0)):
        assert d.is_identity
        np.testing.assert_array_equal(d.probabilities(counts), softmax(counts))
        assert not d.unsure(d.probabilities(counts)).any()
    # applied to uncalibrated probabilities it gives the same as applied to the counts
    d = Decision(2.5, (0.3, -0.1, -0.4, 0.2), 0.1)
    np.testing.assert_allclose(d.from_probabilities(softmax(counts)), d.probabilities(counts), atol=1e-6)


def test_fitting_is_deterministic_and_does_what_its_rule_says() -> None:
    z, y = _counts()
    a, report = fit_decision(z, y, unsure_wrong_share=0.5)
    b, _ = fit_decision(z.copy(), y.copy(), unsure_wrong_share=0.5)
    assert a == b
    assert a.temperature != 1.0 and report["nll_after"] < report["nll_before"]
    probs = a.probabilities(z)
    np.testing.assert_allclose(probs.mean(axis=0), 0.25, atol=2e-3)  # balanced predicted shares
    assert a.log_prior_shift[0] < min(a.log_prior_shift[1:])  # the inflated class is pulled down
    assert abs(sum(a.log_prior_shift)) < 1e-5
    wrong = probs.argmax(1) != y
    assert a.unsure(probs)[wrong].mean() == pytest.approx(0.5, abs=0.05)
    assert report["unsure_wrong_share"] == pytest.approx(a.unsure(probs)[wrong].mean())
    never, _ = fit_decision(z, y, unsure_wrong_share=0.0)
    assert never.unsure_margin == 0.0


def test_a_scaled_model_gets_its_scale_back_as_temperature() -> None:
    rng = np.random.default_rng(3)
    logits = rng.normal(0, 1.5, (2000, 4))
    p = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    y = (rng.random((2000, 1)) > p.cumsum(axis=1)).sum(axis=1)  # drawn from softmax(logits): calibrated at 1
    d, _ = fit_decision(logits * 4.0, y, unsure_wrong_share=0.0)
    assert d.temperature == pytest.approx(4.0, rel=0.15)


@pytest.mark.parametrize("bad", [{"temperature": float("nan")}, {"temperature": 0.0}, {"unsure_margin": 1.5},
                                 {"log_prior_shift": (1.0, float("inf"))}])
def test_bad_decisions_are_one_line_errors(bad: dict) -> None:
    with pytest.raises(InvalidDataError):
        Decision(**bad)
    with pytest.raises(InvalidDataError):
        fit_decision(np.zeros((3, 4)), [0, 1, 9])


def test_todays_default_model_loads_unchanged_and_gives_the_same_probabilities() -> None:
    card = json.loads((default_model_dir() / "model.json").read_text())
    model = load_model(None)
    if "decision" not in card:  # a card made before the decision: the identity
        assert model.decision == Decision()
    windows = np.random.default_rng(0).random((4, model.steps_per_window, 192)).astype(np.float32) * 0.4
    out = load_model(None).with_decision(Decision()).infer(windows, rng=np.random.default_rng(2))
    np.testing.assert_array_equal(out.probabilities, softmax(out.output_counts))
    assert not out.unsure.any()
    if "decision" not in card:  # ... whose probabilities are those of before the decision existed
        np.testing.assert_array_equal(model.infer(windows, rng=np.random.default_rng(2)).probabilities, out.probabilities)


def test_a_card_with_a_null_decision_is_the_identity(tmp_path: Path) -> None:
    shutil.copytree(default_model_dir(), tmp_path / "m")
    card = json.loads((tmp_path / "m" / "model.json").read_text())
    card["decision"] = None
    (tmp_path / "m" / "model.json").write_text(json.dumps(card))
    assert load_model(tmp_path / "m").decision == Decision()


def test_a_decision_travels_in_the_card_and_bad_fields_are_refused(tmp_path: Path) -> None:
    model = load_model(None)
    d = Decision(3.0, (0.5, -0.5, 0.25, -0.25), 0.2)
    saved = save_model(tmp_path / "m", model.arrays, model.with_decision(d, fit={"data": "test"}).card)
    again = load_model(tmp_path / "m")
    assert again.decision == d and again.weights_sha256 == model.weights_sha256
    assert again.model_id != model.model_id.split("+")[0] and again.model_id.startswith(model.model_id.split("+")[0])
    windows = np.random.default_rng(0).random((3, model.steps_per_window, 192)).astype(np.float32) * 0.4
    out = again.infer(windows, rng=np.random.default_rng(4))
    np.testing.assert_allclose(out.probabilities, d.probabilities(out.output_counts))
    assert saved.card["decision"]["fit"] == {"data": "test"}
    for field, value, says in (("temperature", float("nan"), "decision.temperature"),
                               ("log_prior_shift", [0.0, 1.0], "decision.log_prior_shift has 2 values"),
                               ("unsure_margin", -0.1, "decision.unsure_margin")):
        bad = tmp_path / f"bad-{field}"
        shutil.copytree(tmp_path / "m", bad)
        card = json.loads((bad / "model.json").read_text())
        card["decision"][field] = value
        (bad / "model.json").write_text(json.dumps(card))
        with pytest.raises(ModelError, match=says):
            load_model(bad)


def _probs(name: str, p: float) -> np.ndarray:
    probs = np.full(4, (1 - p) / 3)
    probs[wk.EMOTIONS.index(name)] = p
    return probs


def test_unsure_windows_hold_still_and_switch_no_class() -> None:
    cfg = BehaviourConfig()
    sure, unsure = BehaviourGenerator(cfg), BehaviourGenerator(cfg)
    for i in range(6):
        a = sure.decide(i * HOP_NS, _probs("affection", 0.9), touch_intensity=0.5)
        b = unsure.decide(i * HOP_NS, _probs("affection", 0.9), touch_intensity=0.5, unsure=True)
    assert a.class_name == "affection" and a.response != HOLD_STILL.name
    assert b.class_name == "neutral" and b.response == HOLD_STILL.name  # no switch, the hold response
    assert b.confidence <= cfg.min_confidence  # recorded in the command's existing field
    assert b.interaction_intensity == pytest.approx(HOLD_STILL.interaction_intensity)
    assert b.response_delay_s == pytest.approx(HOLD_STILL.response_delay_s)
    # the hold ends with the first sure windows: the switch follows the usual hysteresis
    c = [unsure.decide((6 + i) * HOP_NS, _probs("affection", 0.9), touch_intensity=0.5) for i in range(2)]
    assert [x.class_name for x in c] == ["neutral", "affection"]


def test_classify_marks_unsure_windows_in_the_behaviour_commands(tmp_path: Path) -> None:
    from etouch_tools.classify.core import ClassifyOptions, classify_file
    from etouch_tools.session.reader import SessionReader

    src = tmp_path / "s.mcap"
    assert runner.invoke(app, ["synth", "session", str(src), "--script", "stress:12", "--seed", "3"]).exit_code == 0
    base = load_model(None)
    d = Decision(2.0, None, 0.999999)  # every window unsure
    outs = {}
    for name, model in (("base", base), ("unsure", base.with_decision(d))):
        dst = tmp_path / f"{name}.etouch.mcap"
        classify_file(src, dst, model, ClassifyOptions(seed=1))
        with SessionReader(dst) as r:
            outs[name] = ([m for _, m in r.decoded(wk.TOPIC_CLASS)], [m for _, m in r.decoded(wk.TOPIC_BEHAVIOUR)])
    emotions, commands = outs["unsure"]
    assert commands and all(c.response == HOLD_STILL.name and c.confidence <= BehaviourConfig().min_confidence for c in commands)
    assert {c.class_name for c in commands} == {"neutral"}
    # the estimates keep their (calibrated) probabilities: temperature 2 applied to the same counts
    for e, e0 in zip(emotions, outs["base"][0]):
        np.testing.assert_allclose(e.probabilities, d.from_probabilities(np.asarray(e0.probabilities)), atol=1e-5)
    assert any(c.response != HOLD_STILL.name for c in outs["base"][1])


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    from etouch_tools.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("decision")
    write_dataset(root / "train", seed=5, per_class=6, subjects=4, duration_s=2.0)
    write_dataset(root / "held", seed=6, per_class=4, subjects=4, duration_s=2.0)
    return root / "train", root / "held"


@pytest.mark.slow
def test_train_calibrate_and_the_calibrate_command(datasets: tuple[Path, Path], tmp_path: Path) -> None:
    train, held = datasets
    out = tmp_path / "m"
    result = runner.invoke(app, ["train", str(train), "-o", str(out), "--epochs", "2", "--steps-per-window", "8",
                                 "--calibrate"])
    assert result.exit_code == 0, result.output
    assert "decision: temperature" in result.output
    card = json.loads((out / "model.json").read_text())
    assert card["decision"]["fit"]["data"].startswith("validation split")
    assert load_model(out).decision == Decision.from_card(card)
    again = tmp_path / "again"
    assert runner.invoke(app, ["train", str(train), "-o", str(again), "--epochs", "2", "--steps-per-window", "8",
                               "--calibrate"]).exit_code == 0
    assert json.loads((again / "model.json").read_text())["decision"] == card["decision"]  # deterministic

    cal = tmp_path / "cal"
    result = runner.invoke(app, ["calibrate", str(out), str(held), "-o", str(cal)])
    assert result.exit_code == 0, result.output
    model = load_model(cal)
    assert model.weights_sha256 == load_model(out).weights_sha256
    assert model.card["decision"]["fit"]["data"].startswith("all split of held")
    result = runner.invoke(app, ["evaluate", str(held), "--model", str(cal), "--split", "all", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["decision"] == model.decision.to_json()
    result = runner.invoke(app, ["calibrate", str(out), str(held), "-o", str(cal)])
    assert result.exit_code == 1 and "--overwrite" in result.output  # nothing replaced unasked
    result = runner.invoke(app, ["calibrate", str(out), str(held), "-o", str(cal), "--capture-like", "--overwrite"])
    assert result.exit_code == 0, result.output
    fit = load_model(cal).card["decision"]["fit"]
    assert "capture-like windows" in fit["data"] and fit["windows"] > 16  # 16 sessions' windows, and their captures
    result = runner.invoke(app, ["calibrate", str(out), str(train), "-o", str(tmp_path / "on-train")])
    assert result.exit_code == 1 and "trained on these sessions" in result.output


def test_a_calibrated_model_exported_to_nir_says_its_readout_is_the_decision(tmp_path: Path) -> None:
    pytest.importorskip("nir")
    from etouch_tools.export.nir import TARGETS, lif_parameters, metadata

    model = load_model(None)
    target = TARGETS["generic"]
    def params(m):
        return lif_parameters(beta=m.beta, threshold=m.threshold, dt_s=target.dt_s, unit_gain=target.unit_gain,
                              threshold_above=target.threshold_above)

    plain = metadata(model, params(model), target)
    assert "decision" not in plain and "argmax of the output spike counts" in plain["readout"]
    calibrated = model.with_decision(Decision(2.0, (0.1, -0.1, 0.0, 0.0), 0.2))
    meta = metadata(calibrated, params(calibrated), target)
    assert json.loads(meta["decision"]) == calibrated.decision.to_json() and "log_prior_shift" in meta["readout"]


def _script(name: str):
    import importlib.util
    import sys

    path = Path(__file__).resolve().parents[2] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_the_zero_shot_script_scores_decisions_on_the_classify_path(datasets: tuple[Path, Path], tmp_path: Path) -> None:
    zs = _script("shipped_zero_shot")
    _, held = datasets
    model = load_model(None)
    captures = zs.cached(model, held, tmp_path / "held", seed=0)
    assert len(captures) == 16 and (tmp_path / "held.json").is_file()
    assert zs.cached(model, held, tmp_path / "held", seed=0)[3]["probs"].tolist() == captures[3]["probs"].tolist()
    names = list(model.class_names)
    plain = zs.scored(captures, Decision(), names, seed=0)
    assert set(plain["recall"]) <= set(names) and plain["unsure_window_share"] == 0.0
    unsure = zs.scored(captures, Decision(1.0, None, 0.999999), names, seed=0)
    assert unsure["unsure_window_share"] == 1.0 and unsure["balanced_accuracy"] == plain["balanced_accuracy"]
    gestures = [dict(c, label=f"g{k % 2}") for k, c in enumerate(captures)]  # classes the model does not have
    other = zs.scored(gestures, Decision(), names, seed=0)
    assert "recall" not in other and set(other["per_gesture_top"]) == {"g0", "g1"}
    assert sum(other["predicted_share"].values()) == pytest.approx(1.0)
