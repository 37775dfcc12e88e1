"""`info` shows an uncalibrated recording's pressure peak recorded at import (`pressure_scale`,
`SkinLayout.pressure_peak`) and the scaling rule it implies, in the text and in --json."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from conftest import make_block, write_session
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.model import SkinLayout

RAW = SkinLayout(rows=4, cols=4, sample_rate_hz=200.0, sensor_model="adc", pressure_unit="raw")
runner = CliRunner()


def _info(path: Path) -> tuple[str, dict]:
    text = runner.invoke(app, ["info", str(path)])
    assert text.exit_code == 0, text.output
    js = runner.invoke(app, ["info", "--json", str(path)])
    assert js.exit_code == 0, js.output
    (entry,) = json.loads(js.stdout)
    return " ".join(text.stdout.split()), entry["layout"]  # the console may wrap a long line


def test_a_recorded_peak_is_shown_with_its_rule(tmp_path: Path) -> None:
    path = write_session(tmp_path / "peak.mcap", make_block(50, layout=RAW), layout=replace(RAW, pressure_peak=1234.5))
    text, layout = _info(path)
    assert layout["pressure_peak"] == 1234.5 and layout["pressure_uncalibrated"] is True
    assert "pressure peak 1234.5 raw, recorded at import: one gain for the whole recording" in text


def test_without_a_recorded_peak_info_says_the_running_peak_scales_it(tmp_path: Path) -> None:
    text, layout = _info(write_session(tmp_path / "old.mcap", make_block(50, layout=RAW), layout=RAW))
    assert layout["pressure_peak"] is None and layout["pressure_uncalibrated"] is True
    assert "no peak recorded: scaled by its running peak" in text


def test_calibrated_pressure_has_no_scaling_line(session_file: Path) -> None:
    text, layout = _info(session_file)
    assert layout["pressure_peak"] is None and layout["pressure_uncalibrated"] is False
    assert "pressure peak" not in text and "running peak" not in text
