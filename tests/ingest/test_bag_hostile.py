"""Hostile bags (issue 25): decompression bombs in ROS 2 bags (per-message and per-file zstd) and a
huge message definition in a foreign MCAP. Each runs the real CLI in a subprocess under an
address-space cap: one line, a documented exit code, no traceback, bounded memory, no temp left."""

from __future__ import annotations

import os
import resource
import sqlite3
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from foreign_bags import T0_NS, write_multiarray_bag, write_taxel_struct_bag
from peak_rss import CLI, split_peak

ROOT = Path(__file__).resolve().parents[2]
AS_CAP_BYTES = 3 << 30  # an address-space cap: a bomb fails the test instead of eating the machine
PEAK_RSS_MIB = 1024


def cli(*args, tmp: Path, timeout_s: float = 120):
    """(exit code, stdout, stderr without the rss line, peak RSS MiB) of the CLI in a capped subprocess."""
    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (AS_CAP_BYTES, AS_CAP_BYTES))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(tmp), "COLUMNS": "200"}
    proc = subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout_s, preexec_fn=cap, env=env)
    stderr, peak_mib = split_peak(proc.stderr)  # measured in the child (tests/peak_rss.py)
    return proc.returncode, proc.stdout, stderr.rstrip("\n"), peak_mib


def assert_clean(code, out, err, rss_mib, *, codes=(1, 3)):
    assert code in codes, (code, out, err)
    assert "Traceback" not in out + err and "MemoryError" not in out + err, err
    # one line about the damage (the import's notes on the values, such as a rest level, are others)
    assert len([line for line in err.splitlines() if line.startswith(("error:", "warning:"))
                and "does not look like pressure" not in line and "without a full scale" not in line]) == 1, err
    assert rss_mib < PEAK_RSS_MIB, rss_mib


def rle_zstd(total: int, *, declared: bool) -> bytes:
    """A zstd frame of `total` zero bytes in ~4 bytes per 128 KiB (RLE blocks); its size declared or not."""
    frame = bytearray(struct.pack("<I", 0xFD2FB528))
    frame += bytes([0xE0]) + struct.pack("<Q", total) if declared else bytes([0x00, 10 << 3])  # else a 1 MiB window
    block = 128 << 10
    n = total // block
    for i in range(n):
        frame += ((block << 3) | (1 << 1) | (i == n - 1)).to_bytes(3, "little") + b"\0"
    return bytes(frame)


def compress_messages(bag: Path, *, bomb_at: int, bomb: bytes) -> None:
    """Turn a .db3 bag folder into one with per-message zstd compression, one message a bomb."""
    import zstandard

    db3 = next(bag.glob("*.db3"))
    with sqlite3.connect(db3) as db:
        rows = db.execute("SELECT id, data FROM messages ORDER BY id").fetchall()
        for i, (row_id, data) in enumerate(rows):
            blob = bomb if i == bomb_at else zstandard.ZstdCompressor().compress(data)
            db.execute("UPDATE messages SET data = ? WHERE id = ?", (blob, row_id))
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    text = text.replace("compression_format: ''", "compression_format: zstd").replace("compression_mode: ''", "compression_mode: MESSAGE")
    assert "compression_mode: MESSAGE" in text
    meta.write_text(text)


@pytest.mark.parametrize("declared", [True, False], ids=["declared-3GiB", "undeclared"])
@pytest.mark.slow
def test_db3_message_bomb_is_skipped_as_damage(tmp_path, declared):
    bag = tmp_path / "bomb"
    forces = write_taxel_struct_bag(bag, storage="sqlite3", n=30, taxels=4)
    compress_messages(bag, bomb_at=7, bomb=rle_zstd(3 << 30, declared=declared))
    assert sum(p.stat().st_size for p in bag.iterdir()) < 256_000
    out = tmp_path / "out"
    code, stdout, err, rss = cli("import", bag, "-o", out, "--topic", "/xServTopic", "--field", "points[:].force",
                                 "--shape", "2x2", tmp=tmp_path)
    assert_clean(code, stdout, err, rss, codes=(3,))
    assert "message 7 of /xServTopic" in err and "256 MiB limit; skipped" in err
    from etouch_tools.session.reader import SessionReader

    with SessionReader(out / "bomb.mcap") as reader:
        kept = reader.read_frames().pressure_kpa.reshape(-1, 4)
    assert len(kept) == 29 and (kept[7] == forces[8]).all()  # the others, decompressed and in order
    code, stdout, err, rss = cli("info", bag, tmp=tmp_path)
    assert code in (0, 3) and "Traceback" not in err and rss < PEAK_RSS_MIB


@pytest.mark.slow
def test_per_message_compression_that_is_fine_reads_exactly(tmp_path):
    bag = tmp_path / "ok"
    forces = write_taxel_struct_bag(bag, storage="sqlite3", n=20, taxels=4)
    compress_messages(bag, bomb_at=-1, bomb=b"")
    code, stdout, err, _ = cli("import", bag, "-o", tmp_path / "out", "--topic", "/xServTopic", "--field",
                               "points[:].force", "--shape", "2x2", tmp=tmp_path)
    assert code == 0, err
    from etouch_tools.session.reader import SessionReader

    with SessionReader(tmp_path / "out" / "ok.mcap") as reader:
        assert (reader.read_frames().pressure_kpa.reshape(-1, 4) == forces).all()


@pytest.mark.parametrize("blob", [b"", b"not zstd at all", b"(\xb5/\xfd\x00\x50"], ids=["empty", "garbage", "cut-frame"])
@pytest.mark.slow
def test_broken_compressed_message_is_damage(tmp_path, blob):
    from etouch_tools.ingest.bags import ForeignSource

    bag = tmp_path / "broken"
    write_taxel_struct_bag(bag, storage="sqlite3", n=12, taxels=4)
    compress_messages(bag, bomb_at=4, bomb=blob)
    with ForeignSource(bag) as src:
        kept = list(src.raw_messages("/xServTopic"))
    assert len(kept) == 11 and "message 4 of /xServTopic" in src.damage


@pytest.mark.slow
def test_file_compressed_bag_bomb_is_refused_and_leaves_no_temp(tmp_path):
    bag = tmp_path / "fbomb"
    write_multiarray_bag(bag, n=5, storage="sqlite3")
    db3 = next(bag.glob("*.db3"))
    (bag / (db3.name + ".zstd")).write_bytes(rle_zstd(3 << 30, declared=False))  # a 96 KB file, 3 GiB inflated
    db3.unlink()
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace(f"- {db3.name}", f"- {db3.name}.zstd")
    text = text.replace("compression_format: ''", "compression_format: zstd").replace("compression_mode: ''", "compression_mode: FILE")
    meta.write_text(text)
    assert sum(p.stat().st_size for p in bag.iterdir()) < 110_000
    out = tmp_path / "out"
    for args in (["info", bag], ["import", bag, "-o", out, "--topic", "/skin/pressure"]):
        code, stdout, err, rss = cli(*args, tmp=tmp_path)
        assert_clean(code, stdout, err, rss, codes=(1,))
        assert "decompresses to more than 64 MiB" in err and "limit for a file-compressed bag" in err
        leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".etouch-tmp") or p.name.startswith("tmp")]
        assert leftovers == [], leftovers
    assert not out.exists() or not list(out.iterdir())


@pytest.mark.slow
def test_file_compressed_bag_that_is_fine_reads(tmp_path):
    import zstandard

    bag = tmp_path / "fz"
    values = write_multiarray_bag(bag, n=40, storage="sqlite3", rows=4, cols=4)
    db3 = next(bag.glob("*.db3"))
    (bag / (db3.name + ".zstd")).write_bytes(zstandard.ZstdCompressor().compress(db3.read_bytes()))
    db3.unlink()
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace(f"- {db3.name}", f"- {db3.name}.zstd")
    meta.write_text(text.replace("compression_format: ''", "compression_format: zstd").replace("compression_mode: ''", "compression_mode: FILE"))
    out = tmp_path / "out"
    code, stdout, err, _ = cli("import", bag, "-o", out, "--topic", "/skin/pressure", tmp=tmp_path)
    assert code == 0, err
    from etouch_tools.session.reader import SessionReader

    with SessionReader(out / "fz.mcap") as reader:
        assert (reader.read_frames().pressure_kpa.reshape(40, 16) == values).all()
    assert [p.name for p in out.iterdir()] == ["fz.mcap"]  # the decompressed copy was removed


def write_mcap_with_definition(path: Path, definition: str) -> None:
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    F, L = ts.types["std_msgs/msg/Float32MultiArray"], ts.types["std_msgs/msg/MultiArrayLayout"]
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="hostile")
        sid = w.register_schema(name="std_msgs/msg/Float32MultiArray", encoding="ros2msg", data=definition.encode())
        cid = w.register_channel(topic="/skin", message_encoding="cdr", schema_id=sid)
        for i in range(10):
            data = ts.serialize_cdr(F(layout=L(dim=[], data_offset=0), data=np.full(6, i, np.float32)), F.__msgtype__)
            w.add_message(cid, log_time=T0_NS + i * 10**7, publish_time=T0_NS + i * 10**7, data=bytes(data))
        w.finish()


@pytest.mark.parametrize("kind", ["blank-lines", "comments", "dense-fields"])
@pytest.mark.slow
def test_huge_message_definition_is_bounded(tmp_path, kind):
    from rosbags.typesys import Stores, get_typestore

    real, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef("std_msgs/msg/Float32MultiArray", ros_version=2)
    filler = {"blank-lines": "\n" * 20_000_000, "comments": "# padding\n" * 2_000_000,
              "dense-fields": "".join(f"float32 f{i}\n" for i in range(400_000))}[kind]
    head, sep, rest = real.partition("\n")
    path = tmp_path / "huge.mcap"
    write_mcap_with_definition(path, head + sep + filler + rest)
    code, stdout, err, rss = cli("info", "--json", path, tmp=tmp_path, timeout_s=90)  # a hang guard, not a speed test
    assert "Traceback" not in err and rss < PEAK_RSS_MIB, err
    import json

    (row,) = json.loads(stdout)[0]["topics"]
    if len(filler) > 16 * 2**20:  # over the file layer's schema record limit: the record is damage, skipped and named
        assert code == 3 and "over the 16 MiB schema limit" in err and row["problem"], err
    else:  # a definition the file layer reads, over the parser's 256 KiB: that topic says why, the file is whole
        assert code == 0 and "over the 256 KiB limit" in row["problem"], err


@pytest.mark.slow
def test_ros2_mcap_whose_chunk_declares_3_gib_is_refused(tmp_path):
    """A rosbag2 MCAP whose index declares a 3 GiB chunk (rosbags would inflate it whole): one line, no allocation."""
    from mcap.reader import make_reader

    bag = tmp_path / "chunky"
    write_multiarray_bag(bag, n=20)
    mcap_file = next(bag.glob("*.mcap"))
    data = bytearray(mcap_file.read_bytes())
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    (index,) = summary.chunk_indexes
    # the uncompressed size sits in the chunk record (after opcode, length, start, end times) and in its index
    at = index.chunk_start_offset + 1 + 8 + 8 + 8
    assert int.from_bytes(data[at : at + 8], "little") == index.uncompressed_size
    data[at : at + 8] = (3 << 30).to_bytes(8, "little")
    blob = index.compressed_size.to_bytes(8, "little") + index.uncompressed_size.to_bytes(8, "little")
    where = bytes(data).rindex(blob) + 8  # the ChunkIndex record in the summary: compressed, then uncompressed size
    data[where : where + 8] = (3 << 30).to_bytes(8, "little")
    mcap_file.write_bytes(bytes(data))
    for args in (["info", bag], ["import", bag, "-o", tmp_path / "out", "--topic", "/skin/pressure"]):
        code, stdout, err, rss = cli(*args, tmp=tmp_path)
        assert_clean(code, stdout, err, rss, codes=(1,))
        assert "declares 3,072 MiB uncompressed, over the 256 MiB limit" in err


@pytest.mark.slow
def test_ros1_chunk_that_declares_3_gib_is_refused(tmp_path):
    """An indexed ROS 1 bag whose lz4 chunk header declares 3 GiB: one line before rosbags inflates it."""
    from rosbags.rosbag1 import Reader

    bag = tmp_path / "big.bag"
    write_taxel_struct_bag(bag, ros1=True, n=50, taxels=4, compression="lz4")
    data = bytearray(bag.read_bytes())
    with Reader(bag) as reader:
        pos = reader.chunk_infos[0].pos
    field_at = bytes(data).index(b"size=", pos) + len(b"size=")
    data[field_at : field_at + 4] = (3 << 30).to_bytes(4, "little")
    bag.write_bytes(bytes(data))
    code, stdout, err, rss = cli("info", bag, tmp=tmp_path)
    assert_clean(code, stdout, err, rss, codes=(1,))
    assert "declares 3,072 MiB, over the 256 MiB limit" in err


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_indexed_ros1_chunk_that_lies_about_its_size_is_refused(tmp_path, monkeypatch, compression):
    """A chunk header declaring a small size over a stream that inflates past the limit: refused before
    rosbags inflates it (measured by decompressing in capped pieces), one line."""
    import numpy as np
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore
    from typer.testing import CliRunner

    from etouch_tools.cli import app

    ts = get_typestore(Stores.ROS1_NOETIC)
    F, L = ts.types["std_msgs/msg/Float32MultiArray"], ts.types["std_msgs/msg/MultiArrayLayout"]
    path = tmp_path / "liar.bag"
    writer = Writer(path)
    writer.set_compression(Writer.CompressionFormat[compression.upper()])
    writer.chunk_threshold = 4 << 20
    with writer:
        conn = writer.add_connection("/skin", F.__msgtype__, typestore=ts)
        for i in range(600):  # 600 x 4 KiB of zeros: one chunk of about 2.4 MiB, a few KiB compressed
            msg = F(layout=L(dim=[], data_offset=0), data=np.zeros(1024, np.float32))
            writer.write(conn, T0_NS + i * 10_000_000, ts.serialize_ros1(msg, F.__msgtype__))
    data = bytearray(path.read_bytes())
    at = data.index(b"size=") + len(b"size=")  # the chunk header's declared uncompressed size (u32)
    assert int.from_bytes(data[at:at + 4], "little") > 2 << 20
    data[at:at + 4] = (1000).to_bytes(4, "little")  # the lie: 1000 bytes
    path.write_bytes(bytes(data))
    monkeypatch.setenv("ETOUCH_MAX_CHUNK_MIB", "1")  # a 1 MiB limit stands in for 256 MiB
    result = CliRunner().invoke(app, ["import", str(path), "-o", str(tmp_path / "out"), "--topic", "/skin", "--shape", "32x32"])
    assert result.exit_code == 1 and "inflates to more than 1 MiB" in result.output, result.output
    assert "Traceback" not in result.output and not (tmp_path / "out" / "liar.mcap").exists()
