"""`import` records an uncalibrated recording's peak once, over the whole recording (captures and
logs alike); `dataset` cuts segments that carry it and warns only about files without one."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from typer.testing import CliRunner
from conftest import make_block, write_session
from foreign_bags import write_multiarray_bag

from etouch_tools.cli import app
from etouch_tools.ingest import ImportOptions, import_dataset
from etouch_tools.ingest.bagimport import BagImportOptions, import_bag
from etouch_tools.ingest.cutting import cut_dataset
from etouch_tools.session.model import SkinLayout, TouchLabel, recording_peak
from etouch_tools.session.reader import SessionReader


def _layout(path) -> SkinLayout:
    with SessionReader(path) as reader:
        return reader.layout()


def _frame_peaks(pressure: np.ndarray) -> np.ndarray:
    return np.asarray(pressure, np.float64).reshape(len(pressure), -1).max(axis=1)


def test_capture_import_records_the_whole_captures_peak_and_reads_it_back(tmp_path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    a = {"pressure": np.random.default_rng(0).integers(0, 256, size=(40, 5, 7)).astype(np.float32),
         "time_s": np.arange(40) / 10.0}
    np.savez(src / "a.npz", **a)
    (src / "manifest.csv").write_text("file,label,subject\na.npz,comfort,s1\n")
    assert not import_dataset(src, tmp_path / "raw").problems
    layout = _layout(tmp_path / "raw" / "sessions" / "a.mcap")
    assert layout.pressure_uncalibrated
    assert layout.pressure_peak == recording_peak(_frame_peaks(a["pressure"]), rate_hz=10.0) > 0
    for key, options in (("fs", ImportOptions(pressure_full_scale=255.0)), ("kpa", ImportOptions(pressure_unit="kPa"))):
        assert not import_dataset(src, tmp_path / key, options=options).problems
        assert _layout(tmp_path / key / "sessions" / "a.mcap").pressure_peak == 0.0  # calibrated: none needed


def test_log_import_records_the_peak_of_each_written_session(tmp_path) -> None:
    values = write_multiarray_bag(tmp_path / "bag", n=300, rows=4, cols=4, rate_hz=100.0)
    values[150] = values.max() * 10  # a one-frame glitch does not set the scale
    write_multiarray_bag(tmp_path / "glitch", n=300, rows=4, cols=4, rate_hz=100.0, values=values)
    report = import_bag(tmp_path / "glitch", tmp_path / "out", BagImportOptions(topic="/skin/pressure"))
    layout = _layout(report.sessions[0])
    assert layout.pressure_peak == recording_peak(_frame_peaks(values), rate_hz=100.0) < values.max()
    report = import_bag(tmp_path / "glitch", tmp_path / "split", BagImportOptions(topic="/skin/pressure", split_s=1.5))
    peaks = [_layout(p).pressure_peak for p in report.sessions]
    assert peaks == [recording_peak(_frame_peaks(values[a:b]), rate_hz=100.0) for a, b in ((0, 150), (150, 300))]
    report = import_bag(tmp_path / "bag", tmp_path / "kpa", BagImportOptions(topic="/skin/pressure", pressure_unit="kPa"))
    assert _layout(report.sessions[0]).pressure_peak == 0.0


def _labelled(path, layout: SkinLayout):
    block = make_block(600, layout=layout)
    t0 = int(block.log_time_ns[0])
    labels = [TouchLabel("comfort", t0 + 500_000_000, t0 + 1_500_000_000), TouchLabel("stress", t0 + 2_000_000_000, t0 + 2_900_000_000)]
    return write_session(path, block, layout=layout, labels=labels)


def test_cut_segments_carry_the_parents_peak_and_dataset_warns_only_without_one(tmp_path) -> None:
    raw = SkinLayout(rows=4, cols=4, sample_rate_hz=200.0, sensor_model="adc", pressure_unit="raw")
    recorded = _labelled(tmp_path / "recorded.mcap", replace(raw, pressure_peak=77.0))
    older = _labelled(tmp_path / "older.mcap", raw)
    report = cut_dataset([recorded], tmp_path / "ds")
    assert report.segments == 2 and report.uncalibrated == []
    assert {_layout(p).pressure_peak for p in (tmp_path / "ds" / "sessions").glob("*.mcap")} == {77.0}
    report = cut_dataset([recorded, older], tmp_path / "both")
    assert report.uncalibrated == [str(older)]


def test_dataset_names_once_the_files_without_a_recorded_peak(tmp_path) -> None:
    raw = SkinLayout(rows=4, cols=4, sample_rate_hz=200.0, sensor_model="adc", pressure_unit="raw")
    older = _labelled(tmp_path / "older.mcap", raw)
    recorded = _labelled(tmp_path / "recorded.mcap", replace(raw, pressure_peak=77.0))
    result = CliRunner().invoke(app, ["dataset", str(older), str(recorded), "-o", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if "uncalibrated" in line]
    assert len(warnings) == 1 and str(older) in warnings[0] and str(recorded) not in warnings[0]
    assert "no peak was recorded at import" in warnings[0] and "--pressure-full-scale" in warnings[0]
