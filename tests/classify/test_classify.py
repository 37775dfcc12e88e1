"""classify: scripted sessions through the SNN, written back as annotated channels."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.classify.core import ClassifyOptions, classify_file, default_output, plan
from etouch_tools.classify.report import truth_agreement
from etouch_tools.classify.windows import Windower, pack_spikes, unpack_spikes
from etouch_tools.cli import app
from etouch_tools.session import codec
from etouch_tools.session.model import SkinLayout, TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter, session_metadata
from etouch_tools.snn import load_model, windows_from_steps
from etouch_tools.synth import synthesize_session

from conftest import write_random_model

SCRIPT = "neutral:20,stress:20,comfort:20,affection:20"
runner = CliRunner()


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def record(path: Path, script: str = SCRIPT, seed: int = 5) -> Path:
    result = runner.invoke(app, ["record", "--source", "sim", "--script", script, "--fast", "--seed", str(seed), "-o", str(path)])
    assert result.exit_code == 0, result.output
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("classify")


@pytest.fixture(scope="module")
def random_model_dir(work: Path) -> Path:
    """A real model directory with seeded random weights: the mechanics do not need a trained net."""
    return write_random_model(work / "random_model")


@pytest.fixture(scope="module")
def model(random_model_dir: Path):
    return load_model(random_model_dir)


@pytest.fixture(scope="module")
def scripted(work: Path) -> Path:
    return record(work / "scripted.mcap")


@pytest.fixture(scope="module")
def classified(work: Path, scripted: Path, random_model_dir: Path) -> tuple[Path, str, Path]:
    """(output, input sha256 before, report json)."""
    before = sha256(scripted)
    report = work / "report.json"
    result = runner.invoke(app, ["classify", str(scripted), "--model", str(random_model_dir), "--report", str(report)])
    assert result.exit_code == 0, result.output
    return default_output(scripted), before, report


def raw_messages(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg.log_time, msg.publish_time, msg.data))
    return {k: sorted(v) for k, v in out.items()}


# -- the output file ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_input_is_byte_identical_and_every_record_is_kept(classified, scripted: Path) -> None:
    out, before, _ = classified
    assert sha256(scripted) == before
    assert out == scripted.with_name("scripted.etouch.mcap") and out.exists()
    src, dst = raw_messages(scripted), raw_messages(out)
    for topic, msgs in src.items():
        assert dst[topic] == msgs, topic  # same times, same bytes
    assert set(dst) == set(src) | set(wk.ANNOTATED_TOPICS)
    with SessionReader(scripted) as a, SessionReader(out) as b:
        meta_in, meta_out = a.metadata(), b.metadata()
        assert all(meta_out[name] == values for name, values in meta_in.items())
        assert a.attachments().items() <= b.attachments().items()
        types = b.channels()
    for topic in wk.ANNOTATED_TOPICS:
        assert types[topic][0] == wk.TOPIC_TYPES[topic]


def test_provenance_and_model_card(classified, model) -> None:
    out, _, _ = classified
    with SessionReader(out) as r:
        prov = r.metadata_json(wk.METADATA_PROVENANCE)
        card = r.attachments()["model.json"]
    assert prov["model_id"] == model.model_id and prov["model_sha256"] == model.weights_sha256
    assert prov["encoder_seed"] == model.encoder_seed
    assert prov["window_s"] == pytest.approx(model.window_s) and prov["hop_s"] == pytest.approx(model.window_s / 4)
    assert prov["tool_version"]
    assert card == model.card_bytes


def test_one_estimate_per_hop_and_spike_rasters_as_documented(classified, model) -> None:
    out, _, _ = classified
    with SessionReader(out) as r:
        estimates = list(r.decoded(wk.TOPIC_CLASS))
        inputs = list(r.decoded(wk.TOPIC_INPUT_SPIKES))
        hidden = list(r.decoded(wk.TOPIC_HIDDEN_SPIKES))
        behaviour = list(r.decoded(wk.TOPIC_BEHAVIOUR))
    p = plan(model, ClassifyOptions())
    n = len(estimates)
    assert n == len(inputs) == len(hidden) == len(behaviour) and n > 50
    times = np.array([t for t, _ in estimates])
    assert (np.diff(times) == p.hop_ns).all()
    for (t, e), (_, s), (_, h), (_, b) in zip(estimates, inputs, hidden, behaviour):
        assert e.window_end_ns == t == s.window_end_ns and e.window_end_ns - e.window_start_ns == p.window_ns
        assert abs(float(np.sum(e.probabilities)) - 1) < 1e-5 and e.class_name == wk.EMOTIONS[e.class_id]
        assert e.confidence == pytest.approx(float(e.probabilities[e.class_id]))
        assert (s.step_count, s.neuron_count, h.neuron_count, s.layer, h.layer) == (40, model.n_inputs, 128, "input", "hidden")
        assert len(s.spikes_packed) == 40 * model.n_inputs // 8
        assert unpack_spikes(s.spikes_packed, step_count=40, neuron_count=model.n_inputs).sum() == s.spike_count
        assert 0 <= b.grip_force_n <= 20.0 and b.response


def test_spikes_are_the_models_own(classified, scripted: Path, model) -> None:
    """Recompute the first batch of windows from scratch: the raster bits must match exactly."""
    out, _, _ = classified
    with SessionReader(scripted) as r:
        prep = model.preprocessor(r.layout())
        feats, _ = prep.features(r.read_frames())
    p = plan(model, ClassifyOptions())
    windows = windows_from_steps(feats, p.window_steps, hop_steps=p.hop_steps)[:32]
    expected = model.infer(windows, rng=np.random.default_rng(p.seed))
    with SessionReader(out) as r:
        rasters = [m for _, m in r.decoded(wk.TOPIC_HIDDEN_SPIKES)][:32]
        probs = [m.probabilities for _, m in r.decoded(wk.TOPIC_CLASS)][:32]
    got = np.stack([unpack_spikes(m.spikes_packed, step_count=m.step_count, neuron_count=m.neuron_count) for m in rasters])
    np.testing.assert_array_equal(got, expected.hidden_spikes)
    np.testing.assert_allclose(np.stack(probs), expected.probabilities)


INDEPENDENT = r'''
import json, sys
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
counts, checks = {}, []
with AnyReader([Path(sys.argv[1])], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
    for conn, t, raw in reader.messages():
        msg = reader.deserialize(raw, conn.msgtype)
        counts[conn.topic] = counts.get(conn.topic, 0) + 1
        if conn.msgtype.endswith("SpikeRaster"):
            bits = sum(bin(b).count("1") for b in bytes(msg.spikes_packed))
            checks.append(bits == msg.spike_count and len(msg.spikes_packed) * 8 >= msg.step_count * msg.neuron_count)
        if conn.msgtype.endswith("ClassEstimate"):
            checks.append(abs(float(sum(msg.probabilities)) - 1) < 1e-5 and msg.window_end_ns == t)
        if conn.msgtype.endswith("BehaviourCommand"):
            checks.append(0 <= msg.grip_force_n and 0 <= msg.interaction_intensity <= 1 and bool(msg.response))
print(json.dumps({"counts": counts, "ok": all(checks), "checked": len(checks),
                  "imported": [m for m in sys.modules if m.startswith("etouch")]}))
'''


@pytest.mark.slow
def test_annotated_channels_decode_with_rosbags_alone(classified, tmp_path: Path) -> None:
    out, _, _ = classified
    script = tmp_path / "independent.py"
    script.write_text(INDEPENDENT)
    done = subprocess.run([sys.executable, str(script), str(out)], capture_output=True, text=True, cwd=tmp_path, check=True)
    seen = json.loads(done.stdout)
    assert seen["imported"] == [] and seen["ok"] and seen["checked"] > 150
    with SessionReader(out) as r:
        assert seen["counts"] == {t: n for t, (_, n) in r.channels().items()}


def test_reclassifying_replaces_the_annotations(classified, work: Path, random_model_dir: Path) -> None:
    out, _, _ = classified
    again = work / "again.etouch.mcap"
    before = sha256(out)
    result = runner.invoke(app, ["classify", str(out), "-o", str(again), "--model", str(random_model_dir), "--hop-s", "2.5"])
    assert result.exit_code == 0, result.output
    assert sha256(out) == before
    with SessionReader(out) as a, SessionReader(again) as b:
        ca, cb = a.channels(), b.channels()
        assert list(cb) == list(dict.fromkeys(cb))  # no topic twice
        with open(again, "rb") as f:
            topics = [c.topic for c in make_reader(f).get_summary().channels.values()]
        assert sorted(topics) == sorted(set(topics))
        assert cb[wk.TOPIC_FRAME] == ca[wk.TOPIC_FRAME]
        assert cb[wk.TOPIC_CLASS][1] < ca[wk.TOPIC_CLASS][1]  # hop 2.5 s instead of 1.25 s: the new set only
        assert b.metadata_json(wk.METADATA_PROVENANCE)["hop_s"] == pytest.approx(2.5)
        with open(again, "rb") as f:
            reader = make_reader(f)
            names = [m.name for m in reader.iter_metadata()] + [x.name for x in reader.iter_attachments()]
        assert names.count(wk.METADATA_PROVENANCE) == 1 and names.count("model.json") == 1
    src, dst = raw_messages(out), raw_messages(again)
    for topic in (wk.TOPIC_FRAME, wk.TOPIC_LAYOUT, wk.TOPIC_LABEL_TRUTH):
        assert dst[topic] == src[topic]


@pytest.mark.slow
def test_fsync_writes_the_same_messages(classified, work: Path, scripted: Path, random_model_dir: Path) -> None:
    """--fsync (durable against power loss) changes when the bytes reach the disk, not the bytes."""
    out, _, _ = classified
    synced = work / "synced.etouch.mcap"
    result = runner.invoke(app, ["classify", str(scripted), "-o", str(synced), "--model", str(random_model_dir), "--fsync"])
    assert result.exit_code == 0, result.output
    assert raw_messages(synced) == raw_messages(out)


def test_report_json(classified) -> None:
    out, _, report = classified
    rows = json.loads(report.read_text())
    assert len(rows) == 1
    row = rows[0]
    assert row["output"] == str(out) and row["windows"] > 50 and row["ok"]
    assert sum(row["class_share"].values()) == pytest.approx(1.0)
    assert 0.0 <= row["truth_agreement"] <= 1.0


@pytest.mark.slow
def test_same_seed_same_output_whatever_the_block_size(scripted: Path, model, work: Path) -> None:
    a = classify_file(scripted, work / "a.etouch.mcap", model, ClassifyOptions(frames_per_block=4096))
    b = classify_file(scripted, work / "b.etouch.mcap", model, ClassifyOptions(frames_per_block=333))
    c = classify_file(scripted, work / "c.etouch.mcap", model, ClassifyOptions(seed=99))
    ma, mb, mc = (raw_messages(work / f"{x}.etouch.mcap") for x in "abc")
    for topic in wk.ANNOTATED_TOPICS:
        assert ma[topic] == mb[topic]
    assert ma[wk.TOPIC_INPUT_SPIKES] != mc[wk.TOPIC_INPUT_SPIKES]  # the seed matters
    assert a.windows == b.windows == c.windows


# -- the trained default model ---------------------------------------------------------------------


@pytest.mark.slow
def test_default_model_agrees_with_the_truth_most_of_the_time(work: Path) -> None:
    """The shipped model on continuous scripted sessions (it was trained on isolated 5-s touches;
    its test accuracy there is about 0.78, comfort/affection the confused pair)."""
    from etouch_tools.synth import GENERATOR_VERSION

    trained_on = ((load_model().card.get("data") or {}).get("dataset") or {}).get("generator_version")
    assert trained_on == GENERATOR_VERSION, (f"the shipped model was trained on generator {trained_on}, "
                                             f"sessions come from {GENERATOR_VERSION}: retrain it")
    script = "comfort:30,stress:30,neutral:30,affection:30,stress:20,neutral:20"
    sources = [record(work / f"truth{seed}.mcap", script, seed=seed) for seed in (21, 22)]
    report = work / "truth.json"
    result = runner.invoke(app, ["classify", *map(str, sources), "--report", str(report)])
    assert result.exit_code == 0, result.output
    rows = json.loads(report.read_text())
    agreement = [row["truth_agreement"] for row in rows]
    assert all(a > 0.5 for a in agreement), agreement  # chance is 0.25
    assert sum(agreement) / len(agreement) >= 0.6, agreement
    assert all(row["truth_time_s"] > 100 for row in rows)


# -- many files, bad input ---------------------------------------------------------------------------


def one_error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.startswith("error:")]
    assert "Traceback" not in output and len(lines) == 1, output
    return lines[0]


@pytest.mark.slow
def test_many_files_with_jobs_one_failing(work: Path, scripted: Path, random_model_dir: Path) -> None:
    d = work / "many"
    d.mkdir()
    shutil.copy(scripted, d / "one.mcap")
    record(d / "two.mcap", "stress:10,comfort:10", seed=3)
    (d / "broken.mcap").write_bytes(b"not an mcap file at all")
    out_dir, report = work / "many_out", work / "many.json"
    result = runner.invoke(app, ["classify", str(d), "--out-dir", str(out_dir), "--jobs", "2", "--model", str(random_model_dir), "--report", str(report)])
    assert result.exit_code == 1
    assert "broken.mcap: not an MCAP file" in one_error_line(result.output)
    rows = {Path(r["input"]).name: r for r in json.loads(report.read_text())}
    assert set(rows) == {"one.mcap", "two.mcap", "broken.mcap"}
    assert rows["one.mcap"]["ok"] and rows["two.mcap"]["ok"] and not rows["broken.mcap"]["ok"]
    assert (out_dir / "one.etouch.mcap").exists() and (out_dir / "two.etouch.mcap").exists()
    assert not (out_dir / "broken.etouch.mcap").exists() and not list(out_dir.glob(".*tmp"))
    # running again on the directory skips nothing new: outputs elsewhere, inputs untouched
    assert "one.mcap" in result.output or "one.etouch" in result.output


def test_never_overwrites_the_input(classified, random_model_dir: Path) -> None:
    out, _, _ = classified
    before = sha256(out)
    result = runner.invoke(app, ["classify", str(out), "--model", str(random_model_dir)])
    assert result.exit_code == 1
    assert "would overwrite the input" in one_error_line(result.output)
    assert sha256(out) == before


def test_file_without_frames(tmp_path: Path, random_model_dir: Path) -> None:
    path = tmp_path / "empty.mcap"
    layout = SkinLayout.canonical()
    with SessionWriter(path) as w:
        w.write_metadata("session", session_metadata(session_id="e", source="test", layout=layout))
        w.write_layout(layout, log_time_ns=0)
    result = runner.invoke(app, ["classify", str(path), "--model", str(random_model_dir)])
    assert result.exit_code == 1
    assert "holds no tactile frames" in one_error_line(result.output)
    assert not default_output(path).exists() and not list(tmp_path.glob(".*tmp"))


def test_foreign_layout_the_model_cannot_map(tmp_path: Path, random_model_dir: Path) -> None:
    path = tmp_path / "strip.mcap"
    layout = SkinLayout(rows=0, cols=0, sample_rate_hz=100.0, sensor_model="thermal-strip",
                        temperature_names=("T0", "T1"), electrostatic_names=())
    block, _ = synthesize_session("neutral:2", seed=1)
    from etouch_tools.session.model import FrameBlock

    frames = FrameBlock(block.log_time_ns, block.sequence, np.zeros((len(block), 0, 0), np.float32),
                        block.temperature_c[:, :2].copy(), np.zeros((len(block), 0), np.float32))
    with SessionWriter(path) as w:
        w.write_layout(layout, log_time_ns=0)
        w.write_frames(frames)
    result = runner.invoke(app, ["classify", str(path), "--model", str(random_model_dir)])
    assert result.exit_code == 1
    line = one_error_line(result.output)
    assert "thermal-strip" in line and "pressure grid" in line


def test_truncated_input_is_classified_as_far_as_it_goes(tmp_path: Path, scripted: Path, random_model_dir: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = scripted.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    result = runner.invoke(app, ["classify", str(cut), "--model", str(random_model_dir), "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 3, result.output
    assert "truncated" in result.output and "Traceback" not in result.output
    out = default_output(cut)
    with SessionReader(out) as r:
        assert not r.truncated  # the output is a whole, indexed file
        frames = r.channels()[wk.TOPIC_FRAME][1]
        last_estimate = max(t for t, _ in r.decoded(wk.TOPIC_CLASS))
        last_frame = int(r.read_frames().log_time_ns[-1])
    with SessionReader(cut) as r:
        assert frames == sum(len(b) for b in r.iter_frame_blocks())  # every complete chunk
    assert 0.4 * 16000 < frames < 0.65 * 16000
    assert last_frame - 5e9 < last_estimate <= last_frame + 125_000_000
    row = json.loads((tmp_path / "r.json").read_text())[0]
    assert row["truncated"] and row["exit_code"] == 3


@pytest.mark.parametrize("damage", ["weights", "card", "missing"])
def test_unreadable_model(tmp_path: Path, scripted: Path, random_model_dir: Path, damage: str) -> None:
    bad = tmp_path / "model"
    shutil.copytree(random_model_dir, bad)
    if damage == "weights":
        (bad / "model.safetensors").write_bytes(b"\x00garbage")
    elif damage == "card":
        (bad / "model.json").write_text("{not json")
    else:
        (bad / "model.json").unlink()
    result = runner.invoke(app, ["classify", str(scripted), "-o", str(tmp_path / "x.etouch.mcap"), "--model", str(bad)])
    assert result.exit_code == 1
    assert str(bad) in one_error_line(result.output)
    assert not (tmp_path / "x.etouch.mcap").exists()


def test_bad_options(scripted: Path, random_model_dir: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["classify", str(scripted), "--model", str(random_model_dir), "--hop-s", "-1", "-o", str(tmp_path / "o.mcap")])
    assert result.exit_code == 1 and "--hop-s" in one_error_line(result.output)
    shutil.copy(scripted, tmp_path / "copy.mcap")
    result = runner.invoke(app, ["classify", str(scripted), str(tmp_path / "copy.mcap"), "-o", str(tmp_path / "o.mcap"), "--model", str(random_model_dir)])
    assert result.exit_code == 1 and "--out-dir" in one_error_line(result.output)


# -- pieces ------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.integers(1, 60), st.lists(st.integers(0, 50), min_size=1, max_size=12), st.integers(1, 7))
def test_windower_matches_batch_windows_whatever_the_blocks(window: int, hop: int, sizes: list[int], batch: int) -> None:
    total = sum(sizes)
    feats = np.random.default_rng(total).random((total, 192), dtype=np.float32)
    ends = (np.arange(total, dtype=np.int64) + 1) * 10
    w = Windower(window_steps=window, hop_steps=hop, step_ns=10, batch_windows=batch)
    got, pos = [], 0
    for n in sizes:
        got.extend(w.push(feats[pos:pos + n], ends[pos:pos + n]))
        pos += n
    got.extend(w.finish())
    assert all(len(b.end_ns) == batch for b in got[:-1])
    if total == 0:
        assert got == []
        return
    expected = windows_from_steps(feats, window, hop_steps=hop)
    np.testing.assert_array_equal(np.concatenate([b.features for b in got]), expected)
    starts = np.concatenate([b.start_ns for b in got])
    stops = np.concatenate([b.end_ns for b in got])
    if total >= window:
        np.testing.assert_array_equal(starts, np.arange(len(expected)) * hop * 10)
        np.testing.assert_array_equal(stops - starts, window * 10)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5), st.integers(1, 50), st.integers(1, 200), st.integers(0, 2**32 - 1))
def test_spike_packing_round_trips(batch: int, steps: int, neurons: int, seed: int) -> None:
    spikes = np.random.default_rng(seed).random((batch, steps, neurons)) < 0.3
    packed, counts = pack_spikes(spikes)
    assert packed.shape == (batch, -(-steps * neurons // 8))
    for k in range(batch):
        np.testing.assert_array_equal(unpack_spikes(packed[k], step_count=steps, neuron_count=neurons), spikes[k])
        assert counts[k] == spikes[k].sum()
    # the documented order: bit index = step * neurons + neuron, little-endian in each byte
    one = np.zeros((1, steps, neurons), bool)
    one[0, steps - 1, neurons - 1] = True
    bit = (steps - 1) * neurons + neurons - 1
    assert pack_spikes(one)[0][0][bit // 8] == 1 << (bit % 8)


S = 1_000_000_000


def test_truth_agreement_excludes_one_window_after_each_change() -> None:
    labels = [TouchLabel("comfort", 0, 20 * S), TouchLabel("stress", 20 * S, 40 * S)]
    t = np.arange(5, 40) * S  # a decision every second from 5 s, each holding 1 s
    ids = np.where(t < 25 * S, 2, 0)  # comfort until 25 s, then stress: 5 s late
    agree, measured = truth_agreement(t, ids, hop_ns=S, window_ns=5 * S, labels=labels, class_names=wk.EMOTIONS)
    # measured: [5, 20) comfort and [25, 40) stress; [20, 25) excluded (settling), [0, 5) (first window)
    assert measured == pytest.approx(30.0) and agree == pytest.approx(1.0)
    ids2 = np.where(t < 30 * S, 2, 0)  # 10 s late: [25, 30) is wrong
    agree2, _ = truth_agreement(t, ids2, hop_ns=S, window_ns=5 * S, labels=labels, class_names=wk.EMOTIONS)
    assert agree2 == pytest.approx(25 / 30)
    assert truth_agreement(t, ids, hop_ns=S, window_ns=5 * S, labels=[], class_names=wk.EMOTIONS) == (None, 0.0)
    # unlabelled time does not count
    gap = [TouchLabel("comfort", 0, 10 * S)]
    agree3, measured3 = truth_agreement(t, ids, hop_ns=S, window_ns=5 * S, labels=gap, class_names=wk.EMOTIONS)
    assert measured3 == pytest.approx(5.0) and agree3 == 1.0


def test_nan_frames_fail_the_file_and_leave_nothing(tmp_path: Path, random_model_dir: Path) -> None:
    block, labels = synthesize_session("comfort:6", seed=2)
    block.pressure_kpa[700, 3, 4] = np.nan
    path = tmp_path / "nan.mcap"
    layout = SkinLayout.canonical()
    with SessionWriter(path) as w:
        w.write_layout(layout, log_time_ns=0)
        buf, size = codec.encode_frames(block, frame_id="skin")  # the writer refuses NaN; a foreign tool may not
        for i, t in enumerate(block.log_time_ns.tolist()):
            w.write_raw(wk.TOPIC_FRAME, bytes(buf[i * size:(i + 1) * size]), log_time_ns=t)
    result = runner.invoke(app, ["classify", str(path), "--model", str(random_model_dir)])
    assert result.exit_code == 1
    line = one_error_line(result.output)
    assert "NaN" in line and "nan.mcap" in line
    assert not default_output(path).exists() and not list(tmp_path.glob(".*tmp"))


def test_foreign_annotations_mixed_into_frame_chunks_are_replaced(tmp_path: Path, random_model_dir: Path) -> None:
    """Another tool wrote class estimates into the same chunks as the frames: those chunks are
    opened, the old estimates dropped, every other message kept."""
    block, labels = synthesize_session("stress:8,comfort:8", seed=4)
    path = tmp_path / "foreign.mcap"
    layout = SkinLayout.canonical()
    with SessionWriter(path) as w:
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        for label in labels:
            w.write_label(label)
        for i in range(0, len(block), 200):
            part = block[i:i + 200]
            w.write_frames(part)
            t = int(part.log_time_ns[-1])
            w.write(wk.TOPIC_CLASS, log_time_ns=t, window_start_ns=max(0, t - 10**9), window_end_ns=t, class_name="neutral",
                    class_id=1, confidence=1.0, class_names=list(wk.EMOTIONS),
                    probabilities=np.array([0, 1, 0, 0], np.float32), model_id="someone-else")
    out = tmp_path / "foreign.etouch.mcap"
    result = runner.invoke(app, ["classify", str(path), "--model", str(random_model_dir)])
    assert result.exit_code == 0, result.output
    src, dst = raw_messages(path), raw_messages(out)
    for topic in (wk.TOPIC_FRAME, wk.TOPIC_LAYOUT, wk.TOPIC_LABEL_TRUTH):
        assert dst[topic] == src[topic]
    with SessionReader(out) as r:
        ids = {m.model_id for _, m in r.decoded(wk.TOPIC_CLASS)}
        model_id = r.metadata_json(wk.METADATA_PROVENANCE)["model_id"]
    assert ids == {model_id}
    assert len(dst[wk.TOPIC_CLASS]) == len(dst[wk.TOPIC_BEHAVIOUR]) != len(src[wk.TOPIC_CLASS])


def test_window_and_hop_options(tmp_path: Path, scripted: Path, random_model_dir: Path) -> None:
    out = tmp_path / "w.etouch.mcap"
    result = runner.invoke(app, ["classify", str(scripted), "-o", str(out), "--model", str(random_model_dir),
                                 "--window-s", "2.5", "--hop-s", "0.6"])
    assert result.exit_code == 0, result.output
    assert "differs from the 5 s the model was trained on" in result.output
    assert "hop rounded to 0.625 s" in result.output
    with SessionReader(out) as r:
        rasters = [m for _, m in r.decoded(wk.TOPIC_INPUT_SPIKES)]
        times = np.array([t for t, _ in r.decoded(wk.TOPIC_CLASS)])
        prov = r.metadata_json(wk.METADATA_PROVENANCE)
    assert {m.step_count for m in rasters} == {20} and {len(m.spikes_packed) for m in rasters} == {20 * load_model(random_model_dir).n_inputs // 8}
    assert (np.diff(times) == 625_000_000).all()
    assert (prov["window_steps"], prov["hop_steps"]) == (20, 5)


def test_foreign_layout_is_resampled_and_said_so(tmp_path: Path, random_model_dir: Path) -> None:
    layout = SkinLayout(rows=8, cols=16, sample_rate_hz=100.0, sensor_model="vendor-8x16",
                        temperature_names=tuple(f"T{i}" for i in range(6)), electrostatic_names=())
    block, labels = synthesize_session("affection:12", seed=8, layout=layout)
    path = tmp_path / "vendor.mcap"
    with SessionWriter(path) as w:
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
    report = tmp_path / "r.json"
    result = runner.invoke(app, ["classify", str(path), "--model", str(random_model_dir), "--report", str(report)])
    assert result.exit_code == 0, result.output
    row = json.loads(report.read_text())[0]
    notes = " ".join(row["notes"])
    assert "8x16 -> 12x12" in notes and "no electrostatic channels" in notes
    assert row["windows"] == int((12 - 5) / 1.25) + 1 and row["truth_agreement"] is None  # 5-s window, 1.25-s hop
    with SessionReader(default_output(path)) as r:
        assert "8x16" in r.metadata_json(wk.METADATA_PROVENANCE)["preprocessing_notes"][0]


def test_one_pass_and_two_pass_write_the_same_annotations(tmp_path: Path, model) -> None:
    """Frame chunks in time order: frames are classified as the copy reads them (one read of the
    file); the session reader's second pass must give the very same messages."""
    block, labels = synthesize_session("stress:15,affection:15", seed=6)
    path = tmp_path / "ordered.mcap"
    layout = SkinLayout.canonical()
    with SessionWriter(path) as w:
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        for label in labels:
            w.write_label(label)  # at its start time, before its frames: chunks stay in time order
            w.write_frames(block[(block.log_time_ns >= label.start_time_ns) & (block.log_time_ns < label.end_time_ns)])
    one = classify_file(path, tmp_path / "one.mcap", model, ClassifyOptions(frames_per_block=1000))
    two = classify_file(path, tmp_path / "two.mcap", model, ClassifyOptions(one_pass=False))
    assert one.one_pass and not two.one_pass
    a, b = raw_messages(tmp_path / "one.mcap"), raw_messages(tmp_path / "two.mcap")
    assert a == b and len(a[wk.TOPIC_CLASS]) == one.windows == two.windows > 10
    assert a[wk.TOPIC_FRAME] == raw_messages(path)[wk.TOPIC_FRAME]
    assert (one.truth_agreement, one.class_share) == (two.truth_agreement, two.class_share)


def test_damaged_chunk_in_an_indexed_file_is_one_line(tmp_path: Path, random_model_dir: Path) -> None:
    block, _ = synthesize_session("neutral:12", seed=9)
    path = tmp_path / "flipped.mcap"
    with SessionWriter(path) as w:
        w.write_layout(SkinLayout.canonical(), log_time_ns=0)
        w.write_frames(block)
    with open(path, "rb") as f:
        chunk = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[3]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    result = runner.invoke(app, ["classify", str(path), "--model", str(random_model_dir)])
    assert result.exit_code == 1
    assert "damaged chunk" in one_error_line(result.output)
    assert not default_output(path).exists() and not list(tmp_path.glob(".*tmp"))


def test_frames_out_of_file_order_fall_back_to_the_index(tmp_path: Path, model) -> None:
    block, _ = synthesize_session("comfort:12", seed=10)
    half = len(block) // 2
    path = tmp_path / "shuffled.mcap"
    with SessionWriter(path) as w:
        w.write_layout(SkinLayout.canonical(), log_time_ns=0)
        w.write_frames(block[half:])  # the later half first: file order is not time order
        w.flush()
        w.write_frames(block[:half])
    auto = classify_file(path, tmp_path / "auto.mcap", model, ClassifyOptions())
    two = classify_file(path, tmp_path / "two.mcap", model, ClassifyOptions(one_pass=False))
    assert not auto.one_pass and auto.windows == two.windows > 0
    assert raw_messages(tmp_path / "auto.mcap") == raw_messages(tmp_path / "two.mcap")


def test_recorded_sessions_take_the_one_pass_path(classified) -> None:
    _, _, report = classified
    assert json.loads(report.read_text())[0]["one_pass"]
