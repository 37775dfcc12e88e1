"""`import` and `info` on foreign logs: rosbag2 test bags, ROS 1 bags, and tactile bags written with rosbags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from foreign_bags import T0_NS, write_image_bag, write_multiarray_bag, write_ros1_bag
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from etouch_tools import wellknown as wk

from conftest import SHARED_DATA

FOREIGN = SHARED_DATA / "foreign-files"
CDR_TEST_MCAP = FOREIGN / "rosbag2/rosbag2_tests/resources/mcap/cdr_test/cdr_test_0.mcap"
CDR_TEST_DB3 = FOREIGN / "rosbag2/rosbag2_tests/resources/sqlite3/cdr_test"
ROS1_BAG = FOREIGN / "ros1/example-lz4.bag"
runner = CliRunner()
needs_foreign = pytest.mark.shared_data("foreign-files")


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def frames_of(path: str | Path):
    with SessionReader(path) as reader:
        return reader.layout(), reader.read_frames(), reader.metadata_json(wk.METADATA_SESSION), reader.channels()


def test_multiarray_bag_imports_exactly_with_layout_dims(tmp_path):
    values = write_multiarray_bag(tmp_path / "bag", n=250)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure")
    assert result.exit_code == 0, result.output
    layout, block, meta, channels = frames_of(tmp_path / "out" / "bag.mcap")
    assert (layout.rows, layout.cols) == (16, 16) and layout.sample_rate_hz == pytest.approx(100.0)
    np.testing.assert_array_equal(block.pressure_kpa.reshape(250, -1), values)
    assert block.log_time_ns[0] == T0_NS and wk.TOPIC_LABEL_TRUTH not in channels  # unlabelled: no invented truth
    assert meta["topic"] == "/skin/pressure" and meta["field"] == "data" and meta["shape"] == "16x16"
    assert meta["time_base"] == "log" and meta["tool_version"] and meta["source_file"].endswith("bag")


def test_split_and_temperature_topic(tmp_path):
    write_multiarray_bag(tmp_path / "bag", n=300, storage="sqlite3", temperature_topic=True)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure",
                 "--temperature-topic", "/skin/temperature", "--split-s", "1", "--time", "log")
    assert result.exit_code == 0, result.output
    parts = sorted((tmp_path / "out").glob("*.mcap"))
    assert [p.name for p in parts] == ["bag-001.mcap", "bag-002.mcap", "bag-003.mcap"]  # numbered from 1, as record's parts
    assert [str(frames_of(p)[2]["split_index"]) for p in parts] == ["1", "2", "3"]  # the part number, as in its name
    layout, block, meta, _ = frames_of(parts[1])
    assert len(block) == 100 and layout.temperature_count == 1 and meta["temperature_topic"] == "/skin/temperature"
    assert block.temperature_c[0, 0] == pytest.approx(31.0)  # held from the reading at frame 100


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "32FC1"])
@pytest.mark.slow
def test_image_bag_with_row_padding(tmp_path, encoding):
    pixels = write_image_bag(tmp_path / "img", encoding=encoding, pad_bytes=4)
    result = run("import", tmp_path / "img", "-o", tmp_path / "out", "--topic", "/skin/image")
    assert result.exit_code == 0, result.output
    layout, block, meta, _ = frames_of(tmp_path / "out" / "img.mcap")
    np.testing.assert_array_equal(block.pressure_kpa, pixels.astype(np.float32))
    assert meta["time_base"] == "header" and block.log_time_ns[0] == T0_NS + 5_000  # the header stamp
    assert layout.pressure_full_scale == {"mono8": 255.0, "mono16": 65535.0, "32FC1": 0.0}[encoding]


def test_zero_header_stamps_fall_back_to_log_time_and_proximity_field(tmp_path):
    write_image_bag(tmp_path / "img", zero_stamps=True, proximity=True)
    result = run("import", tmp_path / "img", "-o", tmp_path / "out", "--topic", "/skin/image",
                 "--proximity-topic", "/skin/proximity:data")
    assert result.exit_code == 0, result.output
    layout, block, meta, _ = frames_of(tmp_path / "out" / "img.mcap")
    assert meta["time_base"] == "log" and block.log_time_ns[0] == T0_NS
    assert layout.electrostatic_count == 4 and meta["proximity_topic"] == "/skin/proximity"
    np.testing.assert_allclose(block.electrostatic[5], 4 / 50)  # held from the reading at frame 4


def test_ros1_bag_with_shape(tmp_path):
    values = write_ros1_bag(tmp_path / "skin.bag")
    result = run("import", tmp_path / "skin.bag", "-o", tmp_path / "out", "--topic", "/skin/pressure", "--shape", "4x6")
    assert result.exit_code == 0, result.output
    _, block, _, _ = frames_of(tmp_path / "out" / "skin.mcap")
    np.testing.assert_allclose(block.pressure_kpa.reshape(len(values), -1), values.astype(np.float32))


@pytest.mark.parametrize("indexed", [True, False], ids=["indexed", "no-summary"])
def test_generic_mcap_with_ros1msg_schema(tmp_path, indexed):
    """An MCAP of profile ros1 (not a rosbag2 file), written with the mcap library, with or without an index."""
    from mcap.writer import IndexType, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    msgtype = "std_msgs/msg/Float32MultiArray"
    text, _ = ts.generate_msgdef(msgtype)
    F, L = ts.types[msgtype], ts.types["std_msgs/msg/MultiArrayLayout"]
    values = np.arange(40 * 6, dtype=np.float32).reshape(40, 6)
    with (tmp_path / "r1.mcap").open("wb") as f:
        w = Writer(f) if indexed else Writer(f, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                                             use_statistics=False, use_summary_offsets=False, use_chunking=False)
        w.start(profile="ros1", library="test")
        sid = w.register_schema(name="std_msgs/Float32MultiArray", encoding="ros1msg", data=text.encode())
        cid = w.register_channel(topic="/skin", message_encoding="ros1", schema_id=sid)
        for i, row in enumerate(values):
            data = ts.serialize_ros1(F(layout=L(dim=[], data_offset=0), data=row), msgtype)
            w.add_message(cid, log_time=T0_NS + i * 10**7, publish_time=T0_NS + i * 10**7, data=bytes(data))
        w.finish()
    info = run("info", tmp_path / "r1.mcap")
    assert info.exit_code == 0 and "--shape 2x3" in info.output
    result = run("import", tmp_path / "r1.mcap", "-o", tmp_path / "out", "--topic", "/skin", "--shape", "2x3")
    assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(frames_of(tmp_path / "out" / "r1.mcap")[1].pressure_kpa.reshape(40, 6), values)


@needs_foreign
@pytest.mark.parametrize("source", [CDR_TEST_MCAP, CDR_TEST_DB3], ids=["mcap", "db3"])
@pytest.mark.slow
def test_real_rosbag2_array_topic(tmp_path, source):
    info = run("info", source)
    assert info.exit_code == 0, info.output
    assert "/array_topic" in info.output and "--field float32_values" in info.output
    result = run("import", source, "-o", tmp_path, "--topic", "/array_topic", "--field", "float64_values", "--shape", "1x3")
    assert result.exit_code == 0, result.output
    _, block, meta, _ = frames_of(next(tmp_path.glob("*.mcap")))
    assert len(block) == 4 and block.pressure_kpa.shape[1:] == (1, 3) and meta["field"] == "float64_values"


@needs_foreign
def test_real_ros1_bag_info_and_no_array(tmp_path):
    info = run("info", ROS1_BAG)
    assert info.exit_code == 0 and "/turtle1/pose" in info.output and "1344" in info.output
    result = run("import", ROS1_BAG, "-o", tmp_path / "out", "--topic", "/turtle1/pose")
    assert result.exit_code == 1 and "no numeric array" in result.output
    assert not (tmp_path / "out").exists()


@needs_foreign
def test_bag_with_unparsable_service_types_still_lists(tmp_path):
    bag = FOREIGN / "rosbag2/rosbag2_cpp/test/rosbag2_cpp/bags/topics_and_services.mcap"
    result = run("info", "--json", bag)
    assert result.exit_code == 0, result.output
    (desc,) = json.loads(result.output)
    topics = {row["topic"]: row for row in desc["topics"]}
    assert topics["/parameter_events"]["count"] == 7 and not topics["/parameter_events"]["problem"]
    assert "does not parse" in topics["/add_two_ints/_service_event"]["problem"]


@pytest.mark.slow
def test_bad_inputs_one_line_nothing_written(tmp_path):
    write_multiarray_bag(tmp_path / "bag", n=20)
    out = tmp_path / "out"
    cases = [
        (["--topic", "/nope"], "no topic '/nope' (topics: /skin/pressure)"),
        (["--topic", "/skin/pressure", "--shape", "15x16"], "shapes that fit: 16x16"),
        (["--topic", "/skin/pressure", "--field", "layout.dim"], "not numbers"),
        (["--topic", "/skin/pressure", "--time", "header"], "has no header"),
        ([], "needs --topic; for example: etouch-tools import"),
    ]
    for extra, message in cases:
        result = run("import", tmp_path / "bag", "-o", out, *extra)
        assert result.exit_code == 1, (extra, result.output)
        assert message in " ".join(result.output.split()) and "Traceback" not in result.output
        assert len(result.output.strip().splitlines()) <= 2
        assert not out.exists() or not list(out.iterdir())


def test_nan_frames_rejected_without_output(tmp_path):
    values = np.ones((5000, 16), np.float32)
    values[4500, 3] = np.nan  # in the second block: the first block's session file was already begun
    write_multiarray_bag(tmp_path / "bag", rows=4, cols=4, values=values)
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin/pressure")
    assert result.exit_code == 1 and "NaN" in result.output and "message 4500" in result.output
    assert list((tmp_path / "out").iterdir()) == []


def test_dataset_directory_import_still_recognised_unlabelled_rows_allowed(tmp_path):
    (tmp_path / "ds").mkdir()
    np.savez(tmp_path / "ds" / "a.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 100)
    np.savez(tmp_path / "ds" / "b.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 100)
    (tmp_path / "ds" / "manifest.csv").write_text("file,label,subject\na.npz,stress,s1\nb.npz,,s2\n")
    result = run("import", tmp_path / "ds", "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert SessionReader(tmp_path / "out" / "sessions" / "a.mcap").labels()[0].class_name == "stress"
    with SessionReader(tmp_path / "out" / "sessions" / "b.mcap") as reader:  # unlabelled: no invented truth
        assert reader.labels() == [] and wk.METADATA_LABEL_MAP not in reader.metadata()
        assert len(reader.read_frames()) == 10


@needs_foreign
def test_unsupported_serialization_and_single_db3_file(tmp_path):
    wrong = run("info", FOREIGN / "rosbag2/rosbag2_tests/resources/mcap/wrong_rmw_test")
    assert wrong.exit_code == 1 and "wrong_format" in wrong.output and "Traceback" not in wrong.output
    db3 = run("info", "--json", FOREIGN / "rosbag2/rosbag2_cpp/test/rosbag2_cpp/bags/topics_and_services.db3")
    assert db3.exit_code == 0, db3.output
    (desc,) = json.loads(db3.output)
    assert {row["topic"]: row["count"] for row in desc["topics"]}["/parameter_events"] == 7


@pytest.mark.slow
def test_bench_import_runs_small(tmp_path):
    """The benchmark script itself (a few seconds of bag): it prints its table; no timing is asserted."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_import.py"
    result = subprocess.run([sys.executable, str(script), "--minutes", "0.05", "--repeats", "1", "--storage", "sqlite3"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "import -> session file" in result.stdout and "x real time" in result.stdout


@pytest.mark.parametrize("kind", ["multiarray", "image", "ros1"])
def test_bulk_decoding_is_used_and_equals_per_message(tmp_path, kind):
    from etouch_tools.ingest.bagimport import _Stream
    from etouch_tools.ingest.bags import ForeignSource

    if kind == "multiarray":
        bag, topic, shape = tmp_path / "b", "/skin/pressure", None
        write_multiarray_bag(bag, n=60)
    elif kind == "image":
        bag, topic, shape = tmp_path / "b", "/skin/image", None
        write_image_bag(bag, pad_bytes=6)
    else:
        bag, topic, shape = tmp_path / "b.bag", "/skin/pressure", (4, 6)
        write_ros1_bag(bag)
    with ForeignSource(bag) as src:
        stream = _Stream(src, topic, None, shape, grid=True)
        raws = [bytes(raw) for _, raw in src.raw_messages(topic)]
        fast = stream.plan._fast(raws)
        slow = np.stack([stream.plan.values(src.deserialize(raw, stream.msgtype)) for raw in raws])
    assert fast is not None
    np.testing.assert_array_equal(fast, slow)


def test_array_that_changes_length_mid_log(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    F, L = ts.types["std_msgs/msg/Float32MultiArray"], ts.types["std_msgs/msg/MultiArrayLayout"]
    with Writer(tmp_path / "bag", version=9) as w:
        conn = w.add_connection("/skin", F.__msgtype__, typestore=ts)
        for i in range(20):
            data = np.ones(16 if i < 10 else 12, np.float32)
            w.write(conn, T0_NS + i * 10**7, ts.serialize_cdr(F(layout=L(dim=[], data_offset=0), data=data), F.__msgtype__))
    result = run("import", tmp_path / "bag", "-o", tmp_path / "out", "--topic", "/skin", "--shape", "4x4")
    assert result.exit_code == 1, result.output
    assert "has 12 values in one message; the first had 16" in " ".join(result.output.split())
    assert str(tmp_path / "bag") in result.output and list((tmp_path / "out").iterdir()) == []
