"""`recover`: every complete chunk kept, damaged chunks skipped and counted, never writes its input."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import breakup_chunk
from mcap.records import Chunk, Message

from etouch_tools import wellknown as wk
from etouch_tools.session.recover import recover
from etouch_tools.session.reader import SessionReader
from tests.conftest import make_block, write_session

CLI = [sys.executable, "-m", "etouch_tools"]


@pytest.fixture(scope="module")
def many_chunks(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """3000 frames in ~10 chunks (small chunk size), plus layout, label and metadata."""
    path = tmp_path_factory.mktemp("rec") / "whole.mcap"
    block = make_block(3000, seed=4)
    write_session(path, block, chunk_size_bytes=64 * 1024)
    _SPANS[path] = chunk_spans(path)
    assert len(_SPANS[path]) >= 8
    return path, block.sequence


_SPANS: dict[Path, list] = {}


def chunk_spans(path: Path) -> list[tuple[int, int, list[int]]]:
    """(start offset, end offset, frame sequences) of every chunk, from the whole file's index."""
    from etouch_tools.session import codec

    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        frame_channel = next(cid for cid, ch in summary.channels.items() if ch.topic == wk.TOPIC_FRAME)
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            from mcap.data_stream import ReadDataStream

            chunk = Chunk.read(ReadDataStream(f))
            seqs = [int(codec.decode_frames([m.data]).sequence[0]) for m in breakup_chunk(chunk) if isinstance(m, Message) and m.channel_id == frame_channel]
            out.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length, seqs))
    return out


def frame_sequences(path: Path) -> list[int]:
    with SessionReader(path) as r:
        assert not r.truncated
        return [int(s) for b in r.iter_frame_blocks() for s in b.sequence]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=60)


@pytest.mark.slow
def test_whole_file_exit_0_and_identical_content(many_chunks, tmp_path) -> None:
    src, seqs = many_chunks
    res = run("recover", str(src), "-o", str(tmp_path / "out.mcap"))
    assert res.returncode == 0, res.stderr
    assert "whole" in res.stdout
    with SessionReader(src) as a, SessionReader(tmp_path / "out.mcap") as b:
        fa, fb = a.read_frames(), b.read_frames()
        assert fa.pressure_kpa.tobytes() == fb.pressure_kpa.tobytes() and (fa.log_time_ns == fb.log_time_ns).all()
        assert a.metadata() == b.metadata() and a.layout() == b.layout()


@pytest.mark.parametrize("fraction", [0.05, 0.33, 0.5, 0.9, 0.999])
@pytest.mark.slow
def test_truncated_keeps_every_complete_chunk(many_chunks, tmp_path, fraction) -> None:
    src, _ = many_chunks
    data = src.read_bytes()
    cut = int(len(data) * fraction)
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    expected = [s for start, end, seqs in _SPANS[src] if end <= cut for s in seqs]
    report = recover(tmp_path / "cut.mcap", tmp_path / "fixed.mcap")
    assert report.data_lost
    assert frame_sequences(tmp_path / "fixed.mcap") == expected
    assert run("recover", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "fixed2.mcap")).returncode == 3


@given(st.floats(0.02, 0.999))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@pytest.mark.slow
def test_any_cut_gives_a_valid_prefix(many_chunks, tmp_path, fraction) -> None:
    src, seqs = many_chunks
    data = src.read_bytes()
    cut = int(len(data) * fraction)
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    out = tmp_path / "fixed.mcap"
    out.unlink(missing_ok=True)
    recover(tmp_path / "cut.mcap", out)
    got = frame_sequences(out)
    complete = sum(len(s) for _, end, s in _SPANS[src] if end <= cut)
    assert got == seqs.tolist()[: len(got)] and len(got) >= complete


def test_flipped_byte_skips_only_that_chunk(many_chunks, tmp_path) -> None:
    src, seqs = many_chunks
    spans = _SPANS[src]
    start, end, lost = spans[3]
    data = bytearray(src.read_bytes())
    data[(start + end) // 2] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    report = recover(tmp_path / "bad.mcap", tmp_path / "fixed.mcap")
    assert report.chunks_damaged == 1 and report.data_lost
    assert frame_sequences(tmp_path / "fixed.mcap") == [s for s in seqs.tolist() if s not in set(lost)]


def test_damaged_record_framing_resynchronises(many_chunks, tmp_path) -> None:
    src, seqs = many_chunks
    spans = _SPANS[src]
    start, _end, lost = spans[2]
    data = bytearray(src.read_bytes())
    data[start : start + 9] = b"\xee" * 9  # opcode and length of chunk 2 destroyed
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    report = recover(tmp_path / "bad.mcap", tmp_path / "fixed.mcap")
    assert report.resyncs >= 1 and report.data_lost
    got = frame_sequences(tmp_path / "fixed.mcap")
    later = [s for _, _, ss in spans[3:] for s in ss]
    assert set(later) <= set(got) and not set(lost) & set(got)


@pytest.mark.slow
def test_never_writes_over_its_input_and_leaves_it_unchanged(many_chunks, tmp_path) -> None:
    src, _ = many_chunks
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    digest = hashlib.sha256(cut.read_bytes()).hexdigest()
    res = run("recover", str(cut), "-o", str(cut))
    assert res.returncode == 1 and "input" in res.stderr and "Traceback" not in res.stderr
    (tmp_path / "link.mcap").symlink_to(cut)
    assert run("recover", str(cut), "-o", str(tmp_path / "link.mcap"), "--overwrite").returncode == 1
    assert hashlib.sha256(cut.read_bytes()).hexdigest() == digest
    other = tmp_path / "exists.mcap"
    other.write_bytes(b"keep")
    assert run("recover", str(cut), "-o", str(other)).returncode == 1 and other.read_bytes() == b"keep"
    assert run("recover", str(cut), "-o", str(other), "--overwrite").returncode == 3
    assert hashlib.sha256(cut.read_bytes()).hexdigest() == digest


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n"])
@pytest.mark.slow
def test_bad_input_one_line_exit_1(tmp_path, content) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    res = run("recover", str(bad), "-o", str(tmp_path / "out.mcap"))
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "out.mcap").exists()
