"""The one classifier stream, the provenance it leaves, and the spike rasters it writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.classify.core import ClassifyOptions, classify_file, plan
from etouch_tools.classify.stream import ClassifierStream
from etouch_tools.session import codec
from etouch_tools.session.model import SkinLayout
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter
from etouch_tools.snn import load_model
from etouch_tools.synth import synthesize_session

from conftest import write_random_model


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return load_model(write_random_model(tmp_path_factory.mktemp("model") / "m"))


def session(path: Path, script: str, seed: int = 3) -> Path:
    block, _labels = synthesize_session(script, seed=seed)
    with SessionWriter(path) as w:
        w.write_layout(SkinLayout.canonical(), log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
    return path


def rasters(path: Path) -> list:
    with SessionReader(path) as r:
        return [m for topic in (wk.TOPIC_INPUT_SPIKES, wk.TOPIC_HIDDEN_SPIKES) for _t, m in r.decoded(topic)]


@pytest.mark.parametrize("script", ["neutral:0.6", "stress:3"])
def test_a_raster_window_spans_exactly_its_steps(tmp_path: Path, model, script: str) -> None:
    """A session shorter than the window is encoded as one padded window: its raster says so."""
    src = session(tmp_path / "short.mcap", script)
    classify_file(src, tmp_path / "out.mcap", model, ClassifyOptions())
    found = rasters(tmp_path / "out.mcap")
    assert found
    for m in found:
        assert m.window_end_ns - m.window_start_ns == m.step_count * m.step_ns
        assert m.step_count == plan(model, ClassifyOptions()).window_steps
        bits = codec.unpack_spikes(m.spikes_packed, step_count=m.step_count, neuron_count=m.neuron_count)
        assert bits.sum() == m.spike_count


def test_long_session_rasters_too(tmp_path: Path, model) -> None:
    src = session(tmp_path / "long.mcap", "neutral:6,comfort:6")
    classify_file(src, tmp_path / "out.mcap", model, ClassifyOptions())
    for m in rasters(tmp_path / "out.mcap"):
        assert m.window_end_ns - m.window_start_ns == m.step_count * m.step_ns


def test_push_block_sizes_do_not_change_a_byte(tmp_path: Path, model) -> None:
    """record --classify pushes small blocks, classify one chunk at a time: same messages."""
    block, _ = synthesize_session("stress:4,affection:4", seed=4)
    layout, options = SkinLayout.canonical(), ClassifyOptions()
    outs = []
    for size, batch in ((37, 1), (1000, 32), (len(block), 7)):
        stream = ClassifierStream(model, plan(model, options), ClassifyOptions(batch_windows=batch), model.preprocessor(layout))
        msgs = []
        for i in range(0, len(block), size):
            msgs += stream.push(block[i : i + size])
        msgs += stream.finish()
        outs.append([(m.topic, m.log_time_ns, m.data) for m in msgs])
    assert outs[0] == outs[1] == outs[2] and outs[0]


def test_provenance_names_the_input_it_was_made_from(tmp_path: Path, model) -> None:
    src = session(tmp_path / "s.mcap", "neutral:3")
    os.utime(src, ns=(1_700_000_000_123_456_789, 1_700_000_000_123_456_789))
    classify_file(src, tmp_path / "out.mcap", model, ClassifyOptions())
    with SessionReader(tmp_path / "out.mcap") as r:
        prov = r.metadata_json(wk.METADATA_PROVENANCE)
        assert list(r.attachments()) == ["model.json"]
    assert prov["input_size_bytes"] == src.stat().st_size
    assert prov["input_mtime_ns"] == 1_700_000_000_123_456_789
    assert prov["source_file"] == "s.mcap"
    # classifying the output again replaces provenance and card: still one of each
    classify_file(tmp_path / "out.mcap", tmp_path / "again.mcap", model, ClassifyOptions())
    with SessionReader(tmp_path / "again.mcap") as r:
        assert [n for n, _v in r.metadata_records()].count(wk.METADATA_PROVENANCE) == 1
        assert list(r.attachments()) == ["model.json"]
        assert r.metadata_json(wk.METADATA_PROVENANCE)["source_file"] == "out.mcap"


def test_frame_order_is_decided_from_the_index(tmp_path: Path, model) -> None:
    """Frames written out of order across chunks: two passes chosen up front, same output as in order."""
    block, _ = synthesize_session("neutral:4,stress:4", seed=8)
    ordered, shuffled = tmp_path / "ordered.mcap", tmp_path / "shuffled.mcap"
    buf, size = codec.encode_frames(block, frame_id="skin")
    order = np.r_[np.arange(800, len(block)), np.arange(0, 800)]  # a late chunk holds the earliest frames
    for path, idx in ((ordered, np.arange(len(block))), (shuffled, order)):
        with SessionWriter(path, chunk_size_bytes=64 * 1024) as w:
            w.write_layout(SkinLayout.canonical(), log_time_ns=int(block.log_time_ns[0]))
            for i in idx:
                w.write_raw(wk.TOPIC_FRAME, bytes(buf[i * size : (i + 1) * size]), log_time_ns=int(block.log_time_ns[i]))
    a = classify_file(ordered, tmp_path / "a.mcap", model, ClassifyOptions())
    b = classify_file(shuffled, tmp_path / "b.mcap", model, ClassifyOptions())
    assert a.one_pass and not b.one_pass
    with SessionReader(tmp_path / "a.mcap") as ra, SessionReader(tmp_path / "b.mcap") as rb:
        for topic in wk.ANNOTATED_TOPICS:
            assert [m.data for m in ra.iter_raw([topic])] == [m.data for m in rb.iter_raw([topic])]


@pytest.mark.parametrize(("frame_id", "layer", "nbytes"), [("skin", "input", 960), ("s", "hidden", 640), ("left_palm", "", 0), ("ab", "x", 3)])
def test_the_hand_written_raster_encoder_matches_rosbags(frame_id: str, layer: str, nbytes: int) -> None:
    packed = bytes(np.random.default_rng(nbytes).integers(0, 256, nbytes, dtype=np.uint8))
    fields = dict(window_start_ns=1_765_000_000_123_456_789, window_end_ns=1_765_000_005_123_456_789, step_ns=125_000_000,
                  step_count=40, neuron_count=192, spike_count=77)
    fast = codec.encode_spike_raster(stamp_ns=1_765_000_005_123_456_789, frame_id=frame_id, layer=layer,
                                     spikes_packed=packed, **fields)
    slow = codec.encode(wk.MSG_SPIKE_RASTER, header=(1_765_000_005_123_456_789, frame_id), layer=layer,
                        spikes_packed=np.frombuffer(packed, np.uint8), **fields)
    assert fast == slow


@pytest.mark.parametrize("seed", range(6))
def test_the_hand_written_class_and_behaviour_encoders_match_rosbags(seed: int) -> None:
    rng = np.random.default_rng(seed)
    names = ["stress", "neutral", "comfort", "affection", "x" * int(rng.integers(0, 5))][: int(rng.integers(1, 6))]
    probs = rng.random(len(names)).astype(np.float32)
    frame_id = "s" * int(rng.integers(0, 9))
    stamp = int(rng.integers(0, 2_000_000_000 * 10**9))  # sec fits the int32 of builtin_interfaces/Time
    estimate = dict(window_start_ns=stamp - 5, window_end_ns=stamp, class_name=names[-1], class_id=len(names) - 1,
                   confidence=float(rng.random()), class_names=names, probabilities=probs, model_id="m" * int(rng.integers(0, 20)))
    assert codec.encode_class_estimate(stamp_ns=stamp, frame_id=frame_id, **estimate) == codec.encode(
        wk.MSG_CLASS_ESTIMATE, header=(stamp, frame_id), **estimate)
    command = dict(class_name=names[0], confidence=float(rng.random()), grip_force_n=float(rng.random() * 20),
                   response_delay_s=float(rng.random()), interaction_intensity=float(rng.random()),
                   response="g" * int(rng.integers(0, 12)))
    assert codec.encode_behaviour_command(stamp_ns=stamp, frame_id=frame_id, **command) == codec.encode(
        wk.MSG_BEHAVIOUR_COMMAND, header=(stamp, frame_id), **command)
