"""Session format 2: ClassEstimate on /etouch/class, BehaviourCommand's class_name and response,
`format_version` in the provenance; files of format 1 (EmotionEstimate on /etouch/emotion) still read."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.classify import ClassifyOptions, classify_file
from etouch_tools.classify.behaviour import BehaviourGenerator
from etouch_tools.session import codec
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn import load_model
from etouch_tools.tables.decisions import decision_table

GOLDEN = Path(__file__).parents[1] / "golden"
V1_FILE = GOLDEN / "session-v1.etouch.mcap"  # written by etouch-tools 0.1.0 (main at be87ac0), see the .json's note
V1_VALUES = json.loads((GOLDEN / "session-v1.expected.json").read_text())

# ClassEstimate and BehaviourCommand of these values, as format 2 writes them
ESTIMATE = dict(window_start_ns=500_000_000, window_end_ns=1_500_000_000, class_name="tap", class_id=1, confidence=0.75,
                class_names=["pat", "tap"], probabilities=np.array([0.25, 0.75], np.float32), model_id="m1")
ESTIMATE_HEX = ("00010000010000000065cd1d05000000736b696e00000000000000000065cd1d00000000002f68590000000004000000746170"
                "00010000000000403f0200000004000000706174000400000074617000020000000000803e0000403f030000006d3100")
COMMAND = dict(class_name="tap", confidence=0.5, grip_force_n=2.0, response_delay_s=0.25, interaction_intensity=0.5,
               response="hold_still")
COMMAND_HEX = ("00010000010000000065cd1d05000000736b696e0000000004000000746170000000003f000000400000803e0000003f0b000000"
               "686f6c645f7374696c6c00")


def test_the_new_types_are_pinned_by_golden_bytes() -> None:
    stamp = dict(stamp_ns=1_500_000_000, frame_id="skin")
    assert codec.encode_class_estimate(**stamp, **ESTIMATE).hex() == ESTIMATE_HEX
    assert codec.encode_behaviour_command(**stamp, **COMMAND).hex() == COMMAND_HEX
    assert codec.encode(wk.MSG_CLASS_ESTIMATE, header=(1_500_000_000, "skin"), **ESTIMATE).hex() == ESTIMATE_HEX


def test_a_format_1_file_reads_into_the_same_values() -> None:
    with SessionReader(V1_FILE) as r:
        assert r.format_version == 1
        as_written = r.channels(as_written=True)
        assert as_written["/etouch/emotion"][0] == "etouch_msgs/msg/EmotionEstimate"
        assert r.channels()[wk.TOPIC_CLASS] == (wk.MSG_CLASS_ESTIMATE, len(V1_VALUES["estimates"]))
        estimates = list(r.decoded(wk.TOPIC_CLASS))
        commands = list(r.decoded(wk.TOPIC_BEHAVIOUR))
        frames = r.read_frames()
        spikes = {t: [int(m.spike_count) for _, m in r.decoded(t)] for t in (wk.TOPIC_INPUT_SPIKES, wk.TOPIC_HIDDEN_SPIKES)}
        labels = [[x.class_name, x.start_time_ns, x.end_time_ns, x.gesture] for x in r.labels()]
    got = [dict(log_time_ns=t, window_start_ns=int(m.window_start_ns), window_end_ns=int(m.window_end_ns),
                class_name=m.class_name, class_id=int(m.class_id), confidence=float(m.confidence),
                class_names=list(m.class_names), probabilities=[float(p) for p in m.probabilities], model_id=m.model_id)
           for t, m in estimates]
    assert got == V1_VALUES["estimates"]
    # format 1's BehaviourCommand `emotion` and `gesture` are format 2's `class_name` and `response`
    assert [dict(log_time_ns=t, emotion=m.class_name, confidence=float(m.confidence), grip_force_n=float(m.grip_force_n),
                 response_delay_s=float(m.response_delay_s), interaction_intensity=float(m.interaction_intensity),
                 gesture=m.response) for t, m in commands] == V1_VALUES["behaviour"]
    assert len(frames) == V1_VALUES["frames"]
    assert float(frames.pressure_kpa.astype(np.float64).sum()) == V1_VALUES["pressure_sum"]
    assert spikes == V1_VALUES["spikes"] and labels == V1_VALUES["labels"]


def test_format_1_messages_are_the_bytes_format_2_writes() -> None:
    """Old and new types share their byte layout: the encoders of format 2 rebuild format 1's messages."""
    with SessionReader(V1_FILE) as r:
        pairs = [(m, codec.decode(m.msgtype, m.data)) for m in r.iter_raw([wk.TOPIC_CLASS, wk.TOPIC_BEHAVIOUR])]
    assert {m.topic for m, _ in pairs} == {wk.TOPIC_CLASS, wk.TOPIC_BEHAVIOUR}
    for raw, msg in pairs:
        stamp = dict(stamp_ns=codec.stamp_ns(msg.header), frame_id=msg.header.frame_id)
        if raw.topic == wk.TOPIC_CLASS:
            again = codec.encode_class_estimate(**stamp, **{k: getattr(msg, k) for k in ESTIMATE})
        else:
            again = codec.encode_behaviour_command(**stamp, **{k: getattr(msg, k) for k in COMMAND})
        assert again == raw.data


def test_the_decision_table_of_a_format_1_file_names_responses() -> None:
    table = decision_table(V1_FILE).data
    assert "behaviour_emotion" not in table and "gesture" not in table
    assert table["response_class"] == [b["emotion"] for b in V1_VALUES["behaviour"]]
    assert table["response"] == [b["gesture"] for b in V1_VALUES["behaviour"]]
    assert table["estimate"] == [e["class_name"] for e in V1_VALUES["estimates"]]


def test_classify_writes_format_2_and_replaces_format_1_channels(tmp_path: Path) -> None:
    """Re-classifying a format-1 output: its /etouch/emotion goes, /etouch/class comes, same values."""
    out = tmp_path / "again.etouch.mcap"
    classify_file(V1_FILE, out, load_model(None), ClassifyOptions(window_s=1.0, hop_s=0.125))
    with SessionReader(out) as r:
        topics = r.channels(as_written=True)
        assert "/etouch/emotion" not in topics and topics[wk.TOPIC_CLASS][0] == wk.MSG_CLASS_ESTIMATE
        assert r.format_version == wk.FORMAT_VERSION == 2
        schema = next(s for s in r.mcap.schemas.values() if s.name == wk.MSG_CLASS_ESTIMATE)
        assert bytes(schema.data).decode() == codec.msgdef(wk.MSG_CLASS_ESTIMATE)
        assert "string response" in codec.msgdef(wk.MSG_BEHAVIOUR_COMMAND)
        responses = json.loads(r.metadata()[wk.METADATA_PROVENANCE]["responses"])
        assert responses["neutral"] == "hold_still"
        probs = [[float(p) for p in m.probabilities] for _, m in r.decoded(wk.TOPIC_CLASS)]
    assert probs == [e["probabilities"] for e in V1_VALUES["estimates"]]


@pytest.mark.parametrize(("classes", "behaviour_map", "rest"), [
    (wk.EMOTIONS, None, "neutral"),  # the built-in map: neutral's entry is hold_still
    (("tap", "idle", "pat"), {"idle": {"response": "hold_still"}, "pat": {"response": "pat_back"}}, "idle"),
    (("tap", "neutral"), {"neutral": {"response": "wave"}, "tap": {"response": "look"}}, None),  # no hold_still entry
])
def test_the_rest_class_is_the_maps_hold_still_entry(classes, behaviour_map, rest) -> None:
    gen = BehaviourGenerator(class_names=classes, behaviour_map=behaviour_map)
    leader = np.eye(len(classes))[0]  # the first class leads the first estimate
    first = gen.decide(0, leader, touch_intensity=0.5)
    assert first.class_name == (rest or classes[0])


def test_a_map_of_format_1_still_reads() -> None:
    old = BehaviourGenerator(class_names=("a", "b"), behaviour_map={"a": {"gesture": "wave"}, "b": {"response": "nod"}})
    assert [old.table[c].name for c in ("a", "b")] == ["wave", "nod"]
    assert old.table_json()["a"]["response"] == "wave"


def test_the_view_of_a_format_1_file_shows_its_classes_and_responses(tmp_path: Path) -> None:
    from view_sessions import rrd_column

    from etouch_tools.view import entities as ent
    from etouch_tools.view import export_rrd

    report = export_rrd(V1_FILE, tmp_path / "v1.rrd")
    assert report.class_windows == report.decisions == len(V1_VALUES["estimates"]) and not report.missing
    _t, _f, states = rrd_column(tmp_path / "v1.rrd", ent.ESTIMATE, "StateChange:state")
    assert [s[0] for s in states.to_pylist()] == [e["class_name"] for e in V1_VALUES["estimates"]]
    _t, _f, responses = rrd_column(tmp_path / "v1.rrd", ent.RESPONSE, "StateChange:state")
    assert [s[0] for s in responses.to_pylist()] == [b["gesture"] for b in V1_VALUES["behaviour"]]


def test_skip_existing_redoes_an_output_of_another_format(tmp_path: Path, monkeypatch) -> None:
    from etouch_tools.fleet.work import up_to_date

    src, dst = tmp_path / "s.mcap", tmp_path / "s.etouch.mcap"
    src.write_bytes((GOLDEN / "session-v1.etouch.mcap").read_bytes())
    model, options = load_model(None), ClassifyOptions(window_s=1.0, hop_s=0.125)
    classify_file(src, dst, model, options)
    assert up_to_date(src, dst, model, options)
    monkeypatch.setattr(wk, "FORMAT_VERSION", wk.FORMAT_VERSION + 1)  # as the next format will be
    assert not up_to_date(src, dst, model, options)
