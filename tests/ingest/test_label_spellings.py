"""Labels and classes that cannot drift: spellings of one label are one class (label, dataset,
import, train), classify's truth agreement says what it left out, and train refuses a split that
gives a class no training session."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest
from foreign_bags import write_multiarray_bag
from typer.testing import CliRunner

from etouch_tools.classes import label_key, unify_labels
from etouch_tools.classify.report import truth_left_out
from etouch_tools.cli import app
from etouch_tools.dataset_dir import read_manifest
from etouch_tools.ingest.labels import LabelMap
from etouch_tools.session.model import TouchLabel
from etouch_tools.session.reader import SessionReader

from conftest import make_block, write_random_model, write_session

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_unify_labels_keeps_the_most_frequent_spelling() -> None:
    mapping, notes = unify_labels(["Rest", "rest", "REST", "rest", " light  tap", "light tap", "pat"])
    assert mapping == {"Rest": "rest", "rest": "rest", "REST": "rest", " light  tap": "light tap",
                       "light tap": "light tap", "pat": "pat"}
    assert len(notes) == 2 and "'Rest', 'rest', 'REST'" in notes[0]
    assert label_key("  Light\tTAP ") == "light tap"


@pytest.fixture
def session(tmp_path: Path) -> Path:
    write_multiarray_bag(tmp_path / "bag", n=400)
    assert run("import", tmp_path / "bag", "-o", tmp_path / "imp", "--topic", "/skin/pressure").exit_code == 0
    return tmp_path / "imp" / "bag.mcap"


def test_label_makes_spellings_one_class_with_one_note(session: Path, tmp_path: Path) -> None:
    (tmp_path / "seg.csv").write_text("start_s,end_s,label\n0,1,Rest\n1,2,REST\n2,3,rest\n3,4,pat\n")
    result = run("label", session, "--segments", tmp_path / "seg.csv", "--in-place")
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if "one class" in line]
    assert len(notes) == 1 and "'Rest', 'REST', 'rest'" in notes[0]
    with SessionReader(session) as reader:
        assert {lab.class_name for lab in reader.labels()} == {"Rest", "pat"}  # a tie: the first spelling
        assert set(reader.metadata()["label_map"].values()) == {"Rest", "pat"}


def test_dataset_makes_spellings_across_sessions_one_class(session: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.mcap"
    other.write_bytes(session.read_bytes())
    (tmp_path / "a.csv").write_text("start_s,end_s,label\n0,1,Rest\n1,2,pat\n")
    (tmp_path / "b.csv").write_text("start_s,end_s,label\n0,1,rest\n1,2,rest \n2,3,Pat\n")
    assert run("label", session, "--segments", tmp_path / "a.csv", "--in-place").exit_code == 0
    assert run("label", other, "--segments", tmp_path / "b.csv", "--in-place").exit_code == 0
    result = run("dataset", session, other, "-o", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    _, rows = read_manifest(tmp_path / "ds" / "manifest.csv")
    assert sorted({row["label"] for row in rows}) == ["pat", "rest"]
    assert sum("one class" in line for line in result.output.splitlines()) == 2
    for row in rows:
        with SessionReader(tmp_path / "ds" / row["file"]) as reader:
            (label,) = reader.labels()
            names = reader.metadata()["label_map"]
            assert names[str(label.class_id)] == label.class_name == row["label"]


def test_import_label_maps_compare_labels_and_targets_ignoring_case_and_spaces() -> None:
    labels = LabelMap.from_dict({"r": "Rest", "s": "rest", "p": "pat", "x": None})
    assert labels.class_names == ("Rest", "pat") and len(labels.notes) == 1
    assert labels.resolve(" R ")[0] == labels.resolve("s")[0]
    assert labels.resolve("X") == (None, "")


def test_train_reads_spellings_of_a_label_as_one_class(tmp_path: Path) -> None:
    from etouch_tools.learn.dataset import load_dataset

    root = tmp_path / "ds"
    (root / "sessions").mkdir(parents=True)
    rows = []
    for i, label in enumerate(["Tap", "tap", "TAP ", "pat", "Pat", "pat"]):
        write_session(root / "sessions" / f"s{i}.mcap", make_block(400, seed=i))
        rows.append(f"sessions/s{i}.mcap,{label},p{i}")
    (root / "manifest.csv").write_text("file,label,subject\n" + "\n".join(rows) + "\n")
    ds = load_dataset(root, step_ns=125_000_000, sub_steps=25)
    assert set(ds.class_names) == {"Tap", "pat"}  # a tie: the first spelling
    assert len(ds.notes) == 2


def test_truth_left_out_names_labels_and_their_share() -> None:
    labels = [TouchLabel("stress", 0, 6_000_000_000), TouchLabel("tap", 6_000_000_000, 9_000_000_000),
              TouchLabel("Neutral", 9_000_000_000, 10_000_000_000)]
    left, share = truth_left_out(labels, ("stress", "neutral", "comfort", "affection"))
    assert left == {"tap": 3.0} and share == pytest.approx(0.3)


def test_classify_warns_which_truth_labels_it_left_out(tmp_path: Path) -> None:
    block = make_block(2000)
    t0 = int(block.log_time_ns[0])
    labels = [TouchLabel("stress", t0, t0 + 4_000_000_000), TouchLabel("tickle", t0 + 4_000_000_000, t0 + 10_000_000_000)]
    src = write_session(tmp_path / "s.mcap", block, labels=labels)
    model = write_random_model(tmp_path / "m")
    result = run("classify", src, "--model", model, "--report", tmp_path / "r.json")
    assert result.exit_code == 0, result.output
    line = next(line for line in result.output.splitlines() if "truth: agreement measured without" in line)
    assert "'tickle' (6.0 s)" in line and "60.0 % of the labelled time" in line
    import json

    (report,) = json.loads((tmp_path / "r.json").read_text())
    assert report["truth_left_out"] == {"tickle": 6.0} and report["truth_left_out_share"] == pytest.approx(0.6)


@pytest.fixture(scope="module")
def gestures(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("g") / "ds"
    result = run("synth", "dataset", root, "--per-class", "4", "--subjects", "4", "--duration-s", "1",
                 "--classes", "tap=neutral,stroke=comfort")
    assert result.exit_code == 0, result.output
    return root


def _with_rows(src: Path, dst: Path, change) -> Path:
    _, rows = read_manifest(src / "manifest.csv")
    (dst / "sessions").mkdir(parents=True)
    for row in rows:
        os.link(src / row["file"], dst / row["file"])
        change(row)
    with (dst / "manifest.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return dst


def test_train_refuses_a_manifest_split_without_training_sessions_of_a_class(gestures: Path, tmp_path: Path) -> None:
    def change(row):
        if row["label"] == "stroke" and row["split"] == "train":
            row["split"] = "val"

    root = _with_rows(gestures, tmp_path / "ds", change)
    result = run("train", root, "--out", tmp_path / "model", "--epochs", "1")
    assert result.exit_code == 1, result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert "class 'stroke' has no training session under --split manifest" in line
    assert not (tmp_path / "model").exists()


def test_train_refuses_a_subject_split_without_training_sessions_of_a_class(gestures: Path, tmp_path: Path) -> None:
    def change(row):  # every stroke from one person, who is held out for validation
        row["subject"] = "only-stroker" if row["label"] == "stroke" else row["subject"]

    root = _with_rows(gestures, tmp_path / "ds", change)
    result = run("train", root, "--out", tmp_path / "model", "--epochs", "1", "--val-subjects", "only-stroker")
    assert result.exit_code == 1, result.output
    assert "class 'stroke' has no training session under --split subject" in result.output
    assert not (tmp_path / "model").exists()


def test_a_split_every_class_trains_in_is_accepted(gestures: Path) -> None:
    from etouch_tools.learn.dataset import assign_splits, load_dataset
    from etouch_tools.learn.training import check_every_class_trains

    ds = load_dataset(gestures, step_ns=125_000_000, sub_steps=25)
    for mode in ("manifest", "stratified", "subject"):
        split = assign_splits(ds, mode=mode, seed=0)
        trained = set(np.asarray(ds.labels())[split["train"]].tolist())
        if trained == set(range(len(ds.class_names))):
            check_every_class_trains(ds, split, mode=mode)  # no error
        else:
            with pytest.raises(Exception, match="has no training session"):
                check_every_class_trains(ds, split, mode=mode)


@pytest.mark.slow
def test_train_init_with_other_classes_keeps_the_hidden_layer_and_trains_a_new_readout(tmp_path: Path) -> None:
    from etouch_tools.snn.model import load_model

    data = tmp_path / "ds"
    result = run("synth", "dataset", data, "--per-class", "4", "--subjects", "3", "--duration-s", "5",
                 "--classes", "tap=neutral,stroke=comfort")
    assert result.exit_code == 0, result.output
    base = load_model(write_random_model(tmp_path / "base"))
    result = run("train", data, "--out", tmp_path / "tuned", "--epochs", "1", "--split", "stratified",
                 "--init", tmp_path / "base")
    assert result.exit_code == 0, result.output
    tuned = load_model(tmp_path / "tuned")
    assert tuple(tuned.class_names) == ("tap", "stroke")
    np.testing.assert_array_equal(tuned.arrays["fc1.weight"], base.arrays["fc1.weight"])  # the hidden layer kept
    np.testing.assert_array_equal(tuned.arrays["fc1.bias"], base.arrays["fc1.bias"])
    assert tuned.arrays["fc2.weight"].shape == (2, base.arrays["fc2.weight"].shape[1])  # a readout for the new classes
    assert tuned.card["training"]["init_mode"].startswith("transfer")
