"""Raw sensors as they are (issue 21, item 3): --tare-s, --invert, the units list, checks on the
imported values, and topics given twice."""

from __future__ import annotations

import re

import numpy as np
import pytest
from foreign_bags import write_multiarray_bag
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.ingest.shaping import PressureShaper, PressureShaping
from etouch_tools.session.reader import SessionReader

runner = CliRunner()
REST, PRESSED = -1100.0, -1670.0


def raw_offset_values(n: int = 600, taxels: int = 16, *, seed: int = 4) -> np.ndarray:
    """The issue's sensor: rest near -1100 (a different offset per taxel), presses fall to -1670."""
    rng = np.random.default_rng(seed)
    values = REST + rng.uniform(-20, 20, taxels) + rng.normal(0, 2, (n, taxels))
    for start in (200, 400):  # two presses of 1 s on half the taxels
        values[start:start + 100, : taxels // 2] += PRESSED - REST
    return values.astype(np.float32)


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line(text: str) -> str:
    return " ".join(text.split())


def test_raw_offset_without_options_warns_and_names_them(tmp_path):
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, values=raw_offset_values())
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure")
    assert result.exit_code == 0, result.output
    text = one_line(result.output)
    assert "does not look like pressure: 100 % of the values are negative" in text
    assert re.search(r"the rest level is -1(0[89]|1[01])\d raw, far from zero \(values -1[67]\d\d to -10\d\d\)", text), text
    assert "--tare-s S" in text and "--invert" in text


def test_tare_and_invert_give_a_sensible_pressure(tmp_path):
    values = raw_offset_values()
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, values=values)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure", "--tare-s", "1",
                 "--invert")
    assert result.exit_code == 0, result.output
    assert "does not look like pressure" not in result.output
    assert "pressure tared" in one_line(result.output)
    with SessionReader(tmp_path / "out" / "bag.mcap") as reader:
        pressure = reader.read_frames().pressure_kpa.reshape(len(values), -1)
        meta = reader.metadata_json("session")
    expected = -(values - np.median(values[:100], axis=0))  # the rest level: the first second's median
    np.testing.assert_allclose(pressure, expected, atol=1e-3)
    assert abs(np.median(pressure[:200])) < 3  # at rest: about zero
    assert np.median(pressure[250, :8]) == pytest.approx(REST - PRESSED, abs=30)  # a press: +570
    assert float(meta["tare_s"]) == 1.0 and str(meta["inverted"]).lower() == "true"


def test_tare_alone_on_an_inverted_sensor_still_points_at_invert(tmp_path):
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, values=raw_offset_values())
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure", "--tare-s", "1")
    text = one_line(result.output)
    assert result.exit_code == 0 and "of the values are negative" in text and "--invert" in text
    assert "--tare-s S" not in text  # already given


@pytest.mark.parametrize("extra, code, message", [
    (["--pressure-full-scale", "-5"], 2, "Invalid value for '--pressure-full-scale': must be a positive number; got -5"),
    (["--pressure-full-scale", "0"], 2, "'--pressure-full-scale': must be a positive number"),
    (["--pressure-unit", "furlongs"], 2, "'--pressure-unit': 'furlongs' is not a known unit; use one of kPa, Pa"),
    (["--tare-s", "0"], 2, "Invalid value for '--tare-s': must be a positive number"),
    (["--temperature-topic", "/skin/pressure"], 1, "--temperature-topic /skin/pressure is also given as --topic"),
    (["--temperature-topic", "/t", "--proximity-topic", "/t:x"], 1, "--proximity-topic /t is also given as --temperature-topic"),
])
@pytest.mark.slow
def test_bad_values_are_refused_before_anything_is_written(tmp_path, extra, code, message):
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, n=20)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure", *extra)
    assert result.exit_code == code and message in one_line(result.output.replace("│", " ")), result.output
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_the_library_refuses_the_same_values():
    """Library callers (no CLI) get the domain error, one line."""
    from etouch_tools.errors import InvalidDataError

    for shaping, message in ((PressureShaping(full_scale=-5.0), "--pressure-full-scale must be a positive number (> 0)"),
                             (PressureShaping(unit="psx"), "not a known unit"), (PressureShaping(tare_s=float("nan")), "--tare-s")):
        with pytest.raises(InvalidDataError, match=re.escape(message)):
            shaping.check()


def test_psi_is_converted_to_kpa_in_values_and_full_scale(tmp_path):
    values = np.abs(raw_offset_values(n=50)) / 100
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, values=values)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure",
                 "--pressure-unit", "PSI", "--pressure-full-scale", "30")
    assert result.exit_code == 0, result.output
    with SessionReader(tmp_path / "out" / "bag.mcap") as reader:
        layout, block = reader.layout(), reader.read_frames()
    assert layout.pressure_unit == "kPa" and layout.pressure_full_scale == pytest.approx(30 * 6.894757, rel=1e-5)
    np.testing.assert_allclose(block.pressure_kpa.reshape(50, -1), values * 6.894757, rtol=1e-5)


def test_captures_are_shaped_and_checked_too(tmp_path):
    ds = tmp_path / "ds"
    ds.mkdir()
    values = raw_offset_values(n=600).reshape(600, 4, 4)
    for name in ("a", "b"):
        np.savez(ds / f"{name}.npz", pressure=values, time_s=np.arange(600) / 100)
    (ds / "manifest.csv").write_text("file,label,subject\na.npz,,s1\nb.npz,,s1\n")
    result = run("import", ds, "-o", tmp_path / "plain")
    assert result.exit_code == 0 and "2 captures do not look like pressure" in one_line(result.output), result.output
    result = run("import", ds, "-o", tmp_path / "shaped", "--tare-s", "1", "--invert")
    assert result.exit_code == 0 and "does not look like pressure" not in result.output, result.output
    with SessionReader(tmp_path / "shaped" / "sessions" / "a.mcap") as reader:
        pressure = reader.read_frames().pressure_kpa
    assert abs(np.median(pressure[:200])) < 3 and np.median(pressure[250, 0]) > 500


def test_a_recording_shorter_than_the_tare_window_uses_all_of_it():
    shaper = PressureShaper(PressureShaping(tare_s=10.0))
    times = np.arange(100, dtype=np.int64) * 10_000_000  # 1 s
    assert shaper.feed(times, np.full((100, 2), 7.0, np.float32)) == []  # held until the window is complete
    (t, v), = shaper.flush()
    assert np.all(v == 0) and shaper.tare_short and "shorter" in shaper.notes("raw")[0]


def test_a_clean_pressure_gets_no_note():
    shaper = PressureShaper(PressureShaping())
    x = np.zeros((500, 4), np.float32)
    x[100:200] = 40.0
    shaper.feed(np.arange(500, dtype=np.int64) * 10_000_000, x)
    assert shaper.notes("kPa") == []


def test_per_recording_normalisation_is_said_on_import_and_classify(tmp_path):
    """A note that changes the result is on the console, not only in --report."""
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, values=raw_offset_values())
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure", "--tare-s", "1", "--invert")
    assert "without a full scale: classify, train and evaluate normalise it per recording" in one_line(result.output)
    result = run("classify", tmp_path / "out" / "bag.mcap", "--out-dir", tmp_path / "classified")
    assert result.exit_code == 0, result.output
    assert "normalised per recording" in one_line(result.output)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "scaled", "--topic", "/skin/pressure", "--tare-s", "1",
                 "--invert", "--pressure-full-scale", "600")
    assert "normalise it per recording" not in one_line(result.output)


def test_a_huge_capture_meta_is_one_problem_not_copied_into_the_session(tmp_path):
    import json

    ds = tmp_path / "ds"
    ds.mkdir()
    np.savez(ds / "a.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 100,
             meta=json.dumps({"note": "x" * 5_000_000}))
    np.savez(ds / "b.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 100)
    (ds / "manifest.csv").write_text("file,label,subject\na.npz,,s\nb.npz,,s\n")
    result = run("import", ds, "-o", tmp_path / "out")
    assert result.exit_code == 1 and "meta is 5000012 characters of JSON; at most 65536" in one_line(result.output)
    assert len(result.output) < 2000 and sorted(p.name for p in (tmp_path / "out" / "sessions").iterdir()) == ["b.mcap"]
