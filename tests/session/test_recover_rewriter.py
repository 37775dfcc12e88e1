"""recover copies through the one rewriter (salvage rules): a whole file comes back with every record,
as compact as the session writer's (frames re-chunked at the session files' zstd level), and a
channel whose schema is lost loses its messages as orphans, counted, never written undefined."""

from __future__ import annotations

from pathlib import Path

from etouch_tools.session.mcap_io import McapFile
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.recover import recover
from etouch_tools.session.model import SkinLayout
from etouch_tools.session.writer import SessionWriter, session_metadata
from tests.conftest import make_block


def _session(path: Path) -> Path:
    block, layout = make_block(3000, seed=3), SkinLayout.canonical()
    with SessionWriter(path, chunk_size_bytes=64 * 1024) as w:
        w.write_metadata("session", session_metadata(session_id="s", source="test", layout=layout))
        w.write_metadata("rosbag2", {"n": "1"})
        w.write_metadata("rosbag2", {"n": "2"})
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
        w.write_attachment("notes.txt", b"kept", media_type="text/plain", log_time_ns=int(block.log_time_ns[0]))
    return path


def test_a_whole_file_comes_back_whole_and_as_compact(tmp_path: Path) -> None:
    src = _session(tmp_path / "s.mcap")
    report = recover(src, tmp_path / "r.mcap")
    assert not report.data_lost and report.chunks_damaged == 0 and report.orphan_messages == 0
    with SessionReader(src) as a, SessionReader(tmp_path / "r.mcap") as b:
        assert report.messages == {t: n for t, (_ty, n) in a.channels().items()} and b.channels() == a.channels()
        assert b.metadata_records() == a.metadata_records() and b.attachments() == a.attachments()
        assert (b.read_frames().pressure_kpa == a.read_frames().pressure_kpa).all()
    assert report.metadata == 3 and report.attachments == 1
    assert (tmp_path / "r.mcap").stat().st_size <= 1.05 * src.stat().st_size
    with McapFile(tmp_path / "r.mcap") as f:
        assert f.header.library.endswith(" recover") and f.complete and f.summary


def test_messages_of_a_channel_whose_schema_is_lost_are_orphans(tmp_path: Path) -> None:
    from mcap.records import Channel, Message, Schema

    from etouch_tools.session.mcap_out import IndexedWriter

    path = tmp_path / "lost.mcap"
    with path.open("wb") as f:
        w = IndexedWriter(f)
        w.start("", "test")
        w.add_schema(Schema(id=1, name="std_msgs/msg/String", encoding="ros2msg", data=b"string data"))
        w.add_channel(Channel(id=1, topic="/ok", message_encoding="cdr", schema_id=1, metadata={}))
        w.add_channel(Channel(id=2, topic="/lost", message_encoding="cdr", schema_id=7, metadata={}))  # schema 7: nowhere
        for i in range(10):
            w.add_message(Message(channel_id=1 + i % 2, sequence=i, log_time=i, publish_time=i, data=b"\0\1\0\0\1\0\0\0x\0"))
        w.finish()
    report = recover(path, tmp_path / "r.mcap")
    assert report.orphan_messages == 5 and report.messages == {"/ok": 5} and report.data_lost
    assert "5 messages on channels whose definition was lost" in report.problems
    with McapFile(tmp_path / "r.mcap") as f:
        assert {c.topic for c in f.channels.values()} == {"/ok"} and f.statistics.message_count == 5
