"""`export SESSIONS... --frames --parquet OUT` and `--frames --npz OUT`: read back and compared
with the sessions, frame for frame (real files, the real writer and reader)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.model import SkinLayout, TouchLabel
from etouch_tools.session.reader import SessionReader

from conftest import START_NS, make_block, write_session

runner = CliRunner()
PERIOD_NS = 5_000_000


@pytest.fixture
def sessions(tmp_path) -> list[Path]:
    """Two sessions: labelled segments with a gap between them, and one without labels."""
    a_block = make_block(900, seed=1)
    labels = [TouchLabel("comfort", START_NS, START_NS + 300 * PERIOD_NS), TouchLabel("stress", START_NS + 400 * PERIOD_NS,
                                                                                      START_NS + 900 * PERIOD_NS)]
    a = write_session(tmp_path / "a.mcap", a_block, labels=labels)
    b = write_session(tmp_path / "b.mcap", make_block(500, seed=2, start_ns=START_NS + 10**12))
    return [a, b]


def _expected(path: Path):
    with SessionReader(path) as r:
        block, labels = r.read_frames(), r.labels()
    truth = []
    for t in block.log_time_ns.tolist():  # an independent reading of "the label covering t"
        hit = [lb.class_name for lb in labels if lb.start_time_ns <= t < lb.end_time_ns]
        truth.append(hit[0] if hit else None)
    return block, truth


def test_parquet_has_one_row_per_frame_equal_to_the_session(tmp_path, sessions) -> None:
    pq = pytest.importorskip("pyarrow.parquet", reason="Parquet needs the [fleet] extra")
    out = tmp_path / "frames.parquet"
    res = runner.invoke(app, ["export", *map(str, sessions), "--frames", "--parquet", str(out)])
    assert res.exit_code == 0, res.output
    assert f"{out}: 1400 frames (12x12 taxels, 24 temperature, 24 electrostatic) from 2 session(s)" in " ".join(res.stdout.split())
    table = pq.read_table(out)
    field = table.schema.field("pressure_kpa")
    assert field.type.list_size == 144 and field.metadata == {b"rows": b"12", b"cols": b"12"}
    at = 0
    for path in sessions:
        block, truth = _expected(path)
        part = table.slice(at, len(block))
        at += len(block)
        assert set(part["session_id"].to_pylist()) == {path.stem} and set(part["source_file"].to_pylist()) == {path.name}
        assert part["frame"].to_pylist() == list(range(len(block)))
        np.testing.assert_array_equal(part["log_time_ns"].to_numpy(), block.log_time_ns)
        np.testing.assert_array_equal(part["time"].cast("int64").to_numpy(), block.log_time_ns)
        np.testing.assert_array_equal(part["t_s"].to_numpy(), (block.log_time_ns - block.log_time_ns[0]) / 1e9)
        np.testing.assert_array_equal(part["sequence"].to_numpy(), block.sequence)
        pressure = np.stack(part["pressure_kpa"].to_numpy(zero_copy_only=False)).reshape(-1, 12, 12)
        assert pressure.tobytes() == block.pressure_kpa.tobytes()
        assert np.stack(part["temperature_c"].to_numpy(zero_copy_only=False)).tobytes() == block.temperature_c.tobytes()
        assert np.stack(part["electrostatic"].to_numpy(zero_copy_only=False)).tobytes() == block.electrostatic.tobytes()
        assert part["truth"].to_pylist() == truth
    assert at == table.num_rows == 1400
    assert _expected(sessions[0])[1].count(None) == 100  # the gap between the labels is unlabelled


def test_npz_holds_the_arrays_and_the_label_and_time_vectors(tmp_path, sessions) -> None:
    out = tmp_path / "frames.npz"
    res = runner.invoke(app, ["export", *map(str, sessions), "--frames", "--npz", str(out)])
    assert res.exit_code == 0, res.output
    with np.load(out) as z:
        data = {k: z[k] for k in z.files}
    assert data["pressure_kpa"].shape == (1400, 12, 12) and data["pressure_kpa"].dtype == np.float32
    assert list(data["class_names"]) == ["stress", "neutral", "comfort", "affection"]
    assert list(data["session_ids"]) == ["a", "b"] and list(data["source_files"]) == ["a.mcap", "b.mcap"]
    at = 0
    for index, path in enumerate(sessions):
        block, truth = _expected(path)
        j = slice(at, at + len(block))
        at += len(block)
        assert (data["session"][j] == index).all()
        assert data["pressure_kpa"][j].tobytes() == block.pressure_kpa.tobytes()
        assert data["temperature_c"][j].tobytes() == block.temperature_c.tobytes()
        assert data["electrostatic"][j].tobytes() == block.electrostatic.tobytes()
        np.testing.assert_array_equal(data["log_time_ns"][j], block.log_time_ns)
        np.testing.assert_array_equal(data["sequence"][j], block.sequence)
        np.testing.assert_array_equal(data["frame"][j], np.arange(len(block)))
        names = [None if i < 0 else str(data["class_names"][i]) for i in data["truth"][j]]
        assert names == truth


def test_sessions_of_different_skins_and_bad_options_are_one_line(tmp_path, sessions) -> None:
    small = SkinLayout(rows=4, cols=4, sample_rate_hz=200.0, sensor_model="tiny")
    other = write_session(tmp_path / "tiny.mcap", make_block(50, layout=small), layout=small)
    for fmt in ("npz", "parquet"):  # the Parquet export fails half-way, with a row group written already
        out = tmp_path / f"mixed.{fmt}"
        res = runner.invoke(app, ["export", str(sessions[0]), str(other), "--frames", f"--{fmt}", str(out)])
        assert res.exit_code == 1 and "export them separately" in res.stderr and len(res.stderr.strip().splitlines()) == 1
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "b.mcap", "tiny.mcap"]  # no output, no temporary
    for args, message in ((["--frames", "--csv", "x.csv"], "no CSV"), (["--frames"], "exactly one of --parquet"),
                          (["--npz", "x.npz"], "add --frames")):
        res = runner.invoke(app, ["export", str(sessions[0]), *args])
        assert res.exit_code == 1 and message in res.stderr, res.output


def test_an_existing_output_is_left_alone(tmp_path, sessions) -> None:
    out = tmp_path / "frames.npz"
    out.write_bytes(b"mine")
    res = runner.invoke(app, ["export", str(sessions[0]), "--frames", "--npz", str(out)])
    assert res.exit_code == 1 and "exists" in res.stderr
    assert out.read_bytes() == b"mine"
