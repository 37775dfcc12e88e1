"""`label` (segments CSV <-> truth channel) and `dataset` (labelled segments -> training dataset)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from foreign_bags import T0_NS, write_multiarray_bag
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.dataset_dir import read_manifest
from etouch_tools.session.reader import SessionReader

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture
def session(tmp_path: Path) -> Path:
    """A 4 s unlabelled session (16x16 @ 100 Hz) imported from a rosbags-written bag."""
    write_multiarray_bag(tmp_path / "bag", n=400)
    assert run("import", tmp_path / "bag", "-o", tmp_path / "imp", "--topic", "/skin/pressure").exit_code == 0
    return tmp_path / "imp" / "bag.mcap"


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


SEGMENTS = "start_s,end_s,label,gesture,subject\n0.5,1.5,pat,soft,alice\n1.5,2.25,stroke,,bob\n3,4,pat,,alice\n"


def test_label_round_trip_and_replaces(session, tmp_path):
    seg = write_csv(tmp_path / "seg.csv", SEGMENTS)
    result = run("label", session, "--segments", seg, "-o", tmp_path / "l.mcap")
    assert result.exit_code == 0, result.output
    with SessionReader(tmp_path / "l.mcap") as reader:
        labels = sorted(reader.labels(), key=lambda lab: lab.start_time_ns)
        assert [(lab.class_name, lab.start_time_ns - T0_NS) for lab in labels] == [
            ("pat", 500_000_000), ("stroke", 1_500_000_000), ("pat", 3_000_000_000)]
        assert reader.metadata()[wk.METADATA_LABEL_MAP] == {"0": "pat", "1": "stroke"}
        assert len(reader.read_frames()) == 400
    assert run("label", tmp_path / "l.mcap", "--export", tmp_path / "back.csv").exit_code == 0
    assert (tmp_path / "back.csv").read_text() == SEGMENTS  # the round trip is exact
    # labelling again replaces, in place; absolute (epoch) times are recognised
    t0 = T0_NS / 1e9
    write_csv(tmp_path / "abs.csv", f"start_s,end_s,label\n{t0 + 1:.3f},{t0 + 2:.3f},stress\n")
    result = run("label", tmp_path / "l.mcap", "--segments", tmp_path / "abs.csv", "--in-place")
    assert result.exit_code == 0, result.output
    with SessionReader(tmp_path / "l.mcap") as reader:
        (only,) = reader.labels()
        assert only.class_name == "stress" and only.class_id == 0
        assert abs(only.start_time_ns - (T0_NS + 1_000_000_000)) < 1_000_000
    assert not [p for p in tmp_path.iterdir() if p.name.endswith((".part", ".etouch-tmp"))]


@pytest.mark.parametrize("text, message", [
    ("start_s,end_s,label\n0,2,a\n1,3,b\n", "segments overlap"),
    ("start_s,end_s,label\n3,5,a\n", "lies outside the recording"),
    ("start_s,end_s,label\n-1,1,a\n", "lies outside the recording"),
    ("start_s,end_s,label\n0,1,\n", "line 2: no label"),
    ("start_s,end_s,label\n2,1,a\n", "ends (1.0 s) before it starts"),
    ("start,end,label\n0,1,a\n", "lacks column(s) start_s, end_s"),
    ("start_s,end_s,label\n0,x,a\n", "must be numbers"),
])
@pytest.mark.slow
def test_bad_segments_one_line_input_untouched(session, tmp_path, text, message):
    before = session.read_bytes()
    seg = write_csv(tmp_path / "bad.csv", text)
    result = run("label", session, "--segments", seg, "--in-place")
    assert result.exit_code == 1 and message in " ".join(result.output.split()), result.output
    assert len(result.output.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert session.read_bytes() == before
    assert not [p for p in session.parent.iterdir() if p.name.endswith((".part", ".etouch-tmp"))]


def test_dataset_cuts_segments_with_manifest(session, tmp_path):
    seg = write_csv(tmp_path / "seg.csv", SEGMENTS)
    assert run("label", session, "--segments", seg, "-o", tmp_path / "l.mcap").exit_code == 0
    result = run("dataset", tmp_path / "l.mcap", session, "-o", tmp_path / "ds", "--min-s", "0.8")
    assert result.exit_code == 0, result.output
    assert "no labels" in result.output  # the unlabelled session is left out, and said so
    columns, rows = read_manifest(tmp_path / "ds" / "manifest.csv")
    assert [(r["label"], r["subject"], r["gesture"]) for r in rows] == [("pat", "alice", "soft"), ("pat", "alice", "")]
    assert json.loads((tmp_path / "ds" / "label_map.json").read_text()) == {"pat": "pat"}
    with SessionReader(tmp_path / "ds" / rows[0]["file"]) as reader:
        block = reader.read_frames()
        (label,) = reader.labels()
        assert len(block) == 100 and block.log_time_ns[0] == label.start_time_ns == T0_NS + 500_000_000
        assert reader.layout().rows == 16


def test_dataset_of_unlabelled_sessions_fails_cleanly(session, tmp_path):
    result = run("dataset", session, "-o", tmp_path / "ds")
    assert result.exit_code == 1 and "no labelled segment" in result.output
    assert not (tmp_path / "ds" / "manifest.csv").exists()


def test_dataset_is_what_train_reads(session, tmp_path):
    """With emotion labels, the cut dataset loads with train's own reader (learn.dataset)."""
    from etouch_tools.learn.dataset import load_dataset

    seg = write_csv(tmp_path / "emo.csv", "start_s,end_s,label\n0,1,stress\n1,3,comfort\n3,4,stress\n")
    assert run("label", session, "--segments", seg, "-o", tmp_path / "l.mcap").exit_code == 0
    assert run("dataset", tmp_path / "l.mcap", "-o", tmp_path / "ds").exit_code == 0
    ds = load_dataset(tmp_path / "ds", step_ns=5_000_000, sub_steps=1, uncalibrated_peak_kpa=50.0)
    assert [item.label for item in ds.items] == ["stress", "comfort", "stress"] and not ds.skipped
    assert ds.items[1].raw.shape[0] > ds.items[0].raw.shape[0]


@pytest.mark.slow
def test_dataset_of_same_named_sessions_keeps_both(session, tmp_path):
    seg = write_csv(tmp_path / "seg.csv", "start_s,end_s,label\n0,1,pat\n")
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        assert run("label", session, "--segments", seg, "-o", tmp_path / folder / "x.mcap").exit_code == 0
    assert run("dataset", tmp_path / "a" / "x.mcap", tmp_path / "b" / "x.mcap", "-o", tmp_path / "ds").exit_code == 0
    _, rows = read_manifest(tmp_path / "ds" / "manifest.csv")
    assert len({r["file"] for r in rows}) == 2 and all((tmp_path / "ds" / r["file"]).is_file() for r in rows)


@pytest.mark.slow
def test_dataset_is_quiet_about_imports_whose_scale_is_recorded(tmp_path):
    """Raw values without a full scale: `import` records the recording's peak, so a cut segment and
    the whole recording scale alike and `dataset` has nothing to warn about (kPa and a full scale
    neither). Files without a recorded peak: tests/ingest/test_import_pressure_scale.py."""
    write_multiarray_bag(tmp_path / "bag", n=400)
    seg = write_csv(tmp_path / "seg.csv", SEGMENTS)
    for unit, *scale in (("raw",), ("kPa",), ("raw", "--pressure-full-scale", "4095")):
        imp = tmp_path / f"{unit}{len(scale)}"
        assert run("import", tmp_path / "bag", "-o", imp, "--topic", "/skin/pressure", "--pressure-unit", unit, *scale).exit_code == 0
        assert run("label", imp / "bag.mcap", "--segments", seg, "--in-place").exit_code == 0
        result = run("dataset", imp / "bag.mcap", imp / "bag.mcap", "-o", imp / "data")
        assert result.exit_code == 0, result.output
        assert not [line for line in result.stderr.splitlines() if "uncalibrated" in line]
        with SessionReader(imp / "data" / "sessions" / next(iter(sorted(p.name for p in (imp / "data" / "sessions").iterdir())))) as r:
            assert (r.layout().pressure_peak > 0) == (unit == "raw" and not scale)


def test_label_wants_a_copy_or_in_place_and_says_so_as_a_usage_error(session, tmp_path):
    seg = write_csv(tmp_path / "seg.csv", SEGMENTS)
    before = session.read_bytes()
    for args in ((), ("-o", session), ("-o", tmp_path / "l.mcap", "--in-place")):
        result = run("label", session, "--segments", seg, *args)
        assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert session.read_bytes() == before and not (tmp_path / "l.mcap").exists()
