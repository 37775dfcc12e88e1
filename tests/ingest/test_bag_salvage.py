"""Cut ROS 1 bags (a crashed recorder, a copy cut short): every complete message before the cut is
kept by `info`, `import` and `recover`, what was lost is said in words, exit 3, and nothing else breaks."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pytest
from foreign_bags import write_taxel_struct_bag
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader

from conftest import SHARED_DATA

runner = CliRunner()
CUTS = (0.05, 0.15, 0.3, 0.5, 0.6, 0.75, 0.85, 0.95, 0.999)  # of the file; a tenth cut is inside the index
N, TAXELS = 2000, 16


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_one_clean_warning(result):
    assert "Traceback" not in result.output and "(('" not in result.output and "',)" not in result.output
    # one line about the damage (the import's notes on the values, such as a rest level, are not about it)
    damage = [line for line in result.output.splitlines() if line.startswith(("warning:", "error:"))
              and "damaged or cut (" in line]
    assert len(damage) <= 1, result.output


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """An uncompressed ROS 1 bag of small chunks, and where each message's bytes end in it."""
    path = tmp_path_factory.mktemp("bag1") / "skin.bag"
    forces = write_taxel_struct_bag(path, ros1=True, n=N, taxels=TAXELS, chunk_threshold=48 * 1024)
    data = path.read_bytes()
    ends = message_ends(path, data)
    return path, data, forces, np.asarray(ends)


def message_ends(path, data: bytes) -> list[int]:
    """Where each message record ends in an uncompressed bag, from rosbags' index (not the reader under test)."""
    from rosbags.rosbag1 import Reader

    def u32(at: int) -> int:
        return int.from_bytes(data[at : at + 4], "little")

    ends = []
    with Reader(path) as reader:
        for entries in reader.indexes.values():
            for entry in entries:
                chunk_data = entry.chunk_pos + 8 + u32(entry.chunk_pos)  # past the chunk record's header
                at = chunk_data + entry.offset
                header_len = u32(at)
                ends.append(at + 8 + header_len + u32(at + 4 + header_len))
    return sorted(ends)


def cut_points(size: int, index_start: int) -> list[int]:
    return [int(size * f) for f in CUTS] + [index_start + (size - index_start) // 2]


@pytest.mark.parametrize("case", range(10))
@pytest.mark.slow
def test_cut_bag_keeps_every_complete_message_before_the_cut(tmp_path, whole, case):
    path, data, forces, ends = whole
    cut = cut_points(len(data), int(ends[-1]))[case]
    bag = tmp_path / "cut.bag"
    bag.write_bytes(data[:cut])
    before = int((ends <= cut).sum())

    info = run("info", "--json", bag)
    assert info.exit_code == 3, info.output
    (desc,) = json.loads(info.stdout)
    counted = desc["topics"][0]["count"]
    assert before * 0.95 <= counted <= before and desc["damage"]

    result = run("import", bag, "-o", tmp_path / "out", "--topic", "/xServTopic", "--field", "points[:].force",
                 "--shape", "4x4")
    assert result.exit_code == 3, result.output
    assert_one_clean_warning(result)
    assert "cut at byte" in result.output and ("lost" in result.output or cut >= ends[-1])
    with SessionReader(tmp_path / "out" / "cut.mcap") as reader:
        kept = reader.read_frames().pressure_kpa.reshape(-1, TAXELS)
    assert len(kept) == counted
    np.testing.assert_array_equal(kept, forces[: len(kept)])  # the messages before the cut, in order

    rec = run("recover", bag, "-o", tmp_path / "fixed.bag")
    assert rec.exit_code == 3, rec.output
    again = run("info", "--json", tmp_path / "fixed.bag")
    assert again.exit_code == 0, again.output  # an indexed bag: rosbags reads it, no damage
    assert json.loads(again.output)[0]["topics"][0]["count"] == counted


def test_text_info_says_what_was_lost_in_one_line(tmp_path, whole):
    path, data, _, _ = whole
    (tmp_path / "half.bag").write_bytes(data[: len(data) // 2])
    result = run("info", tmp_path / "half.bag")
    assert result.exit_code == 3
    assert_one_clean_warning(result)
    text = " ".join(result.output.split())
    assert "its index should start at byte" in text and "complete message(s) read in file order" in text
    assert "inside a chunk" in text and "everything recorded after the cut is lost" in text


def test_lz4_bag_cut_keeps_the_chunks_before_the_cut(tmp_path):
    from rosbags.rosbag1 import Reader

    path = tmp_path / "lz.bag"
    write_taxel_struct_bag(path, ros1=True, n=N, taxels=TAXELS, chunk_threshold=48 * 1024, compression="lz4")
    data = path.read_bytes()
    with Reader(path) as reader:  # messages of the chunks wholly before each cut
        chunks = [(c.pos, sum(c.connection_counts.values())) for c in reader.chunk_infos]
    for fraction in (0.5, 0.75):
        cut = int(len(data) * fraction)
        whole_chunks = sum(n for (pos, n), nxt in zip(chunks, [*(p for p, _ in chunks[1:]), len(data)]) if nxt <= cut)
        (tmp_path / "cut.bag").write_bytes(data[:cut])
        result = run("info", "--json", tmp_path / "cut.bag")
        assert result.exit_code == 3
        assert json.loads(result.stdout)[0]["topics"][0]["count"] >= whole_chunks > 0


@pytest.mark.parametrize("cut", [5, 13, 40, 4200])
@pytest.mark.slow
def test_bag_cut_in_its_header_is_one_line(tmp_path, whole, cut):
    _, data, _, _ = whole
    (tmp_path / "h.bag").write_bytes(data[:cut])
    for args in (["info"], ["import", "--topic", "/xServTopic", "-o", tmp_path / "out"], ["recover", "-o", tmp_path / "r.bag"]):
        result = run(args[0], tmp_path / "h.bag", *args[1:])
        assert result.exit_code in (1, 3), (args, result.output)
        assert_one_clean_warning(result)
        assert not (tmp_path / "r.bag").exists() or result.exit_code == 3


def test_recover_of_a_whole_bag_and_refusal_to_overwrite(tmp_path, whole):
    path, _, _, _ = whole
    out = tmp_path / "copy.bag"
    first = run("recover", path, "-o", out)
    assert first.exit_code == 0 and "nothing lost" in first.output, first.output
    before = out.read_bytes()
    second = run("recover", path, "-o", out)
    assert second.exit_code == 1 and "exists" in second.output and out.read_bytes() == before
    assert run("recover", path, "-o", path).exit_code == 1  # never onto its input
    assert path.stat().st_size == len(whole[1])


@pytest.mark.shared_data("foreign-files/ros1")
@pytest.mark.parametrize("fraction", [0.5, 0.75])
@pytest.mark.slow
def test_real_ros1_bag_cut(tmp_path, fraction):
    source = SHARED_DATA / "foreign-files/ros1/example.bag"
    data = source.read_bytes()
    cut = int(len(data) * fraction)
    ends = message_ends(source, data)
    before = sum(e <= cut for e in ends)
    (tmp_path / "ex.bag").write_bytes(data[:cut])
    result = run("info", "--json", tmp_path / "ex.bag")
    assert result.exit_code == 3, result.output
    counted = sum(t["count"] for t in json.loads(result.stdout)[0]["topics"])
    assert before * 0.95 <= counted <= before
    shown = run("info", tmp_path / "ex.bag")
    command = next((line.strip() for line in shown.output.splitlines() if line.strip().startswith("etouch-tools import")), None)
    if command:
        words = shlex.split(command.replace("OUT_DIR", str(tmp_path / "out")))
        assert run(*words[1:]).exit_code == 3


@pytest.fixture(scope="module")
def whole_db3(tmp_path_factory):
    """A ROS 2 .db3 bag folder, and how many messages each leaf page holds (SQLite's own dbstat)."""
    import sqlite3

    path = tmp_path_factory.mktemp("db3") / "skin"
    forces = write_taxel_struct_bag(path, storage="sqlite3", n=N, taxels=TAXELS)
    db3 = next(path.glob("*.db3"))
    with sqlite3.connect(db3) as db:
        leaves = db.execute("SELECT pageno, ncell FROM dbstat WHERE name = 'messages' AND pagetype = 'leaf'").fetchall()
        page_size = db.execute("PRAGMA page_size").fetchone()[0]
    return path, db3.read_bytes(), forces, leaves, page_size


@pytest.mark.parametrize("fraction", CUTS + (0.4,))
@pytest.mark.slow
def test_cut_db3_keeps_the_messages_of_its_whole_pages(tmp_path, whole_db3, fraction):
    import shutil

    path, data, forces, leaves, page_size = whole_db3
    bag = tmp_path / "cut"
    shutil.copytree(path, bag)
    cut = int(len(data) * fraction)
    next(bag.glob("*.db3")).write_bytes(data[:cut])
    before = sum(n for page, n in leaves if page * page_size <= cut)
    info = run("info", "--json", bag)
    assert info.exit_code == 3, info.output
    counted = json.loads(info.stdout)[0]["topics"][0]["count"]
    assert before * 0.95 <= counted <= before
    result = run("import", bag, "-o", tmp_path / "out", "--topic", "/xServTopic", "--field", "points[:].force",
                 "--shape", "4x4")
    assert result.exit_code == 3, result.output
    assert_one_clean_warning(result)
    with SessionReader(tmp_path / "out" / "cut.mcap") as reader:
        kept = reader.read_frames().pressure_kpa.reshape(-1, TAXELS)
    assert len(kept) == counted  # info and import count alike
    np.testing.assert_array_equal(kept, forces[: len(kept)])
    rec = run("recover", bag, "-o", tmp_path / "r.mcap")
    assert rec.exit_code == 1 and "reads every complete message left in it" in " ".join(rec.output.split())


@pytest.mark.slow
def test_cut_db3_with_overflow_pages(tmp_path):
    """Messages larger than a page continue on overflow pages: those cut off are dropped, the rest kept."""
    path = tmp_path / "big"
    forces = write_taxel_struct_bag(path, storage="sqlite3", n=300, taxels=200)
    db3 = next(path.glob("*.db3"))
    data = db3.read_bytes()
    db3.write_bytes(data[: len(data) // 2])
    from etouch_tools.ingest.bags import ForeignSource

    with ForeignSource(path) as src:
        raws = [raw for _, raw in src.raw_messages("/xServTopic")]
        values = np.stack([np.array([p.force for p in src.deserialize(r, src.topics["/xServTopic"].msgtype).points]) for r in raws])
    assert 0.9 * 150 <= len(raws) <= 150 and src.damage
    np.testing.assert_array_equal(values, forces[: len(raws)])


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.75])
def test_cut_ros2_mcap_keeps_every_complete_message_before_the_cut(tmp_path, fraction):
    """A rosbags ROS 2 MCAP (one uncompressed chunk) cut short: import keeps the messages before the cut, exit 3."""
    from etouch_tools.session.mcap_io import McapFile
    from foreign_bags import write_multiarray_bag

    n = 400
    write_multiarray_bag(tmp_path / "bag", n=n, rows=4, cols=4)
    (whole,) = (tmp_path / "bag").glob("*.mcap")
    with McapFile(whole) as f:
        (chunk,) = f.chunks
        assert chunk.compression == ""
        per_message = chunk.uncompressed_size / n  # the schema and channel records are outside the chunk
    data = whole.read_bytes()
    cut_at = int(len(data) * fraction)
    before_cut = int((cut_at - chunk.data_at) // per_message)  # messages whose record ends before the cut
    (tmp_path / "cut.mcap").write_bytes(data[:cut_at])
    result = run("import", tmp_path / "cut.mcap", "-o", tmp_path / "out", "--topic", "/skin/pressure")
    assert result.exit_code == 3, result.output
    assert "damaged or cut (" in result.output and "Traceback" not in result.output
    with SessionReader(tmp_path / "out" / "cut.mcap") as reader:
        block = reader.read_frames()
    assert before_cut * 0.95 <= len(block) <= before_cut + 1, (len(block), before_cut)
