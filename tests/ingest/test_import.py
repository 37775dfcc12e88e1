"""`etouch-tools import`: foreign captures (npz/csv + manifest.csv) -> session files + manifest."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.ingest import import_dataset, read_manifest
from etouch_tools.session.reader import SessionReader

runner = CliRunner()
from conftest import SHARED_DATA

REAL_DEV = SHARED_DATA / "real-dev" / "mdethmers"


def save_npz(path: Path, *, frames: int = 30, rows: int = 5, cols: int = 7, rate_hz: float = 10.0, seed: int = 0, **extra) -> dict:
    rng = np.random.default_rng(seed)
    arrays = {
        "pressure": rng.integers(0, 256, size=(frames, rows, cols)).astype(np.float32),
        "time_s": np.arange(frames) / rate_hz,
        **extra,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return arrays


def save_manifest(directory: Path, rows: list[dict], columns: list[str] | None = None) -> None:
    columns = columns or list(rows[0])
    with (directory / "manifest.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def read_session(path: Path):
    with SessionReader(path) as reader:
        return reader.read_frames(), reader.layout(), reader.labels(), reader.metadata_json(wk.METADATA_SESSION)


def tree_digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.rglob("*")) if p.is_file()}


# -- round trips --


def test_npz_round_trip_keeps_frames_times_and_label(tmp_path: Path) -> None:
    src = tmp_path / "src"
    temperature = np.linspace(30, 33, 40 * 3, dtype=np.float32).reshape(40, 3)
    electrostatic = np.random.default_rng(3).random((40, 2), dtype=np.float32)
    meta = json.dumps({"sensor_model": "acme-5x7", "pressure_unit": "kPa", "pressure_full_scale": 250, "taxel_pitch_mm": 6.5})
    a = save_npz(src / "caps" / "a.npz", frames=40, rate_hz=25.0, temperature=temperature, electrostatic=electrostatic, meta=meta)
    b = save_npz(src / "caps" / "b.npz", frames=12, rows=3, cols=2, seed=1)
    save_manifest(src, [
        {"file": "caps/a.npz", "label": "comfort", "subject": "s1", "gesture": "stroke"},
        {"file": "caps/b.npz", "label": "Stress", "subject": "s2", "gesture": "poke"},
    ])
    report = import_dataset(src, tmp_path / "out")
    assert report.problems == [] and report.imported == 2 and report.frames == 52

    frames, layout, labels, session = read_session(tmp_path / "out" / "sessions" / "a.mcap")
    np.testing.assert_array_equal(frames.pressure_kpa, a["pressure"])
    np.testing.assert_array_equal(frames.log_time_ns, np.round(a["time_s"] * 1e9).astype(np.int64))
    np.testing.assert_array_equal(frames.temperature_c, temperature)
    np.testing.assert_array_equal(frames.electrostatic, electrostatic)
    np.testing.assert_array_equal(frames.sequence, np.arange(40))
    assert (layout.rows, layout.cols, layout.sensor_model, layout.pressure_unit) == (5, 7, "acme-5x7", "kPa")
    assert layout.pressure_full_scale == 250 and layout.taxel_pitch_mm == pytest.approx(6.5)
    assert layout.sample_rate_hz == pytest.approx(25.0)
    assert layout.temperature_count == 3 and layout.electrostatic_count == 2
    (label,) = labels
    assert (label.class_name, label.gesture, label.source) == ("comfort", "comfort", wk.LABEL_SOURCE_IMPORTED)
    assert label.start_time_ns == 0 and label.end_time_ns == 40 * 40_000_000
    assert session["source"] == "import" and session["source_file"] == "caps/a.npz" and session["subject"] == "s1"
    assert session["manifest"] == {"subject": "s1", "gesture": "stroke"}

    frames, layout, labels, _ = read_session(tmp_path / "out" / "sessions" / "b.mcap")
    np.testing.assert_array_equal(frames.pressure_kpa, b["pressure"])
    assert layout.pressure_unit == "raw" and layout.temperature_count == 0 and layout.electrostatic_count == 0
    assert labels[0].class_name == "stress" and labels[0].gesture == "Stress"

    columns, rows = read_manifest(tmp_path / "out" / "manifest.csv")
    assert columns == ["file", "label", "subject", "gesture", "source_file", "source_label"]
    assert [r["file"] for r in rows] == ["sessions/a.mcap", "sessions/b.mcap"]
    assert [r["label"] for r in rows] == ["comfort", "stress"]
    assert [r["gesture"] for r in rows] == ["stroke", "poke"]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    frames=st.integers(1, 50),
    rows=st.integers(1, 30),
    cols=st.integers(1, 30),
    gaps_ms=st.lists(st.floats(0.5, 500.0), min_size=49, max_size=49),
    start_s=st.floats(0.0, 1e5),
)
def test_round_trip_any_shape_and_times(tmp_path_factory, frames, rows, cols, gaps_ms, start_s) -> None:
    src = tmp_path_factory.mktemp("src")
    time_s = start_s + np.concatenate([[0.0], np.cumsum(gaps_ms[: frames - 1]) / 1e3])
    pressure = np.random.default_rng(frames).normal(size=(frames, rows, cols)).astype(np.float32)
    np.savez(src / "c.npz", pressure=pressure, time_s=time_s)
    save_manifest(src, [{"file": "c.npz", "label": "neutral", "subject": "x"}])
    out = tmp_path_factory.mktemp("out")
    report = import_dataset(src, out)
    assert report.problems == []
    block, layout, _, _ = read_session(out / "sessions" / "c.mcap")
    np.testing.assert_array_equal(block.pressure_kpa, pressure)
    np.testing.assert_array_equal(block.log_time_ns, np.round(time_s * 1e9).astype(np.int64))
    assert (layout.rows, layout.cols) == (rows, cols)


def test_csv_round_trip_with_grid(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    pressure = np.arange(6 * 2 * 3, dtype=np.float32).reshape(6, 2, 3) / 4
    time_s = np.array([0.0, 0.01, 0.02, 0.035, 0.04, 0.05])
    with (src / "t.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", *(f"p{i}" for i in range(6)), "temperature_0"])
        for t, p in zip(time_s, pressure):
            w.writerow([repr(float(t)), *(repr(float(v)) for v in p.ravel()), "31.5"])
    save_manifest(src, [{"file": "t.csv", "label": "affection", "subject": "a"}])
    result = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "out"), "--grid", "2x3", "--rate-hz", "100"])
    assert result.exit_code == 0, result.output
    block, layout, labels, _ = read_session(tmp_path / "out" / "sessions" / "t.mcap")
    np.testing.assert_array_equal(block.pressure_kpa, pressure)
    np.testing.assert_array_equal(block.log_time_ns, np.round(time_s * 1e9).astype(np.int64))
    np.testing.assert_array_equal(block.temperature_c, np.full((6, 1), 31.5, np.float32))
    assert layout.temperature_names == ("temperature_0",) and layout.sample_rate_hz == 100.0
    assert labels[0].class_name == "affection"


def test_csv_without_grid_is_one_problem(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "t.csv").write_text("time_s,a,b\n0,1,2\n0.1,1,2\n")
    save_manifest(src, [{"file": "t.csv", "label": "neutral", "subject": "a"}])
    report = import_dataset(src, tmp_path / "out")
    assert report.imported == 0 and len(report.problems) == 1 and "--grid" in report.problems[0]


# -- label maps --


def test_label_map_maps_and_counts_exclusions(tmp_path: Path) -> None:
    src = tmp_path / "src"
    rows = []
    for i, gesture in enumerate(["Punch", "Stroke", "Squeeze", "Squeeze", "hug", "Squeeze"]):
        save_npz(src / f"{i}.npz", seed=i)
        rows.append({"file": f"{i}.npz", "label": gesture, "subject": f"d{i % 2}"})
    save_manifest(src, rows)
    label_map = tmp_path / "map.json"
    label_map.write_text(json.dumps({"Punch": "stress", "Stroke": "comfort", "hug": "affection", "Squeeze": None}))
    result = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "out"), "--label-map", str(label_map)])
    assert result.exit_code == 0, result.output
    assert "excluded by the label map: 3 (Squeeze 3)" in result.stdout
    report = json.loads((tmp_path / "out" / "import.json").read_text())
    assert report["imported"] == 3 and report["excluded"] == 3 and report["excluded_by_label"] == {"Squeeze": 3}
    _, out_rows = read_manifest(tmp_path / "out" / "manifest.csv")
    assert [(r["label"], r["source_label"]) for r in out_rows] == [("stress", "Punch"), ("comfort", "Stroke"), ("affection", "hug")]
    assert sorted(p.name for p in (tmp_path / "out" / "sessions").iterdir()) == ["0.mcap", "1.mcap", "4.mcap"]


def test_label_map_with_a_single_class_is_refused(tmp_path: Path) -> None:
    # the map's targets are the class set (your own classes); one class is nothing to tell apart
    src = tmp_path / "src"
    save_npz(src / "a.npz")
    save_manifest(src, [{"file": "a.npz", "label": "Punch", "subject": "x"}])
    (src / "label_map.json").write_text(json.dumps({"Punch": "anger"}))
    result = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "out")])
    assert result.exit_code == 1
    assert "1 class(es) (anger)" in result.stderr and "Traceback" not in result.output


# -- bad input --


def test_bad_captures_one_line_each_rest_imported(tmp_path: Path) -> None:
    src = tmp_path / "src"
    save_npz(src / "good.npz")
    save_npz(src / "good2.npz", seed=9)
    save_npz(src / "wobble.npz", seed=8)
    arrays = save_npz(src / "nan.npz")
    arrays["pressure"][4, 1, 2] = np.nan
    np.savez(src / "nan.npz", **arrays)
    np.savez(src / "shape.npz", pressure=np.zeros((10, 3, 3), np.float32), time_s=np.arange(9) / 10)
    np.savez(src / "temp.npz", pressure=np.zeros((10, 3, 3), np.float32), time_s=np.arange(10) / 10, temperature=np.zeros((8, 2)))
    np.savez(src / "flat.npz", pressure=np.zeros((10, 9), np.float32), time_s=np.arange(10) / 10)
    times = np.arange(10) / 10
    times[6] = times[3]
    np.savez(src / "time.npz", pressure=np.zeros((10, 3, 3), np.float32), time_s=times)
    (src / "junk.npz").write_bytes(b"not a zip")
    save_manifest(src, [
        {"file": "good.npz", "label": "comfort", "subject": "a"},
        {"file": "missing.npz", "label": "comfort", "subject": "a"},
        {"file": "nan.npz", "label": "comfort", "subject": "a"},
        {"file": "shape.npz", "label": "comfort", "subject": "a"},
        {"file": "temp.npz", "label": "comfort", "subject": "a"},
        {"file": "flat.npz", "label": "comfort", "subject": "a"},
        {"file": "time.npz", "label": "comfort", "subject": "a"},
        {"file": "junk.npz", "label": "comfort", "subject": "a"},
        {"file": "wobble.npz", "label": "Wobble", "subject": "b"},
        {"file": "good2.npz", "label": "neutral", "subject": "b"},
        {"file": "good.npz", "label": "stress", "subject": "a"},
    ])
    before = tree_digest(src)
    result = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "out")])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    expected = [
        ("missing.npz", "not found"),
        ("nan.npz", "NaN"),
        ("shape.npz", "time_s has shape"),
        ("temp.npz", "temperature must be"),
        ("flat.npz", "pressure must be (T, rows, cols)"),
        ("time.npz", "not strictly increasing (frame 6: 0.3 s after 0.5 s)"),
        ("junk.npz", "not a readable .npz"),
        ("wobble.npz", "'Wobble'"),
        ("line 12", "good.npz is listed twice"),
    ]
    assert len(errors) == len(expected), result.stderr
    for line, (name, words) in zip(errors, expected):
        assert name in line and words in line, line
    assert "imported 2 capture(s)" in result.stdout
    _, rows = read_manifest(tmp_path / "out" / "manifest.csv")
    assert [r["file"] for r in rows] == ["sessions/good.mcap", "sessions/good2.mcap"]
    assert tree_digest(src) == before  # the input is never modified
    assert not [p for p in (tmp_path / "out").rglob("*") if p.name.endswith((".part", ".etouch-tmp"))]


def test_malformed_manifest_row_is_one_problem(tmp_path: Path) -> None:
    src = tmp_path / "src"
    save_npz(src / "a.npz")
    save_npz(src / "b.npz", seed=1)
    (src / "manifest.csv").write_text("file,label,subject\na.npz,neutral,x\n\nbroken.npz,neutral\nb.npz,stress,y\nb.npz,stress,y\n")
    report = import_dataset(src, tmp_path / "out")
    assert report.imported == 2
    assert report.problems == [
        f"{src / 'manifest.csv'}: line 4 has a different number of cells than the header",
        f"{src / 'manifest.csv'}: line 6: b.npz is listed twice; imported once",
    ]


def test_missing_manifest_and_missing_columns(tmp_path: Path) -> None:
    (tmp_path / "src").mkdir()
    result = runner.invoke(app, ["import", str(tmp_path / "src"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 1 and "no manifest" in result.stderr
    (tmp_path / "src" / "manifest.csv").write_text("file,label\na.npz,comfort\n")
    result = runner.invoke(app, ["import", str(tmp_path / "src"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 1 and "lacks column(s) subject" in result.stderr


@pytest.mark.parametrize(
    ("args", "words"),
    [(["--rate-hz", "0"], "Invalid value for '--rate-hz': must be a positive number"),
     (["--rate-hz", "nan"], "Invalid value for '--rate-hz': must be a positive number"),
     (["--pressure-full-scale", "-1"], "Invalid value for '--pressure-full-scale': must be a positive number"),
     (["--grid", "19by27"], "is not ROWSxCOLS")],
)
def test_bad_options_are_usage_errors(tmp_path: Path, args: list[str], words: str) -> None:
    """A malformed option value is wrong usage: exit 2 (README), named by the option."""
    save_npz(tmp_path / "src" / "a.npz")
    save_manifest(tmp_path / "src", [{"file": "a.npz", "label": "neutral", "subject": "x"}])
    result = runner.invoke(app, ["import", str(tmp_path / "src"), "-o", str(tmp_path / "out"), *args])
    assert result.exit_code == 2 and words in " ".join(result.stderr.replace("│", " ").split()), result.stderr
    assert "Traceback" not in result.output and not (tmp_path / "out").exists()


def test_bad_meta_is_one_problem(tmp_path: Path) -> None:
    src = tmp_path / "src"
    save_npz(src / "a.npz", meta=json.dumps({"sample_rate_hz": "fast"}))
    save_npz(src / "b.npz", meta="{not json")
    save_npz(src / "c.npz", meta=json.dumps({"pressure_full_scale": 255, "sensor": "s"}))
    save_manifest(src, [{"file": f, "label": "neutral", "subject": "x"} for f in ("a.npz", "b.npz", "c.npz")])
    report = import_dataset(src, tmp_path / "out")
    assert report.imported == 1 and len(report.problems) == 2
    assert "meta sample_rate_hz is 'fast'" in report.problems[0] and "meta: not valid JSON" in report.problems[1]
    _, layout, _, _ = read_session(tmp_path / "out" / "sessions" / "c.mcap")
    assert layout.pressure_full_scale == 255 and layout.sensor_model == "s"


def test_output_onto_the_dataset_is_refused(tmp_path: Path) -> None:
    save_npz(tmp_path / "a.npz")
    save_manifest(tmp_path, [{"file": "a.npz", "label": "neutral", "subject": "x"}])
    before = tree_digest(tmp_path)
    result = runner.invoke(app, ["import", str(tmp_path), "-o", str(tmp_path)])
    assert result.exit_code == 1 and "the dataset itself" in result.stderr
    assert tree_digest(tmp_path) == before


def test_synthetic_manifest_columns_kept_in_order(tmp_path: Path) -> None:
    src = tmp_path / "src"
    save_npz(src / "a.npz")
    save_manifest(src, [{"note": "n1", "split": "train", "file": "a.npz", "seed": "7", "label": "neutral", "subject": "x"}])
    import_dataset(src, tmp_path / "out")
    columns, rows = read_manifest(tmp_path / "out" / "manifest.csv")
    assert columns == ["file", "label", "subject", "seed", "split", "note", "source_file", "source_label"]
    assert rows[0]["seed"] == "7" and rows[0]["split"] == "train" and rows[0]["note"] == "n1"


# -- the development set --


@pytest.mark.shared_data("real-dev/mdethmers")
@pytest.mark.slow
def test_real_dev_set_imports(tmp_path: Path) -> None:
    report = import_dataset(REAL_DEV, tmp_path / "out")
    _, source_rows = read_manifest(REAL_DEV / "manifest.csv")
    label_map = json.loads((REAL_DEV / "label_map.json").read_text())
    excluded = sum(1 for r in source_rows if label_map.get(r["label"], "x") is None)
    assert report.problems == []
    assert report.excluded_count == excluded > 0
    assert report.imported == len(source_rows) - excluded
    assert report.grids == {"19x27": report.imported}
    _, rows = read_manifest(tmp_path / "out" / "manifest.csv")
    first = next(r for r in source_rows if label_map.get(r["label"]))
    with np.load(REAL_DEV / first["file"]) as npz:
        pressure, time_s = npz["pressure"], npz["time_s"]
    block, layout, labels, _ = read_session(tmp_path / "out" / rows[0]["file"])
    np.testing.assert_array_equal(block.pressure_kpa, pressure)
    np.testing.assert_array_equal(block.log_time_ns, np.round(time_s * 1e9).astype(np.int64))
    assert layout.pressure_unit == "raw" and labels[0].gesture == first["label"]
    assert {r["subject"] for r in rows} <= {r["subject"] for r in source_rows}
