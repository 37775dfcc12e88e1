"""Hostile files through the real CLI, under an address-space cap: decompression bombs for every
compression, lying length and offset fields in every record type of a session the project's own
writer made, cut chunks. Each must give one line (no traceback), the documented exit code, and
stay under a peak RSS bound (issue 25 items 1-3, issue 21 item 5)."""

from __future__ import annotations

import json
import os
import resource
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import zstandard
from mcap.records import ChunkIndex

from etouch_tools import wellknown as wk
from etouch_tools.session.mcap_io import FRAME, McapFile, Op, chunk_ref, records
from etouch_tools.session.mcap_out import IndexedWriter
from etouch_tools.session.model import TouchLabel
from etouch_tools.session.writer import session_metadata
from tests.conftest import make_block
from tests.peak_rss import CLI, split_peak

AS_CAP = 2 << 30  # address-space cap of every hostile run
RSS_BOUND_MB = 1024  # peak RSS allowed for any input over a limit
BOMB = 3 << 30  # what a bomb chunk expands to




def _wait_capped(proc: subprocess.Popen, timeout_s: float) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pid, status, _usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return
        time.sleep(0.02)
    proc.kill()
    raise subprocess.TimeoutExpired(proc.args, timeout_s)


def run_cli(*args: str, cwd: Path, env: dict | None = None, timeout_s: float = 120,
            as_cap: int = AS_CAP) -> tuple[int, str, str, float]:
    """(exit code, stdout, stderr, peak RSS in MB, measured in the child: tests/peak_rss.py) of one CLI run under an
    address-space cap (AS_CAP unless given)."""
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (as_cap, as_cap))

    out, err = cwd / ".stdout", cwd / ".stderr"
    with open(out, "wb") as fo, open(err, "wb") as fe:
        proc = subprocess.Popen([*CLI, *args], cwd=cwd, stdout=fo, stderr=fe, preexec_fn=cap,
                                env={**os.environ, "COLUMNS": "400", **(env or {})})
        _wait_capped(proc, timeout_s)
    stderr, peak_mb = split_peak(err.read_text())
    return proc.returncode, out.read_text(), stderr, peak_mb


def assert_one_line(stderr: str) -> None:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert all(ln.startswith(("error:", "warning:")) for ln in lines), stderr
    assert sum(ln.startswith("error:") for ln in lines) <= 1, stderr


# -- forging chunks ---------------------------------------------------------------------------


def chunk_record(data: bytes, *, compression: str, usize: int, start_ns: int, end_ns: int, crc: int = 0) -> bytes:
    name = compression.encode()
    body = struct.pack("<QQQI", start_ns, end_ns, usize, crc) + struct.pack("<I", len(name)) + name
    body += struct.pack("<Q", len(data)) + data
    return FRAME.pack(Op.CHUNK, len(body)) + body


def forge(src: Path, dst: Path, make: dict[int, object], *, schemas: dict | None = None) -> Path:
    """A copy of `src` with chunk i replaced by `make[i](ref, records)` (a chunk record's bytes) and
    schemas by `schemas`: written with the project's writer, so the summary and indexes are
    consistent with the forgery."""
    with McapFile(src) as f, open(dst, "wb") as out:
        w = IndexedWriter(out)
        w.start(f.header.profile, "hostile")
        for sid in sorted(f.schemas):
            w.add_schema((schemas or {}).get(sid, f.schemas[sid]))
        for cid in sorted(f.channels):
            w.add_channel(f.channels[cid])
        for i, ref in enumerate(f.chunks):
            raw = f.raw(ref.offset, ref.index_end or ref.end)
            length = ref.length
            if i in make:
                new = make[i](ref, bytes(f.chunk_records(ref)))
                raw, length = new + raw[ref.length :], len(new)
            shift = length - ref.length
            new = chunk_ref(raw[:64], 0, length - FRAME.size)  # the summary tells what the chunk record says
            w.copy_chunk(raw, ChunkIndex(
                message_start_time=ref.start_ns, message_end_time=ref.end_ns, chunk_start_offset=ref.offset,
                chunk_length=length, message_index_offsets={c: off + shift for c, (off, _l) in ref.index.items()},
                message_index_length=(ref.index_end - ref.end) if ref.index_end else 0, compression=new.compression,
                compressed_size=new.data_len, uncompressed_size=new.uncompressed_size))
        for meta in f.metadata:
            w.add_metadata(meta.name, dict(meta.metadata))
        w.finish()
    return dst


def _filler(total: int) -> tuple[bytes, int]:
    """An unknown-opcode record header that makes the records `total` bytes long (one cheap record)."""
    return FRAME.pack(0x80, total - FRAME.size), total - FRAME.size


def zstd_bomb(records_: bytes, total: int, *, honest: bool) -> tuple[bytes, int]:
    head, zeros = _filler(total - len(records_))
    c = zstandard.ZstdCompressor(level=1).compressobj(size=total if honest else -1)
    parts = [c.compress(records_ + head)]
    piece = bytes(64 << 20)
    while zeros > 0:
        parts.append(c.compress(piece[: min(zeros, len(piece))]))
        zeros -= len(piece)
    parts.append(c.flush())
    return b"".join(parts), total if honest else len(records_)


def lz4_bomb(records_: bytes, total: int, *, honest: bool) -> tuple[bytes, int]:
    head, zeros = _filler(total - len(records_))
    c = lz4.frame.LZ4FrameCompressor(block_size=lz4.frame.BLOCKSIZE_MAX4MB, block_linked=False)
    parts = [c.begin(source_size=total if honest else 0), c.compress(records_ + head)]
    piece = bytes(64 << 20)
    while zeros > 0:
        parts.append(c.compress(piece[: min(zeros, len(piece))]))
        zeros -= len(piece)
    parts.append(c.flush())
    return b"".join(parts), total if honest else len(records_)


BOMBS = {"zstd": zstd_bomb, "lz4": lz4_bomb}


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """A real session: metadata, layout, a label, 3000 frames in zstd chunks of 64 KiB, an attachment."""
    from etouch_tools.session.model import SkinLayout
    from etouch_tools.session.writer import SessionWriter

    path = tmp_path_factory.mktemp("hostile") / "real.mcap"
    block, layout = make_block(3000, seed=3), SkinLayout.canonical()
    t0 = int(block.log_time_ns[0])
    with SessionWriter(path, chunk_size_bytes=64 * 1024) as w:
        w.write_metadata("session", session_metadata(session_id="real", source="test", layout=layout, seed=0))
        w.write_metadata(wk.METADATA_LABEL_MAP, wk.LABEL_MAP)
        w.write_layout(layout, log_time_ns=t0)
        w.write_label(TouchLabel("comfort", t0, int(block.log_time_ns[-1]), gesture="stroke"))
        w.write_frames(block)
        w.write_attachment("card.json", b'{"model_id": "m"}', media_type="application/json", log_time_ns=t0)
    return path


_BOMB_CACHE: dict[tuple, Path] = {}


def bomb_file(session: Path, compression: str, *, honest: bool, total: int = BOMB) -> Path:
    key = (compression, honest, total)
    if key not in _BOMB_CACHE:
        def make(ref, recs):  # noqa: ANN001
            data, usize = BOMBS[compression](recs, total, honest=honest)
            return chunk_record(data, compression=compression, usize=usize, start_ns=ref.start_ns, end_ns=ref.end_ns)

        dst = session.with_name(f"bomb-{compression}-{'honest' if honest else 'lying'}-{total >> 20}.mcap")
        _BOMB_CACHE[key] = forge(session, dst, {3: make})
    return _BOMB_CACHE[key]


COMMANDS = {
    "info": lambda f, d: ["info", str(f)],
    "classify": lambda f, d: ["classify", str(f), "-o", str(d / f"{f.stem}.c.mcap")],
    "view": lambda f, d: ["view", str(f), "--save", str(d / f"{f.stem}.rrd")],
    "recover": lambda f, d: ["recover", str(f), "-o", str(d / f"{f.stem}.r.mcap")],
}
RESULTS: list[dict] = []  # what each hostile run measured (printed at the end with -s)


def check_bomb(path: Path, command: str, tmp_path: Path) -> None:
    # view loads the Rerun SDK, which reserves address space it never touches (1.9 GiB virtual once a
    # recording is open, measured): under 2 GiB of
    # address space an ordinary allocation then fails now and then (a MemoryError, not a bomb). The
    # cap is the safety net; the peak RSS below is the measure, held to the same bound.
    as_cap = 2 * AS_CAP if command == "view" else AS_CAP
    code, out, err, peak_mb = run_cli(*COMMANDS[command](path, tmp_path), cwd=tmp_path, as_cap=as_cap)
    RESULTS.append({"file": path.name, "command": command, "exit": code, "peak_rss_mb": round(peak_mb)})
    print(json.dumps(RESULTS[-1]))
    assert_one_line(err)
    assert code == 3, (out, err)
    assert peak_mb < RSS_BOUND_MB, peak_mb
    assert "whole" not in out
    if command == "info":
        assert "chunk at byte" in err and ("limit" in err or "expands past" in err), err


@pytest.mark.slow
def test_bomb_file_is_small_and_real(session) -> None:
    path = bomb_file(session, "zstd", honest=True)
    assert path.stat().st_size < session.stat().st_size + 300_000  # ~100 KB more file for 3 GiB of chunk
    with McapFile(path) as f:
        assert f.complete and f.summary and max(c.uncompressed_size for c in f.chunks) == BOMB


@pytest.mark.parametrize("honest", [True, False], ids=["declared", "lying"])
@pytest.mark.parametrize("compression", ["zstd", "lz4"])
@pytest.mark.slow
def test_bomb_info(session, tmp_path, compression, honest) -> None:
    check_bomb(bomb_file(session, compression, honest=honest), "info", tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["classify", "view", "recover"])
@pytest.mark.parametrize("honest", [True, False], ids=["declared", "lying"])
@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_bomb_commands(session, tmp_path, compression, honest, command) -> None:
    check_bomb(bomb_file(session, compression, honest=honest), command, tmp_path)


@pytest.mark.slow
def test_chunk_limit_is_settable(session, tmp_path) -> None:
    """The limit moves: the session's 64 KiB chunks are over a 0.01 MiB limit, set by the variable or
    by the option (every chunk skipped: the layout is lost, so the line says that and why)."""
    code, _out, err, _peak = run_cli("info", str(session), cwd=tmp_path, env={"ETOUCH_MAX_CHUNK_MIB": "0.01"})
    assert code == 1 and "no skin layout" in err and "over the" in err and "ETOUCH_MAX_CHUNK_MIB" in err, err
    assert_one_line(err)
    code, _out, err, _peak = run_cli("--max-chunk-mib", "0.01", "info", str(session), cwd=tmp_path)
    assert code == 1 and "over the" in err, err
    code, _out, err, _peak = run_cli("--max-chunk-mib", "-1", "info", str(session), cwd=tmp_path)
    assert code == 2 and "positive" in err, err
    code, _out, err, _peak = run_cli("info", str(session), cwd=tmp_path, env={"ETOUCH_MAX_CHUNK_MIB": "lots"})
    assert code == 1 and "ETOUCH_MAX_CHUNK_MIB" in err, err
    assert_one_line(err)
    code, _out, err, _peak = run_cli("info", str(session), cwd=tmp_path)
    assert code == 0 and not err.strip(), err


# -- lying fields in every record type ------------------------------------------------------

_RUNNER = r"""
import json, sys, traceback
from pathlib import Path
from etouch_tools.errors import EtouchError
from etouch_tools.session.recover import recover
from etouch_tools.session.summary import summarize
from etouch_tools.classify.core import classify_file
from etouch_tools.snn import load_model
model = load_model(None)
out = []
for name in json.loads(sys.argv[1]):
    path = Path(name)
    for what in sys.argv[2].split(","):
        try:
            if what == "summarize":
                s = summarize(path)
                result = "damage" if s.truncated else "ok"
            elif what == "classify":
                c = path.with_suffix(".c.mcap")
                c.unlink(missing_ok=True)
                r = classify_file(path, c, model)
                result = "damage" if r.truncated else "ok"
            else:
                r = recover(path, path.with_suffix(".r.mcap"), overwrite=True)
                result = "damage" if r.data_lost else "ok"
        except EtouchError as exc:
            result = "error: " + str(exc).replace("\n", " ")[:200]
        except BaseException as exc:
            result = "CRASH " + "".join(traceback.format_exception_only(exc)).strip()[:300]
        out.append({"file": path.name, "what": what, "result": result})
print(json.dumps(out))
with open("/proc/self/status") as f:  # tests/peak_rss.py: measured here, not by getrusage
    print("peak-rss-kib", next(line.split()[1] for line in f if line.startswith("VmHWM:")), file=sys.stderr)
"""


def _record_slots(body_len: int) -> list[tuple[int, str, int]]:
    """(offset in the body, struct format, value) of the lies told in one record's first bytes."""
    slots = []
    for at in range(0, min(body_len, 40) - 3, 4):
        slots += [(at, "<I", 0xFFFFFFFF), (at, "<I", body_len + 1)]
    for at in range(0, min(body_len, 40) - 7, 8):
        slots += [(at, "<Q", 1 << 63), (at, "<Q", (1 << 64) - 1)]
    return slots


def mutations(session: Path, out_dir: Path, *, every: int = 1) -> list[Path]:
    """Copies of the session, each with one length or offset field of one record changed: the first
    record of each type at the top level and in the summary, inside an (uncompressed, CRC-correct)
    chunk, and the framing length of each."""
    data = session.read_bytes()
    made: list[Path] = []
    seen: set[tuple[str, int]] = set()

    def emit(blob: bytes, tag: str) -> None:
        if len(made) % every == 0 or every == 1:
            path = out_dir / f"m{len(made):04d}-{tag}.mcap"
            path.write_bytes(blob)
            made.append(path)
        else:
            made.append(None)  # type: ignore[arg-type]

    # top-level records (data section and summary)
    pos = 8
    while pos + FRAME.size <= len(data) - 8:
        op, length = FRAME.unpack_from(data, pos)
        where = "summary" if (op, "data") in seen else "data"
        if (op, where) not in seen:
            seen.add((op, where))
            for lie in (0, length - 1, length + 1, 1 << 63):
                emit(data[:pos + 1] + struct.pack("<Q", lie % (1 << 64)) + data[pos + 9:], f"op{op}-{where}-len")
            for at, fmt, value in _record_slots(length):
                b = bytearray(data)
                struct.pack_into(fmt, b, pos + FRAME.size + at, value)
                emit(bytes(b), f"op{op}-{where}-{at}")
        pos += FRAME.size + length
    # records inside a chunk: the first chunk (layout, label), re-emitted uncompressed with a correct CRC
    with McapFile(session) as f:
        ref = f.chunks[0]
        recs = bytes(f.chunk_records(ref))
    inner_seen: set[int] = set()
    for op, at, length in records(recs, 0, len(recs)):
        if op in inner_seen:
            continue
        inner_seen.add(op)
        for lie_at, fmt, value in [(1, "<Q", length + 1), (1, "<Q", 1 << 62)] + [(FRAME.size + a, f, v) for a, f, v in _record_slots(length)]:
            b = bytearray(recs)
            struct.pack_into(fmt, b, at + lie_at, value)
            chunk = chunk_record(bytes(b), compression="", usize=len(b), start_ns=ref.start_ns, end_ns=ref.end_ns,
                                 crc=zlib.crc32(b))
            emit(data[: ref.offset] + chunk + data[ref.end :], f"chunk-op{op}-{lie_at}")
    return [m for m in made if m is not None]


def _run_mutations(paths: list[Path], tmp_path: Path, what: str = "summarize,recover") -> list[dict]:
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (AS_CAP, AS_CAP))

    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, json.dumps([str(p) for p in paths]), what], cwd=tmp_path,
                            stdout=open(tmp_path / ".out", "wb"), stderr=open(tmp_path / ".err", "wb"), preexec_fn=cap)
    _wait_capped(proc, 900)
    err, peak_mb = split_peak((tmp_path / ".err").read_text())
    assert proc.returncode == 0, err[-3000:]
    results = json.loads((tmp_path / ".out").read_text())
    print(f"{len(paths)} mutated files, peak RSS {peak_mb:.0f} MB")
    assert peak_mb < RSS_BOUND_MB
    return results


@pytest.mark.slow
def test_lying_fields_fast(session, tmp_path) -> None:
    paths = mutations(session, tmp_path, every=7)
    results = _run_mutations(paths, tmp_path)
    crashes = [r for r in results if r["result"].startswith("CRASH")]
    assert not crashes, sorted({(r["what"], r["result"]) for r in crashes})[:10]
    assert any(r["result"] != "ok" for r in results)  # the lies were seen


@pytest.mark.slow
def test_lying_fields_all(session, tmp_path) -> None:
    paths = mutations(session, tmp_path)
    assert len(paths) > 300
    results = _run_mutations(paths, tmp_path, "summarize,recover,classify")
    crashes = [r for r in results if r["result"].startswith("CRASH")]
    assert not crashes, sorted({(r["what"], r["result"]) for r in crashes})[:10]


LIES = {"past": 1 << 40, "negative": (1 << 64) - 9, "misaligned": 3}


def lying_index_file(session: Path, tmp_path: Path, lie: str) -> Path:
    """The session with the first entry of one frame chunk's message index pointing elsewhere."""
    data = bytearray(session.read_bytes())
    with McapFile(session) as f:
        ref = f.chunks[2]
        ((index_at, _length),) = [v for c, v in ref.index.items() if f.channels[c].topic == "/etouch/skin/frame"]
    struct.pack_into("<Q", data, index_at + FRAME.size + 6 + 8, LIES[lie])  # the first entry's offset
    path = tmp_path / f"index-{lie}.mcap"
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("lie", sorted(LIES))
@pytest.mark.slow
def test_lying_index_offsets_are_damage_not_tracebacks(session, tmp_path, lie) -> None:
    """Message index entries past the chunk, negative, misaligned: the chunk's own records are read,
    every frame is there, the note says so, exit 3 (was: struct.error)."""
    code, out, err, _peak = run_cli("info", "--json", str(lying_index_file(session, tmp_path, lie)), cwd=tmp_path)
    assert_one_line(err)
    assert code == 3, err
    summary = json.loads(out)[0]
    assert summary["frames"] == 3000 and "message index" in summary["damage"], summary


@pytest.mark.slow
@pytest.mark.parametrize("command", ["classify", "view"])
@pytest.mark.parametrize("lie", sorted(LIES))
def test_lying_index_offsets_classify_view(session, tmp_path, lie, command) -> None:
    code, out, err, _peak = run_cli(*COMMANDS[command](lying_index_file(session, tmp_path, lie), tmp_path), cwd=tmp_path)
    assert_one_line(err)
    assert code == 3, (out, err)


# -- cut chunks (issue 21 item 5) ----------------------------------------------------------


def one_chunk_session(session: Path, dst: Path, compression: str) -> Path:
    """The session's frames in one big chunk of `compression`, as rosbags and other writers do."""
    with McapFile(session) as f:
        recs = b"".join(bytes(f.chunk_records(r)) for r in f.chunks)
        start, end = min(r.start_ns for r in f.chunks), max(r.end_ns for r in f.chunks)

    def make(ref, _recs):  # noqa: ANN001
        data = {"": recs, "zstd": zstandard.ZstdCompressor().compress(recs), "lz4": lz4.frame.compress(recs)}[compression]
        return chunk_record(data, compression=compression, usize=len(recs), start_ns=start, end_ns=end, crc=zlib.crc32(recs))

    forged = forge(session, dst.with_suffix(".tmp"), {0: make})
    # drop the other chunks: keep the header..first chunk, end the data section there (as if cut later)
    with McapFile(forged) as f:
        first = f.chunks[0]
        body = forged.read_bytes()[: first.end]
    forged.unlink()
    dst.write_bytes(body)
    return dst


@pytest.mark.parametrize("compression", ["", "zstd", "lz4"], ids=["none", "zstd", "lz4"])
@pytest.mark.slow
def test_cut_chunk_keeps_its_complete_messages(session, tmp_path, compression) -> None:
    whole = one_chunk_session(session, tmp_path / "one.mcap", compression)
    with McapFile(whole) as f:
        ref = f.chunks[0]
        cut_at = ref.data_at + ref.data_len // 2
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:cut_at])
    code, out, err, peak = run_cli("info", "--json", str(cut), cwd=tmp_path)
    assert code == 3 and "Traceback" not in err, err
    summary = json.loads(out)[0]
    frames = summary["frames"]
    assert 1000 <= frames < 3000, summary  # about half of them: every complete one before the cut
    assert "ends inside the chunk" in summary["damage"], summary
    code, out, err, peak = run_cli("recover", str(cut), "-o", str(tmp_path / "r.mcap"), cwd=tmp_path)
    assert code == 3, err
    code, out, _err, _ = run_cli("info", "--json", str(tmp_path / "r.mcap"), cwd=tmp_path)
    assert code == 0 and json.loads(out)[0]["frames"] == frames
    if compression == "":
        # uncompressed: every frame whose record ends before the cut
        from etouch_tools.session.reader import SessionReader

        with SessionReader(cut) as r:
            assert len(r.read_frames(check_finite=False)) == frames


@pytest.mark.slow
def test_valid_file_unchanged(session, tmp_path) -> None:
    code, out, err, peak = run_cli("info", "--json", str(session), cwd=tmp_path)
    assert code == 0 and not err.strip()
    s = json.loads(out)[0]
    assert s["frames"] == 3000 and not s["truncated"] and s["damage"] == ""
    assert np.isclose(s["frame_rate_hz"], 200.0)


# -- captures: .npz bombs and lying headers, bad CSVs ---------------------------------------


def _dataset(root: Path, name: str, write) -> Path:  # noqa: ANN001
    root.mkdir(parents=True, exist_ok=True)
    write(root / name)
    (root / "manifest.csv").write_text(f"file,label,subject\n{name},comfort,p1\n")
    return root


def _npz_bomb(path: Path, *, inflated: int) -> None:
    """A valid .npz whose pressure.npy (honest header) inflates to `inflated` bytes of zeros."""
    import zipfile

    frames = inflated // (4 * 8 * 8)
    header = {"descr": "<f4", "fortran_order": False, "shape": (frames, 8, 8)}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf, \
            zf.open("pressure.npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        piece, left = bytes(64 << 20), frames * 8 * 8 * 4
        while left > 0:
            fh.write(piece[: min(left, len(piece))])
            left -= len(piece)


def _npz_lying_header(path: Path, *, shape: tuple) -> None:
    import io
    import zipfile

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("pressure.npy", buf.getvalue() + bytes(1024))
        zf.writestr("time_s.npy", b"")


def _csv(text_rows: list[str]):  # noqa: ANN202
    def write(path: Path) -> None:
        path.write_text("\n".join(text_rows) + "\n")
    return write


def _wide_row(path: Path, cells: int = 3_000_000) -> None:
    path.write_text("time_s,a,b\n0,1,2\n" + ",".join(["1"] * cells) + "\n")


HOSTILE_CAPTURES = {
    "npz-8GiB-header": ("c.npz", lambda p: _npz_lying_header(p, shape=(2**25, 8, 8)), None),
    "npz-4TiB-header": ("c.npz", lambda p: _npz_lying_header(p, shape=(2**36, 8, 8)), None),
    "npz-bomb-small-limit": ("c.npz", lambda p: _npz_bomb(p, inflated=64 << 20), {"ETOUCH_MAX_ARRAY_MIB": "16"}),
    "csv-huge-field": ("c.csv", _csv(["time_s,a,b", "0,1," + "9" * 10_000_000]), None),
    "csv-wide-row": ("c.csv", _wide_row, None),
    "csv-long-line": ("c.csv", lambda p: _wide_row(p, 10_500_000), None),
    "csv-70000-taxels": ("c.csv", _csv(["time_s," + ",".join(f"t{i}" for i in range(70_000)), "0," + ",".join(["1"] * 70_000)]), None),
    "csv-times-1e300": ("c.csv", _csv(["time_s,a,b", "0,1,2", "1e300,1,2"]), None),
    "csv-text-cell": ("c.csv", _csv(["time_s,a,b", "0,1,secret-token"]), None),
}


def check_capture(tmp_path: Path, case: str, grid: str = "1x2") -> tuple[int, str, float]:
    name, write, env = HOSTILE_CAPTURES[case]
    data = _dataset(tmp_path / "data", name, write)
    if case == "csv-70000-taxels":
        grid = "1x70000"
    code, out, err, peak = run_cli("import", str(data), "-o", str(tmp_path / "out"), "--grid", grid, "--rate-hz", "10",
                                   cwd=tmp_path, env=env)
    RESULTS.append({"file": case, "command": "import", "exit": code, "peak_rss_mb": round(peak)})
    print(json.dumps(RESULTS[-1]))
    assert "Traceback" not in err and "Traceback" not in out, err
    assert code != 0, (out, err)
    assert peak < RSS_BOUND_MB, peak
    return code, out + err, peak


@pytest.mark.parametrize("case", sorted(HOSTILE_CAPTURES))
@pytest.mark.slow
def test_hostile_capture(tmp_path, case) -> None:
    _code, text, _peak = check_capture(tmp_path, case)
    assert "secret-token" not in text  # a cell's content is never echoed
    expected = {"npz-8GiB-header": "says shape", "npz-4TiB-header": "says shape", "npz-bomb-small-limit": "array limit",
                "csv-huge-field": "field", "csv-wide-row": "columns", "csv-long-line": "longer than", "csv-70000-taxels": "columns",
                "csv-times-1e300": "time_s reaches", "csv-text-cell": "not a number"}[case]
    assert expected in text, text


@pytest.mark.slow
def test_npz_bomb_3gib(tmp_path) -> None:
    """A ~3 MB .npz whose pressure.npy inflates to 3 GiB, at the default limits."""
    data = _dataset(tmp_path / "data", "c.npz", lambda p: _npz_bomb(p, inflated=BOMB))
    assert (data / "c.npz").stat().st_size < 20 << 20
    code, out, err, peak = run_cli("import", str(data), "-o", str(tmp_path / "out"), cwd=tmp_path)
    RESULTS.append({"file": "npz-bomb-3GiB", "command": "import", "exit": code, "peak_rss_mb": round(peak)})
    print(json.dumps(RESULTS[-1]))
    assert "Traceback" not in err and code != 0 and peak < RSS_BOUND_MB, (code, err, peak)
    assert "array limit" in out + err


@pytest.mark.slow
def test_rosbags_mcap_cut_in_half_keeps_every_message_before_the_cut(tmp_path) -> None:
    """Issue 21 item 5: a ROS 2 MCAP written by rosbags (one big uncompressed chunk), cut at 50 %:
    the reader counts every complete message before the cut and `recover` writes them (exit 3)."""
    from etouch_tools.session.reader import SessionReader
    from tests.foreign_bags import write_multiarray_bag

    write_multiarray_bag(tmp_path / "bag", n=700)  # ~780 KB: one chunk, as in the issue
    (src,) = (tmp_path / "bag").glob("*.mcap")
    with McapFile(src) as f:
        (ref,) = f.chunks
        assert ref.compression == ""
        recs = bytes(f.chunk_records(ref))
        cut_at = f.size // 2
        before = sum(1 for op, at, length in records(recs, 0, len(recs))
                     if op == Op.MESSAGE and ref.data_at + at + FRAME.size + length <= cut_at)
    assert 250 < before < 450
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:cut_at])
    with SessionReader(cut) as r:
        assert r.channels()["/skin/pressure"][1] == before
        assert r.data_lost and any("ends inside the chunk" in p for p in r.problems())
    code, out, err, _peak = run_cli("recover", str(cut), "-o", str(tmp_path / "r.mcap"), "--json", cwd=tmp_path)
    assert code == 3, err
    assert json.loads(out)["messages"]["/skin/pressure"] == before
    with SessionReader(tmp_path / "r.mcap") as r:
        assert not r.data_lost and r.channels()["/skin/pressure"][1] == before


@pytest.mark.slow
def test_huge_schema_is_linear_or_skipped(session, tmp_path) -> None:
    """A 12 MB schema (under the 16 MiB limit) reads (a quadratic read would run into the timeout);
    a 20 MB one is skipped, named."""
    from mcap.records import Schema

    def with_schema(size: int) -> Path:
        with McapFile(session) as f:
            big = {sid: Schema(id=sid, name=sc.name, encoding=sc.encoding, data=sc.data + b"\n" + b"int32 a\n" * (size // 8))
                   for sid, sc in f.schemas.items() if sc.name.endswith("TactileFrame")}
        return forge(session, tmp_path / f"schema-{size >> 20}.mcap", {}, schemas=big)

    ok = with_schema(12 << 20)
    code, _out, err, peak = run_cli("info", str(ok), cwd=tmp_path, timeout_s=120)
    assert code == 0 and not err.strip(), err
    code, _out, err, peak = run_cli("info", str(with_schema(20 << 20)), cwd=tmp_path)
    assert_one_line(err)
    assert code in (1, 3) and "schema" in err and "limit" in err, err


@pytest.mark.slow
def test_deep_json_in_metadata_and_capture_meta(tmp_path) -> None:
    """Metadata values and a capture's meta nested 10^5 deep: text kept / one line, no RecursionError."""
    from etouch_tools.session.reader import SessionReader
    from etouch_tools.session.writer import SessionWriter

    deep = "[" * 100_000 + "]" * 100_000
    with SessionWriter(tmp_path / "deep.mcap") as w:
        w.write_metadata("session", {"deep": deep})
    with SessionReader(tmp_path / "deep.mcap") as r:
        assert r.metadata_json("session")["deep"] == deep
    data = _dataset(tmp_path / "data", "c.npz", lambda p: np.savez(p, pressure=np.zeros((3, 1, 2), np.float32),
                                                                    time_s=np.arange(3) / 10, meta=deep))
    code, out, err, _peak = run_cli("import", str(data), "-o", str(tmp_path / "out"), cwd=tmp_path)
    # refused for its size (64 Ki characters) before its depth is looked at; either is one line
    assert "Traceback" not in err and code != 0 and ("nested" in out + err or "characters of JSON" in out + err), (out, err)


@pytest.mark.slow
def test_attachment_over_its_limit_is_named_and_skipped(tmp_path) -> None:
    """An attachment over its limit is skipped (never read), named, exit 3; the rest is read."""
    from etouch_tools.session.model import SkinLayout
    from etouch_tools.session.writer import SessionWriter

    block, path = make_block(400, seed=1), tmp_path / "att.mcap"
    with SessionWriter(path) as w:
        w.write_layout(SkinLayout.canonical(), log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
        w.write_attachment("card.json", b"x" * 200_000, media_type="application/json", log_time_ns=int(block.log_time_ns[0]))
    code, out, err, _peak = run_cli("info", "--json", str(path), cwd=tmp_path, env={"ETOUCH_MAX_ATTACHMENT_MIB": "0.1"})
    assert code == 3 and "attachment record at byte" in err and "ETOUCH_MAX_ATTACHMENT_MIB" in err, err
    s = json.loads(out)[0]
    assert s["frames"] == 400 and s["attachments"] == []
    code, out, err, _peak = run_cli("info", "--json", str(path), cwd=tmp_path)
    assert code == 0 and json.loads(out)[0]["attachments"] == ["card.json"]


@pytest.mark.slow
@pytest.mark.parametrize("command", ["info", "import"])
def test_foreign_ros2_mcap_bomb(tmp_path, command) -> None:
    from tests.foreign_bags import write_multiarray_bag

    write_multiarray_bag(tmp_path / "bag", n=700)
    (src,) = (tmp_path / "bag").glob("*.mcap")

    def make(ref, recs):  # noqa: ANN001
        data, usize = zstd_bomb(recs, BOMB, honest=True)
        return chunk_record(data, compression="zstd", usize=usize, start_ns=ref.start_ns, end_ns=ref.end_ns)

    bomb = forge(src, tmp_path / "foreign-bomb.mcap", {0: make})
    args = ["info", str(bomb)] if command == "info" else ["import", str(bomb), "-o", str(tmp_path / "out"), "--topic", "/skin/pressure"]
    code, _out, err, peak = run_cli(*args, cwd=tmp_path)
    assert_one_line(err)
    # info counts what is left (exit 3); import of a log whose one chunk was the bomb has nothing left (exit 1)
    assert code == (3 if command == "info" else 1) and peak < RSS_BOUND_MB, (code, peak, err)
    assert "over the 256 MiB chunk limit" in err, err
