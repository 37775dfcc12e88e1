"""The recorded pressure scale of an uncalibrated recording: written beside the layout, read back
into `SkinLayout.pressure_peak`; files without it read as before (0: none recorded)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import make_block, write_session

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import SkinLayout, recording_peak
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter

RAW = SkinLayout(rows=4, cols=4, sample_rate_hz=200.0, sensor_model="adc", pressure_unit="raw")


def _layout(path):
    with SessionReader(path) as reader:
        return reader.layout(), reader.metadata()


def test_a_recorded_peak_is_written_with_the_layout_and_read_back(tmp_path) -> None:
    path = write_session(tmp_path / "a.mcap", make_block(50, layout=RAW), layout=replace(RAW, pressure_peak=123.5))
    layout, meta = _layout(path)
    assert layout.pressure_peak == 123.5 and layout.pressure_uncalibrated
    assert float(meta[wk.METADATA_PRESSURE_SCALE]["peak"]) == 123.5


def test_a_file_without_the_record_reads_as_no_peak(tmp_path) -> None:
    layout, meta = _layout(write_session(tmp_path / "old.mcap", make_block(50, layout=RAW), layout=RAW))
    assert layout == RAW and layout.pressure_peak == 0.0 and wk.METADATA_PRESSURE_SCALE not in meta


def test_a_streamed_import_records_the_peak_after_the_frames_once(tmp_path) -> None:
    block = make_block(50, layout=RAW)
    with SessionWriter(tmp_path / "s.mcap") as w:
        w.write_layout(RAW, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
        w.write_pressure_peak(42.0)
        assert w.layout is not None and w.layout.pressure_peak == 42.0
        with pytest.raises(InvalidDataError, match="already recorded"):
            w.write_pressure_peak(43.0)
    assert _layout(tmp_path / "s.mcap")[0].pressure_peak == 42.0


@pytest.mark.parametrize("value", ["nan", "-1", "0", "lots"])
def test_a_bad_recorded_peak_is_one_line_naming_the_file(tmp_path, value) -> None:
    block = make_block(20, layout=RAW)
    path = tmp_path / "bad.mcap"
    with SessionWriter(path) as w:
        w.write_metadata(wk.METADATA_PRESSURE_SCALE, {"peak": value})
        w.write_layout(RAW, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
    with SessionReader(path) as reader, pytest.raises(InvalidDataError, match=rf"{path.name}.*{wk.METADATA_PRESSURE_SCALE}"):
        reader.layout()


def test_the_recording_peak_ignores_a_glitch_and_not_how_much_is_touch() -> None:
    rest = np.full(2000, 1.0)  # 10 s of rest at 200 Hz
    rest[100] = 500.0  # one glitching frame
    rest[1000:1040] = 60.0  # one 0.2-s touch: 2 % of the recording
    assert recording_peak(rest, rate_hz=200.0) == 60.0
    assert np.quantile(rest, 0.95) == 1.0  # a quantile would sit in the rest
    assert recording_peak(np.array([3.0, 9.0, 8.0, 2.0]), rate_hz=10.0) == 8.0  # held 2 frames at 10 Hz
    assert recording_peak(np.array([7.0]), rate_hz=10.0) == 7.0 and recording_peak(np.zeros(0), rate_hz=10.0) == 0.0
