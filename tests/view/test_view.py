"""The Rerun view: .rrd files read back with rerun.chunk.RrdReader and checked value by value."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.view import entities as ent
from etouch_tools.view import export_rrd
from view_sessions import STEP_NS, rrd_column, rrd_static, write_view_session

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

ALL_ENTITIES = {
    ent.PRESSURE, ent.TEMPERATURE, ent.ELECTROSTATIC, ent.INPUT_SPIKES, ent.HIDDEN_SPIKES, ent.ESTIMATE,
    ent.TRUTH, ent.PROBABILITIES, ent.GRIP_FORCE, ent.RESPONSE_DELAY, ent.INTENSITY, ent.RESPONSE, ent.EVENTS,
    ent.INFO,
}


@pytest.fixture(autouse=True)
def _strict():
    rr.set_strict_mode(True)  # logging errors raise instead of warning
    yield
    rr.set_strict_mode(False)


@pytest.fixture(scope="module")
def annotated(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    truth = write_view_session(d / "touch.etouch.mcap", segments=(("comfort", 2.0), ("stress", 1.5)), seed=3)
    report = export_rrd(d / "touch.etouch.mcap", d / "touch.rrd")
    return truth, report, d / "touch.rrd"


def test_file_structure_and_entities(annotated):
    truth, report, rrd = annotated
    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    assert reader.recordings()[0].recording_id == report.recording_id
    assert reader.recordings()[0].application_id == ent.APP_ID
    paths = set(reader.store().schema().entity_paths())
    assert ALL_ENTITIES <= paths
    assert report.missing == [] and report.missing_line() is None
    assert rr.get_global_data_recording() is None  # nothing global was touched


def test_pressure_is_bit_exact_with_both_timelines(annotated):
    truth, report, rrd = annotated
    block = truth.block
    t, frames, column = rrd_column(rrd, ent.PRESSURE, "DepthImage:buffer")
    assert len(t) == len(block) == report.frames == 700
    got = column.flatten().flatten().to_numpy().reshape(len(block), -1)
    assert got.tobytes() == np.ascontiguousarray(block.pressure_kpa).tobytes()
    np.testing.assert_array_equal(t, block.log_time_ns - block.log_time_ns[0])
    np.testing.assert_array_equal(frames, np.arange(len(block)))
    fmt = rrd_static(rrd, ent.PRESSURE, "DepthImage:format")
    assert (fmt[0]["width"], fmt[0]["height"]) == (12, 12)
    assert rrd_static(rrd, ent.PRESSURE, "DepthImage:colormap") is not None
    # the highest 99th percentile of one frame's taxels (view.rerun_log.PressureScale)
    top = float(np.percentile(block.pressure_kpa.reshape(len(block), -1), 99.0, axis=1).max())
    assert report.pressure_range == pytest.approx(top)
    assert rrd_static(rrd, ent.PRESSURE, "DepthImage:depth_range")[0] == pytest.approx([0.0, top])
    # one static value only: the viewer kept the first of two (measured with the headless viewer)
    assert len(rrd_column(rrd, ent.PRESSURE, "DepthImage:depth_range", static=True)[2]) == 1


def test_temperature_and_electrostatic_series_are_named(annotated):
    truth, _, rrd = annotated
    for entity, values, prefix in ((ent.TEMPERATURE, truth.block.temperature_c, "T"),
                                   (ent.ELECTROSTATIC, truth.block.electrostatic, "E")):
        t, _, column = rrd_column(rrd, entity, "Scalars:scalars")
        got = column.flatten().to_numpy().reshape(len(t), -1)
        np.testing.assert_array_equal(got, values.astype(np.float64))  # f32 -> f64 is exact
        assert rrd_static(rrd, entity, "SeriesLines:names") == [f"{prefix}{i:02d}" for i in range(24)]


def _expected_raster(windows):
    """Each step once, from the first window that reaches it (windows overlap by half)."""
    times, rows, shown_until = [], [], None
    for ws, _we, bits in windows:
        starts = ws + np.arange(len(bits)) * STEP_NS
        keep = np.ones(len(starts), bool) if shown_until is None else starts >= shown_until
        times.append(starts[keep])
        rows.append(bits[keep])
        shown_until = int(starts[keep][-1]) + STEP_NS
    return np.concatenate(times), np.concatenate(rows)


@pytest.mark.parametrize("layer,entity,neurons", [("input", ent.INPUT_SPIKES, 192), ("hidden", ent.HIDDEN_SPIKES, 128)])
def test_spike_rasters_round_trip(annotated, layer, entity, neurons):
    truth, report, rrd = annotated
    start = truth.block.log_time_ns[0]
    exp_t, exp_bits = _expected_raster(truth.rasters[layer])
    t, frames, column = rrd_column(rrd, entity, "Scalars:scalars")
    assert report.spike_steps[layer] == len(t) == len(exp_t)
    np.testing.assert_array_equal(t, exp_t - start)
    values = column.flatten().to_numpy(zero_copy_only=False).reshape(len(t), neurons)
    np.testing.assert_array_equal(~np.isnan(values), exp_bits)
    spikes = ~np.isnan(values)
    np.testing.assert_array_equal(values[spikes], np.nonzero(spikes)[1].astype(np.float64))  # y = neuron index
    # the frame timeline puts each step at the frame acquired at (or just before) its start
    np.testing.assert_array_equal(frames, (exp_t - start) // 5_000_000)
    assert rrd_static(rrd, entity, "SeriesPoints:markers") is not None


def test_class_truth_and_probabilities(annotated):
    truth, report, rrd = annotated
    start = truth.block.log_time_ns[0]
    t, _, states = rrd_column(rrd, ent.ESTIMATE, "StateChange:state")
    assert report.class_windows == len(truth.estimates) == len(t)
    assert [s[0] for s in states.to_pylist()] == [c for _, c, _ in truth.estimates]
    np.testing.assert_array_equal(t, np.array([w for w, _, _ in truth.estimates]) - start)
    t, _, probs = rrd_column(rrd, ent.PROBABILITIES, "Scalars:scalars")
    got = probs.flatten().to_numpy().reshape(len(t), 4)
    np.testing.assert_array_equal(got, np.stack([p for _, _, p in truth.estimates]).astype(np.float64))
    assert rrd_static(rrd, ent.PROBABILITIES, "SeriesLines:names") == list(wk.EMOTIONS)
    t, _, lane = rrd_column(rrd, ent.TRUTH, "StateChange:state")
    assert [s[0] for s in lane.to_pylist()] == ["comfort", "stress", ent.UNLABELLED]
    np.testing.assert_array_equal(t, [0, 2_000_000_000, 3_500_000_000])
    config = rrd_static(rrd, ent.TRUTH, "StateConfiguration:values")
    assert config == ["stress", "comfort", ent.UNLABELLED]  # emotions in label-id order


def test_behaviour_steps_response_and_event_log(annotated):
    truth, report, rrd = annotated
    assert report.decisions == len(truth.behaviour)
    for entity, key in ((ent.GRIP_FORCE, "grip_force_n"), (ent.RESPONSE_DELAY, "response_delay_s"),
                        (ent.INTENSITY, "interaction_intensity")):
        _, _, column = rrd_column(rrd, entity, "Scalars:scalars")
        np.testing.assert_allclose(column.flatten().to_numpy(), [c[key] for _, c in truth.behaviour], rtol=1e-7)
        assert rrd_static(rrd, entity, "SeriesLines:interpolation_mode") is not None
    _, _, responses = rrd_column(rrd, ent.RESPONSE, "StateChange:state")
    assert [g[0] for g in responses.to_pylist()] == [c["response"] for _, c in truth.behaviour]
    _, _, text = rrd_column(rrd, ent.EVENTS, "TextLog:text")
    _, _, level = rrd_column(rrd, ent.EVENTS, "TextLog:level")
    lines = [x[0] for x in text.to_pylist()]
    assert len(lines) == len(truth.behaviour)
    start = truth.block.log_time_ns[0]
    for line, lvl, (t, cmd) in zip(lines, level.to_pylist(), truth.behaviour):
        assert line.split()[:3] == [f"{(t - start) / 1e9:.2f}", "s", cmd["class_name"]]
        assert f"grip {cmd['grip_force_n']:.2f} N" in line
        assert "response: " + cmd["response"].replace("_", " ") in line
        assert lvl[0] == ("WARN" if cmd["class_name"] == "stress" else "INFO")


def test_metadata_is_visible(annotated):
    _, report, rrd = annotated
    text = rrd_static(rrd, ent.INFO, "TextDocument:text")[0]
    assert "touch.etouch" in text and "etouch-sim-12x12" in text and "test-model" in text
    assert "/etouch/snn/input_spikes" in text and "700 frames" in text
    chunks = RrdReader(rrd).stream().filter(content="/__properties/**").to_chunks()
    props = {str(c.entity_path) for c in chunks}
    assert {"/__properties/session", "/__properties/provenance"} <= props


def test_small_blocks_give_the_same_recording(annotated, tmp_path):
    """Streaming in blocks of 100 frames changes chunking only, never the data."""
    truth, _, rrd = annotated
    src = rrd.parent / "touch.etouch.mcap"
    small = export_rrd(src, tmp_path / "small.rrd", frames_per_block=100)
    assert small.frames == len(truth.block)
    a = rrd_column(rrd, ent.PRESSURE, "DepthImage:buffer")[2]
    b = rrd_column(tmp_path / "small.rrd", ent.PRESSURE, "DepthImage:buffer")[2]
    assert a.equals(b)
    chunks = RrdReader(tmp_path / "small.rrd").stream().filter(content=ent.PRESSURE, is_static=False).to_chunks()
    assert len(chunks) >= 7  # 700 frames were logged 100 at a time


@pytest.mark.skipif(shutil.which("rerun") is None, reason="the rerun CLI (rerun-sdk) is not on PATH")
def test_rerun_rrd_verify_passes(annotated):
    _, _, rrd = annotated
    run = subprocess.run(["rerun", "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr


# -- files without annotations, bad files, the CLI ----------------------------------------------


def test_frames_only_file_shows_frames_and_says_what_is_missing(tmp_path):
    write_view_session(tmp_path / "raw.mcap", segments=(("neutral", 1.0),), annotated=False, truth=False)
    report = export_rrd(tmp_path / "raw.mcap", tmp_path / "raw.rrd")
    assert report.frames == 200
    assert report.missing == list(wk.ANNOTATED_TOPICS)
    line = report.missing_line()
    assert "\n" not in line and "no annotated channels" in line and "etouch-tools classify" in line
    paths = set(RrdReader(tmp_path / "raw.rrd").store().schema().entity_paths())
    assert {ent.PRESSURE, ent.TEMPERATURE, ent.ELECTROSTATIC, ent.INFO} <= paths
    assert not paths & {ent.INPUT_SPIKES, ent.ESTIMATE, ent.TRUTH, ent.RESPONSE}
    assert "no annotated channels" in rrd_static(tmp_path / "raw.rrd", ent.INFO, "TextDocument:text")[0]


def test_partly_annotated_file_names_the_missing_channels(tmp_path):
    from etouch_tools.session.reader import SessionReader
    from etouch_tools.session.writer import SessionWriter

    write_view_session(tmp_path / "full.mcap", segments=(("affection", 2.0),))
    with SessionReader(tmp_path / "full.mcap") as r, SessionWriter(tmp_path / "part.mcap") as w:
        for msg in r.iter_raw():
            if msg.topic not in (wk.TOPIC_HIDDEN_SPIKES, wk.TOPIC_BEHAVIOUR):
                w.write_raw(msg.topic, msg.data, log_time_ns=msg.log_time_ns, msgtype=msg.msgtype)
    report = export_rrd(tmp_path / "part.mcap", tmp_path / "part.rrd")
    assert report.missing_line() == f"{tmp_path / 'part.mcap'}: missing hidden spikes ({wk.TOPIC_HIDDEN_SPIKES}), behaviour ({wk.TOPIC_BEHAVIOUR})"
    assert report.class_windows == 3 and report.decisions == 0


def test_cli_many_files_one_rrd_each(tmp_path):
    for i, name in enumerate(("a", "b")):
        write_view_session(tmp_path / f"{name}.etouch.mcap", segments=(("comfort", 1.0),), seed=i)
    write_view_session(tmp_path / "c.mcap", segments=(("stress", 1.0),), annotated=False)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    files = [str(tmp_path / n) for n in ("a.etouch.mcap", "junk.mcap", "b.etouch.mcap", "c.mcap")]
    result = CliRunner().invoke(app, ["view", *files, "--save", str(tmp_path / "out")])
    assert result.exit_code == 1, result.output  # the junk file; the others are still exported
    assert "not an MCAP file" in result.stderr
    assert "c.mcap: no annotated channels" in result.stderr
    outs = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert outs == ["a.etouch.rrd", "b.etouch.rrd", "c.rrd"]
    ids = {RrdReader(tmp_path / "out" / o).recordings()[0].recording_id for o in outs}
    assert len(ids) == 3
    for o in outs:
        assert len(RrdReader(tmp_path / "out" / o).recordings()) == 1


def test_cli_usage_errors(tmp_path):
    write_view_session(tmp_path / "a.mcap", segments=(("comfort", 0.5),), annotated=False)
    write_view_session(tmp_path / "b.mcap", segments=(("comfort", 0.5),), annotated=False)
    runner = CliRunner()
    two = [str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")]
    assert runner.invoke(app, ["view", *two, "--save", str(tmp_path / "x.rrd")]).exit_code == 2
    both = runner.invoke(app, ["view", two[0], "--save", str(tmp_path / "x.rrd"), "--spawn"])
    assert both.exit_code == 2 and "choose one of" in both.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_cli_truncated_file_exits_3_and_still_saves(tmp_path):
    write_view_session(tmp_path / "full.mcap", segments=(("comfort", 3.0),))
    data = (tmp_path / "full.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: int(len(data) * 0.7)])
    result = CliRunner().invoke(app, ["view", str(tmp_path / "cut.mcap"), "--save", str(tmp_path / "cut.rrd")])
    assert result.exit_code == 3, result.output
    assert "truncated" in result.stderr
    frames = rrd_column(tmp_path / "cut.rrd", ent.PRESSURE, "DepthImage:buffer")[0]
    assert 0 < len(frames) < 600


def test_cli_default_without_display_saves_beside_the_input(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    write_view_session(tmp_path / "s.etouch.mcap", segments=(("neutral", 0.5),))
    result = CliRunner().invoke(app, ["view", str(tmp_path / "s.etouch.mcap")])
    assert result.exit_code == 0, result.output
    assert "no display" in result.stderr and (tmp_path / "s.etouch.rrd").exists()
    assert f"rerun {tmp_path / 's.etouch.rrd'}" in result.stdout


@pytest.mark.slow  # the SDK gives up on the connection after about 11 s
def test_cli_unreachable_viewer_is_one_line_not_a_traceback(tmp_path):
    from etouch_tools.view.screenshot import free_port

    write_view_session(tmp_path / "s.mcap", segments=(("comfort", 0.5),), annotated=False)
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"  # nothing listens there
    result = CliRunner().invoke(app, ["view", str(tmp_path / "s.mcap"), "--connect", url])
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "did not receive the recording" in errors[0]


def test_damage_in_a_whole_unindexed_file_is_reported(tmp_path):
    from conftest import make_block, without_summary, write_session

    data = bytearray(without_summary(write_session(tmp_path / "s.mcap", make_block(3000), chunk_size_bytes=32 * 1024).read_bytes()))
    (tmp_path / "whole.mcap").write_bytes(bytes(data))
    data[len(data) // 2] ^= 0xFF  # inside a compressed chunk
    (tmp_path / "damaged.mcap").write_bytes(bytes(data))
    assert not export_rrd(tmp_path / "whole.mcap", tmp_path / "whole.rrd").truncated
    report = export_rrd(tmp_path / "damaged.mcap", tmp_path / "damaged.rrd")
    assert report.truncated and any("damaged" in n for n in report.notes)
    frames = rrd_column(tmp_path / "damaged.rrd", ent.PRESSURE, "DepthImage:buffer")[0]
    assert 0 < len(frames) < 3000
