"""One scaling rule for uncalibrated pressure: with the peak recorded at import, a whole file
(classify) and every segment cut from it (train) get the same gain, so the same steps get the
same features; files without a recorded peak keep the running-peak rule, and the note says which."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from conftest import make_block, write_session

from etouch_tools.ingest.cutting import cut_dataset
from etouch_tools.session.model import SkinLayout, TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn.features import PRESSURE, Normalisation, Preprocessor

STEP_NS = 5_000_000  # one frame per step at 200 Hz: the steps of a segment are steps of its parent
RAW = SkinLayout(rows=12, cols=12, sample_rate_hz=200.0, sensor_model="adc", pressure_unit="raw")
NORM = Normalisation(pressure_floor_kpa=0.0, pressure_scale_kpa=60.0, pressure_knee_kpa=0.0, temperature_lo_c=0.0,
                     temperature_hi_c=1.0, electrostatic_lo=0.0, electrostatic_hi=1.0, pressure_typical_peak_kpa=30.0)
SEGMENT_S = (1.0, 2.0)


def _parent(path, layout: SkinLayout):
    block = make_block(800, layout=layout)
    block.pressure_kpa[:] *= np.linspace(0.2, 3.0, len(block))[:, None, None]  # touch grows: the running peak moves
    t0 = int(block.log_time_ns[0])
    label = TouchLabel("comfort", t0 + int(SEGMENT_S[0] * 1e9), t0 + int(SEGMENT_S[1] * 1e9))
    return write_session(path, block, layout=layout, labels=[label])


def _features(path):
    with SessionReader(path) as reader:
        prep = Preprocessor(reader.layout(), STEP_NS, 1, NORM, model_modalities=(False, False))
        features, _ = prep.features(reader.read_frames())
    return features, [str(n) for n in prep.notes]


def _whole_and_segment(tmp_path, layout: SkinLayout):
    parent = _parent(tmp_path / "parent.mcap", layout)
    cut_dataset([parent], tmp_path / "ds")
    (segment,) = (tmp_path / "ds" / "sessions").glob("*.mcap")
    whole, notes = _features(parent)
    piece, piece_notes = _features(segment)
    first = int(round(SEGMENT_S[0] * 1e9 / STEP_NS))
    return whole[first:first + len(piece)], piece, notes, piece_notes


def test_a_cut_segment_and_the_whole_file_get_the_same_features_with_a_recorded_peak(tmp_path) -> None:
    with SessionReader(_parent(tmp_path / "p.mcap", RAW)) as reader:
        frames = reader.read_frames()
    peak = float(frames.pressure_kpa.max())
    whole, piece, notes, piece_notes = _whole_and_segment(tmp_path, replace(RAW, pressure_peak=peak))
    assert len(piece) == 200
    np.testing.assert_allclose(piece[:, PRESSURE], whole[:, PRESSURE], rtol=1e-5, atol=1e-6)
    assert piece[:, PRESSURE].max() > 0.1  # the comparison is not of empty features
    assert any("peak recorded at import" in n and "one gain for the whole file" in n for n in notes)
    assert notes == piece_notes


def test_without_a_recorded_peak_the_running_peak_rule_stays_and_says_so(tmp_path) -> None:
    whole, piece, notes, _ = _whole_and_segment(tmp_path, RAW)
    assert any("no peak recorded at import" in n and "running peak" in n for n in notes)
    # each segment by its own running peak, the file by its own: the mismatch the recorded peak removes
    assert not np.allclose(piece[:, PRESSURE], whole[:, PRESSURE], rtol=1e-3)
    with SessionReader(tmp_path / "parent.mcap") as reader:
        frames = reader.read_frames()
    raw = Preprocessor(RAW, STEP_NS, 1, None, uncalibrated_peak_kpa=30.0).raw_features(frames)[0]
    running = np.maximum.accumulate(frames.pressure_kpa.reshape(len(frames), -1).max(axis=1))
    expected = frames.pressure_kpa.reshape(len(frames), -1) * (30.0 / running)[:, None]  # as before this change
    np.testing.assert_allclose(raw[:, PRESSURE], expected[:len(raw)], rtol=1e-5)
