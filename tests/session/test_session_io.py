"""Session files: round trips, the fast codec against rosbags, truncation, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from etouch_tools import wellknown as wk
from etouch_tools.errors import CorruptRecordingError, InvalidDataError, LayoutMismatchError, SchemaMismatchError
from etouch_tools.session import codec
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter

from conftest import START_NS, make_block, without_summary, write_session

finite_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@st.composite
def frame_blocks(draw):
    n = draw(st.integers(1, 40))
    rows, cols = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    k, m = draw(st.integers(0, 4)), draw(st.integers(0, 4))
    gaps = draw(arrays(np.int64, n, elements=st.integers(1, 10**9)))
    return FrameBlock(
        START_NS + np.cumsum(gaps),
        draw(arrays(np.uint64, n, elements=st.integers(0, 2**64 - 1))),
        draw(arrays(np.float32, (n, rows, cols), elements=finite_f32)),
        draw(arrays(np.float32, (n, k), elements=finite_f32)),
        draw(arrays(np.float32, (n, m), elements=finite_f32)),
    )


def layout_for(block: FrameBlock) -> SkinLayout:
    return SkinLayout(
        rows=block.rows,
        cols=block.cols,
        sample_rate_hz=200.0,
        sensor_model="test",
        temperature_names=tuple(f"T{i}" for i in range(block.temperature_c.shape[1])),
        electrostatic_names=tuple(f"E{i}" for i in range(block.electrostatic.shape[1])),
    )


def assert_blocks_equal(a: FrameBlock, b: FrameBlock) -> None:
    """Bit for bit, so -0.0 and 0.0 differ."""
    assert np.array_equal(a.log_time_ns, b.log_time_ns)
    assert np.array_equal(a.sequence, b.sequence)
    for name in ("pressure_kpa", "temperature_c", "electrostatic"):
        assert getattr(a, name).shape == getattr(b, name).shape
        assert np.array_equal(getattr(a, name).view(np.uint32), getattr(b, name).view(np.uint32)), name


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(block=frame_blocks(), frame_id=st.text(max_size=12).filter(lambda s: "\x00" not in s))
def test_frames_written_are_frames_read(tmp_path: Path, block: FrameBlock, frame_id: str) -> None:
    path = tmp_path / "roundtrip.mcap"
    layout = layout_for(block)
    with SessionWriter(path, frame_id=frame_id) as w:
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
    with SessionReader(path) as r:
        assert not r.truncated
        assert r.layout() == layout
        assert_blocks_equal(r.read_frames(), block)


@settings(max_examples=40, deadline=None)
@given(block=frame_blocks())
def test_vectorised_codec_matches_rosbags(block: FrameBlock) -> None:
    buf, size = codec.encode_frames(block, frame_id="skin")
    for i in range(len(block)):
        reference = codec.encode(
            wk.MSG_TACTILE_FRAME,
            header=(int(block.log_time_ns[i]), "skin"),
            sequence=int(block.sequence[i]),
            rows=block.rows,
            cols=block.cols,
            pressure=block.pressure_kpa[i].ravel(),
            temperature=block.temperature_c[i],
            electrostatic=block.electrostatic[i],
        )
        assert bytes(buf[i * size : (i + 1) * size]) == reference
    raws = [bytes(buf[i * size : (i + 1) * size]) for i in range(len(block))]
    assert_blocks_equal(codec.decode_frames(raws), block)


def test_mixed_frame_layouts_decode_through_the_slow_path() -> None:
    a, b = make_block(3), make_block(2, layout=SkinLayout(rows=2, cols=3, sample_rate_hz=10, sensor_model="x"))
    raws = []
    for block in (a, b):
        buf, size = codec.encode_frames(block, frame_id="skin")
        raws += [bytes(buf[i * size : (i + 1) * size]) for i in range(len(block))]
    with pytest.raises(LayoutMismatchError, match="change shape"):  # one block holds one grid shape
        codec.decode_frames(raws)
    assert_blocks_equal(codec.decode_frames(raws[:3]), a)


def test_golden_frame_bytes() -> None:
    """The wire format of a TactileFrame is fixed; a change here breaks every reader of old files."""
    block = FrameBlock(
        np.array([1_700_000_000_250_000_000]), np.array([7], np.uint64),
        np.array([[[0.5, 1.0], [2.0, -0.0]]], np.float32), np.array([[31.25]], np.float32), np.array([[0.125, 1.0]], np.float32),
    )
    buf, _ = codec.encode_frames(block, frame_id="skin")
    golden = (Path(__file__).parents[1] / "golden" / "tactile_frame.cdr.hex").read_text().strip()
    assert bytes(buf).hex() == golden


def test_schema_embeds_the_commented_msg_text(session_file: Path) -> None:
    from mcap.reader import make_reader

    with open(session_file, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    frame = schemas[wk.MSG_TACTILE_FRAME]
    assert frame.encoding == "ros2msg"
    text = frame.data.decode()
    assert "float32[] pressure        # kPa" in text and "MSG: std_msgs/Header" in text
    assert (codec.msg_dir() / "TactileFrame.msg").read_text().strip() in text
    with open(session_file, "rb") as f:
        header = make_reader(f).get_header()
    assert header.profile == "ros2"


def test_metadata_and_labels_round_trip(session_file: Path) -> None:
    with SessionReader(session_file) as r:
        meta = r.metadata()
        assert meta[wk.METADATA_LABEL_MAP] == wk.LABEL_MAP
        assert meta["session"]["session_id"] == "session"
        (label,) = r.labels()
        assert (label.class_name, label.class_id, label.gesture) == ("comfort", 2, "slow stroke")
        assert r.channels()[wk.TOPIC_FRAME] == (wk.MSG_TACTILE_FRAME, 2000)


INDEPENDENT_READER = r"""
import json, sys
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
out = {"topics": {}, "first_pressure": None, "labels": []}
with AnyReader([Path(sys.argv[1])], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
    for conn, t, raw in reader.messages():
        msg = reader.deserialize(raw, conn.msgtype)
        out["topics"][conn.topic] = conn.msgtype
        if conn.topic == "/etouch/skin/frame" and out["first_pressure"] is None:
            out["first_pressure"] = [float(v) for v in msg.pressure]
            out["first_stamp"] = [msg.header.stamp.sec, msg.header.stamp.nanosec, t]
        if conn.topic == "/etouch/label/truth":
            out["labels"].append([msg.class_name, int(msg.start_time_ns), int(msg.end_time_ns)])
        if conn.topic == "/etouch/skin/layout":
            out["grid"] = [int(msg.rows), int(msg.cols), list(msg.temperature_names)[:2]]
assert not any(m.startswith("etouch_tools") for m in sys.modules)
print(json.dumps(out))
"""


def test_file_decodes_with_rosbags_alone(session_file: Path, tmp_path: Path) -> None:
    """Nothing but the file: a process that never imports etouch_tools reads every channel."""
    script = tmp_path / "independent.py"
    script.write_text(INDEPENDENT_READER)
    done = subprocess.run([sys.executable, str(script), str(session_file)], capture_output=True, text=True, cwd=tmp_path, check=True)
    seen = json.loads(done.stdout)
    with SessionReader(session_file) as r:
        frames = r.read_frames()
        (label,) = r.labels()
    assert seen["topics"] == {wk.TOPIC_LAYOUT: wk.MSG_SKIN_LAYOUT, wk.TOPIC_LABEL_TRUTH: wk.MSG_TOUCH_LABEL, wk.TOPIC_FRAME: wk.MSG_TACTILE_FRAME}
    assert np.array_equal(np.array(seen["first_pressure"], np.float32), frames.pressure_kpa[0].ravel())
    sec, nanosec, log_time = seen["first_stamp"]
    assert sec * 10**9 + nanosec == log_time == frames.log_time_ns[0]
    assert seen["labels"] == [["comfort", label.start_time_ns, label.end_time_ns]]
    assert seen["grid"] == [12, 12, ["T00", "T01"]]


def test_truncated_file_yields_every_complete_chunk(tmp_path: Path) -> None:
    block = make_block(3000)
    path = write_session(tmp_path / "whole.mcap", block, chunk_size_bytes=32 * 1024)
    data = path.read_bytes()
    for cut in (len(data) // 5, len(data) // 2, len(data) - 300, len(data) - 9):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        with SessionReader(cut_path) as r:
            assert r.truncated
            frames = r.read_frames()
            assert r.layout().rows == 12
            assert r.metadata()[wk.METADATA_LABEL_MAP] == wk.LABEL_MAP  # written first, so it survives
            assert r.channels()[wk.TOPIC_FRAME] == (wk.MSG_TACTILE_FRAME, len(frames))
        n = len(frames)
        assert 0 < n <= 3000
        assert_blocks_equal(frames, block[:n])  # a prefix, bit for bit
        if cut >= len(data) - 300:  # the cut fell in the summary: nothing lost
            assert n == 3000
        assert r.scan.chunks_read > 0


def test_damaged_chunk_fails_loudly_in_an_indexed_file(tmp_path: Path) -> None:
    path = write_session(tmp_path / "s.mcap", make_block(3000), chunk_size_bytes=32 * 1024)
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptRecordingError, match="recover"):
        with SessionReader(path) as r:
            r.read_frames()


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"", "empty file"), (b"PK\x03\x04 not a session", "not an MCAP file"), (b"\x89MCAP0\r\n", "no skin layout")],
)
def test_non_sessions_are_refused_with_one_clear_line(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises((CorruptRecordingError, SchemaMismatchError), match=message):
        with SessionReader(path) as r:
            r.layout()
    assert path.read_bytes() == content  # inputs are never modified


def test_foreign_schema_on_our_topic_is_a_schema_mismatch(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel(wk.TOPIC_FRAME, "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00\x01\x00\x00\x00\x00")
        w.finish()
    with pytest.raises(SchemaMismatchError, match="carries std_msgs/msg/String"):
        SessionReader(path)


def test_nan_frames_are_refused_on_write_and_named_on_read(tmp_path: Path) -> None:
    block = make_block(10)
    block.pressure_kpa[4, 1, 1] = np.nan
    with SessionWriter(tmp_path / "w.mcap") as w, pytest.raises(InvalidDataError, match="frame 4"):
        w.write_frames(block)
    path = tmp_path / "nan.mcap"  # a foreign writer could still store them
    with SessionWriter(path) as w:
        buf, size = codec.encode_frames(block, frame_id="skin")
        for i, t in enumerate(block.log_time_ns):
            w.write_raw(wk.TOPIC_FRAME, bytes(buf[i * size : (i + 1) * size]), log_time_ns=int(t))
    with SessionReader(path) as r, pytest.raises(InvalidDataError, match="sequence 4"):
        r.read_frames()


def test_writer_refuses_frames_that_do_not_fit_the_layout(tmp_path: Path) -> None:
    with SessionWriter(tmp_path / "w.mcap") as w:
        w.write_layout(SkinLayout.canonical(), log_time_ns=0)
        with pytest.raises(LayoutMismatchError, match="8x8"):
            w.write_frames(make_block(3, layout=SkinLayout(rows=8, cols=8, sample_rate_hz=200, sensor_model="x")))


def test_writer_flushes_within_the_interval(tmp_path: Path) -> None:
    """Frames written before a flush are on disk even though the file is never closed."""
    path = tmp_path / "open.mcap"
    w = SessionWriter(path, flush_interval_s=0.0)
    w.write_layout(SkinLayout.canonical(), log_time_ns=START_NS)
    w.write_frames(make_block(50))
    with SessionReader(path) as r:  # the writer is still open: no summary yet
        assert r.truncated and len(r.read_frames()) == 50
    w.close()


@pytest.mark.parametrize("chunk_size_bytes", [1 << 20, 8 * 1024])
def test_frames_come_back_in_log_time_order_whatever_the_file_order(tmp_path: Path, chunk_size_bytes: int) -> None:
    """Within one chunk (sorted per chunk) and across overlapping chunks (the index's merge)."""
    block = make_block(400)
    order = np.random.default_rng(3).permutation(400)
    path = tmp_path / "shuffled.mcap"
    with SessionWriter(path, chunk_size_bytes=chunk_size_bytes) as w:
        buf, size = codec.encode_frames(block, frame_id="skin")
        for i in order:
            w.write_raw(wk.TOPIC_FRAME, bytes(buf[i * size : (i + 1) * size]), log_time_ns=int(block.log_time_ns[i]))
    with SessionReader(path) as r:
        assert_blocks_equal(r.read_frames(), block)


def test_a_label_written_late_keeps_the_chunk_by_chunk_path(tmp_path: Path) -> None:
    """A recorder writes a segment's label when the segment ends: its early log time sits among
    later frames, but only frame times decide whether chunks can be read in file order."""
    block = make_block(3000)
    path = tmp_path / "late_label.mcap"
    with SessionWriter(path, chunk_size_bytes=32 * 1024) as w:
        w.write_layout(SkinLayout.canonical(), log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block[:2000])
        w.write_label(TouchLabel("stress", int(block.log_time_ns[0]), int(block.log_time_ns[1999])))
        w.write_frames(block[2000:])
    with SessionReader(path) as r:
        assert r._frame_chunks_in_time_order() is not None
        assert_blocks_equal(r.read_frames(), block)


def test_frame_blocks_have_the_asked_size(tmp_path: Path) -> None:
    path = write_session(tmp_path / "s.mcap", make_block(1000), chunk_size_bytes=64 * 1024)
    with SessionReader(path) as r:
        sizes = [len(b) for b in r.iter_frame_blocks(frames_per_block=128)]
    assert sizes == [128] * 7 + [104]


def test_a_damaged_footer_is_read_like_a_truncated_file(tmp_path: Path) -> None:
    block = make_block(500)
    path = write_session(tmp_path / "s.mcap", block)
    data = bytearray(path.read_bytes())
    footer = len(data) - 8 - 29  # Footer: opcode, length, summary_start, summary_offset_start, crc; then magic
    data[footer + 9 : footer + 17] = (len(data) * 4).to_bytes(8, "little")  # summary_start past the end
    path.write_bytes(bytes(data))
    with SessionReader(path) as r:
        assert r.truncated and "summary unreadable" in r.scan.reason
        assert_blocks_equal(r.read_frames(), block)


def test_a_whole_file_without_a_summary_is_complete_not_truncated(tmp_path: Path) -> None:
    block = make_block(3000)
    data = write_session(tmp_path / "s.mcap", block, chunk_size_bytes=32 * 1024).read_bytes()
    path = tmp_path / "unindexed.mcap"
    path.write_bytes(without_summary(data))
    with SessionReader(path) as r:
        assert not r.truncated
        assert_blocks_equal(r.read_frames(), block)
        assert r.channels()[wk.TOPIC_FRAME] == (wk.MSG_TACTILE_FRAME, 3000)
        assert r.scan.chunks_read > 1 and r.scan.chunks_damaged == 0


def test_a_damaged_chunk_in_an_unindexed_file_is_reported(tmp_path: Path) -> None:
    from etouch_tools.session.summary import summarize

    block = make_block(3000)
    data = bytearray(without_summary(write_session(tmp_path / "s.mcap", block, chunk_size_bytes=32 * 1024).read_bytes()))
    data[len(data) // 2] ^= 0xFF  # inside a compressed chunk
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    summary = summarize(path)
    assert summary.truncated and summary.damage
    assert 0 < summary.frames < 3000
