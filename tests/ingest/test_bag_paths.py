"""Message paths into arrays of per-taxel structs (`points[:].point.z`), as Foxglove and PlotJuggler write them,
in bags written with rosbags (ROS 1 and ROS 2) with a tactile driver's own message types."""

from __future__ import annotations

import json
import shlex

import numpy as np
import pytest
from foreign_bags import T0_NS, TAXEL_ARRAY, write_taxel_struct_bag
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.ingest.bagimport import _Stream
from etouch_tools.ingest.bags import ForeignSource
from etouch_tools.session.reader import SessionReader

runner = CliRunner()
KINDS = {"ros1": dict(ros1=True), "ros2-mcap": dict(storage="mcap"), "ros2-db3": dict(storage="sqlite3")}


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def bag_of(tmp_path, kind: str, **kw):
    path = tmp_path / ("skin.bag" if kind == "ros1" else "skin")
    forces = write_taxel_struct_bag(path, **KINDS[kind], **kw)
    return path, forces


def pressure(path):
    with SessionReader(path) as reader:
        block = reader.read_frames()
    return block.pressure_kpa.reshape(len(block), -1), block.log_time_ns


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("field", "shape", "expect"), [
    ("points[:].force", "8x8", lambda f: f),
    ("points[:].point.z", "8x8", lambda f: f / 100),
    ("points[:].point.x", "4x16", lambda f: np.tile(np.arange(64.0), (len(f), 1))),
    ("points[5].force", "1x1", lambda f: f[:, 5:6]),
])
@pytest.mark.slow
def test_struct_paths_import_exactly(tmp_path, kind, field, shape, expect):
    bag, forces = bag_of(tmp_path, kind, n=80)
    result = run("import", bag, "-o", tmp_path / "out", "--topic", "/xServTopic", "--field", field, "--shape", shape)
    assert result.exit_code == 0, result.output
    values, times = pressure(next((tmp_path / "out").glob("*.mcap")))
    np.testing.assert_allclose(values, expect(forces).astype(np.float32), rtol=1e-6)
    assert times[0] == T0_NS  # the header stamp


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.slow
def test_info_lists_leaf_paths_with_ros_type_names_and_a_working_command(tmp_path, kind):
    bag, forces = bag_of(tmp_path, kind, n=40)
    result = run("info", bag)
    assert result.exit_code == 0, result.output
    assert "xSensorArray" in result.output and "__msg__" not in result.output
    assert "points[:].force (64" in result.output and "points[:].point.z (64" in result.output
    (desc,) = json.loads(run("info", "--json", bag).output)
    assert desc["topics"][0]["msgtype"] == TAXEL_ARRAY and desc["start_ns"] == T0_NS and desc["size_bytes"] > 0
    fields = [c["field"] for c in desc["topics"][0]["candidates"]]
    assert fields[0] == "points[:].force" and {"points[:].point.x", "points[:].point.y", "points[:].id"} <= set(fields)
    best = next(line.strip() for line in result.output.splitlines() if line.strip().startswith("etouch-tools import"))
    words = shlex.split(best.replace("OUT_DIR", str(tmp_path / "out")))
    assert words[words.index("--field") + 1] == "points[:].force" and words[words.index("--shape") + 1] == "8x8"
    imported = run(*words[1:])
    assert imported.exit_code == 0, imported.output
    np.testing.assert_array_equal(pressure(next((tmp_path / "out").glob("*.mcap")))[0], forces)


@pytest.mark.parametrize(("field", "says"), [
    ("points", "holds an array of arduino_magnetic_sensor/msg/xSensorData messages, not numbers (numeric paths: points[:].point.x"),
    ("points.point.z", "write points[:].point.z (a value per element) or points[0].point.z (one element)"),
    ("points[:].point", "holds geometry_msgs/msg/Point messages, not numbers"),
    ("points[:].nope", "has no field 'points[:].nope' (numeric paths: points[:].point.x"),
    ("points[:].force[0]", "is not an array; drop the [0]"),
    ("points[99].force", "no points[99].force (an index past its array?)"),
    ("header.frame_id", "holds a string, not numbers"),
    ("points[:-1].force", "is not a message path"),
])
@pytest.mark.slow
def test_bad_paths_say_what_to_write(tmp_path, field, says):
    bag, _ = bag_of(tmp_path, "ros2-mcap", n=10)
    result = run("import", bag, "-o", tmp_path / "out", "--topic", "/xServTopic", "--field", field, "--shape", "8x8")
    assert result.exit_code == 1, result.output
    text = " ".join(result.output.split())
    assert says in text and "Traceback" not in result.output and "__msg__" not in result.output
    assert len(result.output.strip().splitlines()) == 1 or len(text) > 150  # one line (wrapped by the terminal)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


@pytest.mark.parametrize("kind", KINDS)
def test_bulk_gather_is_used_and_equals_per_message_decoding(tmp_path, kind):
    bag, _ = bag_of(tmp_path, kind, n=50, taxels=9)
    with ForeignSource(bag) as src:
        for field in ("points[:].force", "points[:].point.z", "points[3].point.y", "points[:].id"):
            stream = _Stream(src, "/xServTopic", field, (1, 1 if "[3]" in field else 9), grid=True)
            raws = [bytes(raw) for _, raw in src.raw_messages("/xServTopic")]
            gathered = stream.plan._gathered(raws)
            slow = np.stack([stream.plan.values(src.deserialize(raw, stream.msgtype)) for raw in raws])
            assert gathered is not None, field
            np.testing.assert_array_equal(gathered, slow)


def test_messages_whose_layout_differs_are_decoded_one_by_one(tmp_path):
    """frame_id lengths that change the byte layout: the gather refuses, and the values are still right."""
    bag, forces = bag_of(tmp_path, "ros2-db3", n=60, taxels=4, frame_ids=["a", "abcde", "ab"])
    with ForeignSource(bag) as src:
        stream = _Stream(src, "/xServTopic", "points[:].force", (2, 2), grid=True)
        raws = [bytes(raw) for _, raw in src.raw_messages("/xServTopic")]
        assert stream.plan._gathered(raws) is None
        values = np.concatenate([v for _, v in stream.blocks("log")])
    np.testing.assert_array_equal(values, forces)


def test_same_size_but_other_counts_is_not_gathered(tmp_path):
    """A layout check that can fail: equal sizes, but the counts before the values differ."""
    from etouch_tools.ingest.msgpaths import byte_layout, parse_path

    bag, _ = bag_of(tmp_path, "ros2-mcap", n=2, taxels=3, frame_ids=["abcd", "abcd"])
    with ForeignSource(bag) as src:
        raw = bytearray(next(src.raw_messages("/xServTopic"))[1])
        layout = byte_layout(src.fields, TAXEL_ARRAY, bytes(raw), parse_path("points[:].force"), ros1=False)
        assert layout is not None and len(layout.offsets) == 3
        table = np.frombuffer(bytes(raw), np.uint8)[None, :].copy()
        assert layout.gather(table) is not None
        table[0, layout.length_at[-1]] ^= 1  # another element count, same size
        assert layout.gather(table) is None


@pytest.mark.slow
def test_taxels_pressure_path_of_another_driver(tmp_path):
    """`taxels[:].pressure`: another driver's layout (a fixed array of structs, no header)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg("float64 pressure\nbool active\n", "tactile_msgs/msg/Taxel"))
    ts.register(get_types_from_msg("string sensor\nTaxel[12] taxels\n", "tactile_msgs/msg/TaxelArray"))
    Taxel, Arr = ts.types["tactile_msgs/msg/Taxel"], ts.types["tactile_msgs/msg/TaxelArray"]
    values = np.arange(30 * 12, dtype=np.float64).reshape(30, 12) / 4
    with Writer(tmp_path / "t", version=9) as w:
        conn = w.add_connection("/tactile", "tactile_msgs/msg/TaxelArray", typestore=ts)
        for i, row in enumerate(values):
            msg = Arr(sensor="left", taxels=[Taxel(pressure=float(v), active=True) for v in row])
            w.write(conn, T0_NS + i * 10**7, ts.serialize_cdr(msg, "tactile_msgs/msg/TaxelArray"))
    info = run("info", tmp_path / "t")
    assert info.exit_code == 0 and "--field 'taxels[:].pressure' --shape 3x4" in info.output
    (desc,) = json.loads(run("info", "--json", tmp_path / "t").output)
    assert [(c["field"], c["values"]) for c in desc["topics"][0]["candidates"]][0] == ("taxels[:].pressure", 12)
    result = run("import", tmp_path / "t", "-o", tmp_path / "out", "--topic", "/tactile", "--field", "taxels[:].pressure",
                 "--shape", "3x4")
    assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(pressure(tmp_path / "out" / "t.mcap")[0], values.astype(np.float32))
