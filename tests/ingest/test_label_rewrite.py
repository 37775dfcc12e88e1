"""`label` copies a session through the one rewriter: every record kept as it was (a repeated metadata
record under its own name, attachments, frame chunks verbatim), only the truth labels replaced."""

from __future__ import annotations

from pathlib import Path

from etouch_tools import wellknown as wk
from etouch_tools.ingest.segments import label_file
from etouch_tools.session.mcap_io import McapFile
from etouch_tools.session.model import SkinLayout, TouchLabel
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter, session_metadata
from tests.conftest import make_block


def _session(path: Path) -> Path:
    block = make_block(1200)
    layout = SkinLayout.canonical()
    t0 = int(block.log_time_ns[0])
    with SessionWriter(path, chunk_size_bytes=64 * 1024) as w:
        w.write_metadata("session", session_metadata(session_id="s", source="test", layout=layout))
        w.write_metadata("rosbag2", {"n": "1"})
        w.write_metadata("rosbag2", {"n": "2"})  # rosbag2 writes two records of one name
        w.write_layout(layout, log_time_ns=t0)
        w.write_label(TouchLabel("stress", t0, t0 + 1_000_000_000))
        w.write_frames(block)
        w.write_attachment("notes.txt", b"kept", media_type="text/plain", log_time_ns=t0)
    return path


def test_label_keeps_every_record_and_replaces_only_the_truth(tmp_path: Path) -> None:
    src = _session(tmp_path / "s.mcap")
    (tmp_path / "seg.csv").write_text("start_s,end_s,label\n0.5,1.5,comfort\n2,3,rest\n")
    label_file(src, tmp_path / "seg.csv", out=tmp_path / "l.mcap")
    with SessionReader(tmp_path / "l.mcap") as out, SessionReader(src) as before:
        records = out.metadata_records()
        assert [n for n, _v in records].count("rosbag2") == 2 and "rosbag2#2" not in [n for n, _v in records]
        assert [v for n, v in records if n == "rosbag2"] == [{"n": "1"}, {"n": "2"}]
        assert out.attachments() == {"notes.txt": b"kept"}
        assert [lab.class_name for lab in out.labels()] == ["comfort", "rest"]
        assert (out.read_frames().pressure_kpa == before.read_frames().pressure_kpa).all()
        assert out.metadata()[wk.METADATA_LABEL_MAP] == {"0": "comfort", "1": "rest"}
    with McapFile(src) as a, McapFile(tmp_path / "l.mcap") as b:
        frame_chunks = [c for c in a.chunks if len(c.index) == 1]  # chunks of frames alone
        assert frame_chunks
        raw_a = {a.raw(c.offset, c.end) for c in frame_chunks}
        assert raw_a <= {b.raw(c.offset, c.end) for c in b.chunks}  # copied verbatim
        assert b.header.library.endswith(" label")
