"""Frames written in bulk (`IndexedWriter.add_equal_messages`, under SessionWriter.write_frames) are
the bytes of one message at a time."""

from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import make_block
from mcap.reader import make_reader
from mcap.records import Message

from etouch_tools import wellknown as wk
from etouch_tools.session import codec
from etouch_tools.session.mcap_out import IndexedWriter
from etouch_tools.session.model import SkinLayout
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter


def _file(write) -> bytes:
    out = io.BytesIO()
    writer = SessionWriter(out, flush_interval_s=1e9)  # no time-based flushes: the bytes do not depend on speed
    write(writer)
    writer.close()
    return out.getvalue()


def test_bulk_frames_equal_per_message_frames():
    layout = SkinLayout.canonical()
    block = make_block(3000, layout=layout)

    def bulk(writer):
        writer.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        writer.write_frames(block[:777])  # a block boundary inside a chunk
        writer.write_frames(block[777:])

    def one_by_one(writer):
        writer.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        buf, size = codec.encode_frames(block, frame_id=writer.frame_id)
        for i, t in enumerate(block.log_time_ns.tolist()):
            writer.write_raw(wk.TOPIC_FRAME, bytes(buf[i * size : (i + 1) * size]), log_time_ns=t)

    data = _file(bulk)
    assert data == _file(one_by_one)
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary.statistics.message_count == 3001 and len(summary.chunk_indexes) > 5


def test_bulk_frames_read_back(tmp_path):
    layout = SkinLayout.canonical()
    block = make_block(1000, layout=layout)
    with SessionWriter(tmp_path / "s.mcap") as writer:
        writer.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        writer.write_frames(block)
    with SessionReader(tmp_path / "s.mcap") as reader:
        back = reader.read_frames()
    np.testing.assert_array_equal(back.pressure_kpa, block.pressure_kpa)
    np.testing.assert_array_equal(back.log_time_ns, block.log_time_ns)


@pytest.mark.parametrize(("span_ns", "chunk_size_bytes"), [(None, 4096), (2_000_000_000, 4096), (500_000_000, 1 << 20), (1, 1 << 20)])
def test_indexed_writer_bulk_equals_one_by_one(span_ns, chunk_size_bytes):
    """Chunks close on size and on time span alike, with jittered and backwards log times."""
    rng = np.random.default_rng(3)
    n, size = 700, 37
    datas = rng.integers(0, 256, (n, size), dtype=np.uint8)
    times = (np.arange(n, dtype=np.int64) * 10_000_000 + rng.integers(-30_000_000, 30_000_000, n)).clip(0)

    def written(bulk: bool) -> bytes:
        out = io.BytesIO()
        w = IndexedWriter(out, chunk_size_bytes=chunk_size_bytes, chunk_span_ns=span_ns)
        w.start("ros2", "test")
        w.add_message(Message(channel_id=2, sequence=0, log_time=5, publish_time=5, data=b"x"))
        for lo, hi in [(0, 1), (1, 333), (333, n)]:
            if bulk:
                w.add_equal_messages(1, datas[lo:hi], times[lo:hi], first_sequence=lo)
            else:
                for i in range(lo, hi):
                    t = int(times[i])
                    w.add_message(Message(channel_id=1, sequence=i, log_time=t, publish_time=t, data=datas[i].tobytes()))
        w.finish()
        return out.getvalue()

    assert written(True) == written(False)
