"""Your own classes end to end: a gesture dataset (tap, stroke, pat) -> a real tiny model -> classify
with a behaviour map -> evaluate -> view; and modalities a model was trained without stay silent.

The dataset is pressure-only (synth with 0 temperature and 0 electrostatic channels), the case of
a 16 x 16 pressure-only robot skin: the model trained on it must not see the 48 extra channels of
a full skin as 48 inputs firing all the time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.classify.behaviour import HOLD_STILL
from etouch_tools.classify.windows import unpack_spikes
from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn import load_model
from etouch_tools.snn.features import ELECTROSTATIC, PRESSURE, TEMPERATURE, Preprocessor

GESTURES = ("tap", "stroke", "pat")
runner = CliRunner()


def invoke(*args: str):
    result = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    return result


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict[str, Path]:
    """A pressure-only gesture dataset and a tiny model trained on it (a few seconds)."""
    root = tmp_path_factory.mktemp("classes")
    data, model = root / "gestures", root / "model"
    res = invoke("synth", "dataset", data, "--per-class", "4", "--subjects", "3", "--duration-s", "3",
                 "--classes", "tap=neutral,stroke=comfort,pat=affection", "--rows", "16", "--cols", "16",
                 "--temperature-channels", "0", "--electrostatic-channels", "0", "--rate-hz", "100")
    assert res.exit_code == 0, res.output
    res = invoke("train", data, "-o", model, "--epochs", "2", "--patience", "2", "--steps-per-window", "8")
    assert res.exit_code == 0, res.output
    assert "classes: tap, stroke, pat" in res.output
    assert "trained without temperature and electrostatic" in res.stderr
    full = root / "full.mcap"  # a full skin: 12x12, 24 temperature, 24 electrostatic channels
    assert invoke("synth", "session", full, "--script", "neutral:3,affection:3,comfort:3", "--seed", "4").exit_code == 0
    return {"root": root, "data": data, "model": model, "full": full}


@pytest.mark.slow
def test_the_dataset_label_map_is_the_models_class_set(trained):
    with SessionReader(next((trained["data"] / "sessions").glob("*.mcap"))) as r:
        assert r.metadata()[wk.METADATA_LABEL_MAP] == {"0": "tap", "1": "stroke", "2": "pat"}
        assert r.labels()[0].class_name in GESTURES
    model = load_model(trained["model"])
    assert model.class_names == GESTURES
    assert model.card["label_map"] == {"0": "tap", "1": "stroke", "2": "pat"}
    assert model.arrays["fc2.weight"].shape == (3, 128) and model.card["architecture"]["outputs"] == 3
    assert model.modalities == (False, False)  # trained on a pressure-only skin


def _classify(trained, name: str, *extra: str):
    out = trained["root"] / f"{name}.etouch.mcap"
    report = trained["root"] / f"{name}.json"
    res = invoke("classify", trained["full"], "--model", trained["model"], "-o", out, "--report", report, *extra)
    assert res.exit_code == 0, res.output
    return out, json.loads(report.read_text())[0], res


def _decisions(path: Path):
    with SessionReader(path) as r:
        estimates = [m for _, m in r.decoded(wk.TOPIC_CLASS)]
        commands = [m for _, m in r.decoded(wk.TOPIC_BEHAVIOUR)]
        provenance = r.metadata_json(wk.METADATA_PROVENANCE)
    return estimates, commands, provenance


@pytest.mark.slow
def test_classify_names_the_cards_classes_and_unmapped_classes_hold_still(trained):
    plain, report, res = _classify(trained, "plain")
    estimates, commands, _ = _decisions(plain)
    assert estimates and all(list(e.class_names) == list(GESTURES) and e.class_name in GESTURES for e in estimates)
    assert set(report["class_share"]) == set(GESTURES)
    # no map: the built-in one has no gesture classes, so every class holds still, and that is said once
    assert {c.response for c in commands} == {"hold_still"}
    assert "no entry for class(es) tap, stroke, pat: hold still" in res.stderr
    dominant = report["dominant_class"]
    mapped = next(c for c in GESTURES if c != dominant)  # the dominant class stays unmapped
    beh = trained["root"] / "gestures.json"
    beh.write_text(json.dumps({mapped: {"response": "look_at_touch", "grip_force_fraction": 0.2, "response_delay_s": 0.15,
                                        "interaction_intensity": 0.8}}))
    out, report, res = _classify(trained, "mapped", "--behaviour", beh)
    estimates, commands, provenance = _decisions(out)
    assert {c.class_name for c in commands} >= {dominant}
    for cmd in commands:
        if cmd.class_name == mapped:
            assert cmd.response == "look_at_touch"
        else:  # hold still: its delay and intensity exactly (a blend of hold still with itself)
            assert cmd.response == HOLD_STILL.name
            assert cmd.response_delay_s == pytest.approx(HOLD_STILL.response_delay_s)
            assert cmd.interaction_intensity == pytest.approx(HOLD_STILL.interaction_intensity)
    recorded = provenance["behaviour"]["map"]
    assert recorded[mapped]["response"] == "look_at_touch" and recorded[dominant]["response"] == "hold_still"
    assert provenance["responses"] == {c: ("look_at_touch" if c == mapped else "hold_still") for c in GESTURES}


def test_a_bad_behaviour_map_is_one_line(trained):
    bad = trained["root"] / "bad.json"
    bad.write_text(json.dumps({"tap": {"gesture": "x", "grip_force_fraction": 3}}))
    res = invoke("classify", trained["full"], "--model", trained["model"], "-o", trained["root"] / "bad.etouch.mcap",
                 "--behaviour", bad)
    assert res.exit_code == 1 and "grip_force_fraction must be a number in [0, 1]" in res.stderr
    assert not (trained["root"] / "bad.etouch.mcap").exists()


def test_channels_the_model_was_trained_without_stay_silent(trained):
    out, report, res = _classify(trained, "silent")
    notes = [n for n in report["notes"] if n.startswith("modalities:")]
    assert notes == ["modalities: the model was trained without temperature and electrostatic channels; this file's "
                     "24 temperature and 24 electrostatic channels are treated as absent (those 48 inputs stay silent)"]
    assert notes[0] in res.stderr.replace("\n", " ") or "trained without temperature" in res.stderr
    rates = _input_rates(out)
    assert rates[:, TEMPERATURE].max() == 0.0 and rates[:, ELECTROSTATIC].max() == 0.0
    assert rates[:, PRESSURE].max() > 0.0
    # what those inputs got before: normalised against statistics fitted on channels that were not there
    model = load_model(trained["model"])
    with SessionReader(trained["full"]) as r:
        layout, block = r.layout(), r.read_frames()
    unsilenced, _ = Preprocessor(layout, model.step_ns, model.sub_steps, model.normalisation).features(block)
    assert unsilenced[:, 144:].mean() > 0.9


def test_a_model_that_needs_a_modality_the_file_lacks_says_so(trained):
    pressure_only = next((trained["data"] / "sessions").glob("*.mcap"))
    out = trained["root"] / "po.etouch.mcap"
    report = trained["root"] / "po.json"
    res = invoke("classify", pressure_only, "-o", out, "--report", report)  # the shipped model: all modalities
    assert res.exit_code == 0, res.output
    notes = [n for n in json.loads(report.read_text())[0]["notes"] if n.startswith("modalities:")]
    assert notes == ["modalities: no temperature and no electrostatic channels in this file, which the model was trained "
                     "with: those 48 inputs stay silent (absent modality, seen in training)"]
    assert "no temperature and no electrostatic channels" in res.stderr.replace("\n", " ")


def _input_rates(path: Path) -> np.ndarray:
    """Per window, the share of steps each input neuron fired in."""
    rows = []
    with SessionReader(path) as r:
        for _, m in r.decoded(wk.TOPIC_INPUT_SPIKES):
            bits = unpack_spikes(np.asarray(m.spikes_packed, np.uint8), step_count=m.step_count, neuron_count=m.neuron_count)
            rows.append(bits.mean(axis=0))
    return np.array(rows)


@pytest.mark.slow
def test_gesture_walkthrough(tmp_path, monkeypatch):
    """The commands of docs/classes-and-behaviour.md, on a full skin this time."""
    from view_sessions import rrd_static

    from etouch_tools.view import entities as ent

    monkeypatch.chdir(tmp_path)
    ok = lambda *args: (lambda r: (r.exit_code == 0 or pytest.fail(r.output)) and r)(invoke(*args))  # noqa: E731
    ok("synth", "dataset", "gestures", "--per-class", "4", "--subjects", "3", "--duration-s", "3",
       "--classes", "tap=neutral,stroke=comfort,pat=affection")
    res = ok("train", "gestures", "-o", "gesture-model", "--epochs", "2", "--steps-per-window", "8")
    assert "classes: tap, stroke, pat" in res.output and "trained without" not in res.stderr
    assert load_model("gesture-model").modalities == (True, True)
    ok("synth", "session", "touch.mcap", "--script", "neutral:3,affection:3", "--seed", "4")
    Path("gestures.json").write_text(json.dumps({"tap": {"response": "look_at_touch"}}))
    res = ok("classify", "touch.mcap", "--model", "gesture-model", "--behaviour", "gestures.json",
             "-o", "touch.etouch.mcap", "--report", "report.json")
    assert all(c in res.output for c in GESTURES)  # one share column per class
    assert set(json.loads(Path("report.json").read_text())[0]["class_share"]) == set(GESTURES)
    res = ok("evaluate", "gestures", "--model", "gesture-model", "--split", "all", "--json")
    scores = json.loads(res.stdout)
    assert scores["class_names"] == list(GESTURES) and set(scores["per_class"]) == set(GESTURES)
    assert scores["chance"] == pytest.approx(1 / 3)
    ok("view", "touch.etouch.mcap", "--save", "touch.rrd")
    rrd = tmp_path / "touch.rrd"
    assert rrd_static(rrd, ent.PROBABILITIES, "SeriesLines:names") == list(GESTURES)
    assert len(set(rrd_static(rrd, ent.PROBABILITIES, "SeriesLines:colors"))) == 3  # not one shared "other" colour
    assert set(GESTURES) <= set(rrd_static(rrd, ent.ESTIMATE, "StateConfiguration:values"))


def test_a_dataset_needs_two_to_sixteen_classes(tmp_path):
    res = invoke("synth", "dataset", tmp_path / "one", "--per-class", "1", "--classes", "tap=neutral")
    assert res.exit_code == 1 and "1 class(es) (tap); a model tells apart 2 to 16" in res.stderr
    res = invoke("synth", "dataset", tmp_path / "bad", "--per-class", "1", "--classes", "tap=happy,pat=stress")
    assert res.exit_code == 1 and "EMOTION one of stress, neutral, comfort, affection" in res.stderr


def test_the_class_set_of_a_dataset(tmp_path):
    """Label maps that name the sessions' labels define the classes; a stale map (a recording's
    emotion map, labelled with gestures later) does not hide the labels."""
    from conftest import make_block

    from etouch_tools.session.model import SkinLayout, TouchLabel
    from etouch_tools.session.writer import SessionWriter
    from etouch_tools.learn.dataset import load_dataset

    def session(name: str, label: str, label_map: dict | None) -> dict:
        block = make_block(400, seed=len(name))
        lab = TouchLabel(label, int(block.log_time_ns[0]), int(block.log_time_ns[-1]) + 1)  # no class id: written as unknown
        with SessionWriter(tmp_path / name) as w:
            if label_map is not None:
                w.write_metadata(wk.METADATA_LABEL_MAP, label_map)
            w.write_layout(SkinLayout.canonical(), log_time_ns=int(block.log_time_ns[0]))
            w.write_label(lab)
            w.write_frames(block)
        return {"file": name, "label": label, "subject": name}

    def manifest(rows: list[dict]) -> None:
        (tmp_path / "manifest.csv").write_text("file,label,subject\n" + "".join(f"{r['file']},{r['label']},{r['subject']}\n" for r in rows))

    gmap = {"0": "tap", "1": "stroke", "2": "pat"}
    manifest([session("a.mcap", "pat", gmap), session("b.mcap", "tap", gmap)])
    ds = load_dataset(tmp_path, step_ns=125_000_000, sub_steps=25)
    assert ds.class_names == ("tap", "stroke", "pat") and ds.labels().tolist() == [2, 0]
    with SessionReader(tmp_path / "a.mcap") as r:
        assert r.labels()[0].class_name == "pat" and r.labels()[0].class_id == -1
    manifest([session("c.mcap", "tap", dict(wk.LABEL_MAP)), session("d.mcap", "pat", dict(wk.LABEL_MAP))])
    assert load_dataset(tmp_path, step_ns=125_000_000, sub_steps=25).class_names == ("pat", "tap")
    manifest([session("e.mcap", "stress", None), session("f.mcap", "comfort", None)])
    assert load_dataset(tmp_path, step_ns=125_000_000, sub_steps=25).class_names == wk.EMOTIONS
    ds = load_dataset(tmp_path, step_ns=125_000_000, sub_steps=25, class_names=("stress", "neutral"))
    assert [it.label for it in ds.items] == ["stress"] and "not one of stress, neutral" in ds.skipped[0]


def test_a_behaviour_map_for_another_model_is_refused(trained):
    """A map none of whose classes the model has would make every command hold still: one line, exit 1."""
    other = trained["root"] / "emotions.json"
    other.write_text(json.dumps({"stress": {"gesture": "withdraw", "grip_force_fraction": 0.1, "response_delay_s": 0.1,
                                            "interaction_intensity": 0.5}}))
    out = trained["root"] / "other.etouch.mcap"
    res = invoke("classify", trained["full"], "--model", trained["model"], "-o", out, "--behaviour", other)
    assert res.exit_code == 1 and "none of its classes (stress) is a class of the model" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and not out.exists()
