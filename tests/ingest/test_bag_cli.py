"""Bags where sessions belong (classify/view/label say to import them), several bags in one `import`,
and `info`'s start, end, duration and size of a bag."""

from __future__ import annotations

import json

import pytest
from foreign_bags import T0_NS, write_taxel_struct_bag
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader

runner = CliRunner()
FIELD = ["--topic", "/xServTopic", "--field", "points[:].force", "--shape", "2x4"]


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    write_taxel_struct_bag(root / "r1.bag", ros1=True, n=30, taxels=8)
    write_taxel_struct_bag(root / "r2", n=40, taxels=8)  # a ROS 2 bag folder (mcap inside)
    write_taxel_struct_bag(root / "r3", storage="sqlite3", n=50, taxels=8)
    return root


def bag_paths(root):
    return {"ros1": root / "r1.bag", "ros2-folder": root / "r2", "ros2-mcap": next((root / "r2").glob("*.mcap")),
            "ros2-db3": next((root / "r3").glob("*.db3"))}


@pytest.mark.parametrize("kind", ["ros1", "ros2-folder", "ros2-mcap", "ros2-db3"])
@pytest.mark.parametrize("command", ["classify", "view", "label"])
@pytest.mark.slow
def test_session_commands_on_a_bag_say_to_import_it(tmp_path, bags, kind, command):
    bag = bag_paths(bags)[kind]
    (tmp_path / "s.csv").write_text("start_s,end_s,label\n0,0.1,stress\n")
    extra = {"classify": ["-o", tmp_path / "out"], "view": ["--save", tmp_path / "v.rrd"],
             "label": ["--segments", tmp_path / "s.csv", "-o", tmp_path / "l.mcap"]}[command]
    result = run(command, bag, *extra)
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert "Traceback" not in result.output and len(errors) == 1
    if not (command == "label" and kind == "ros2-mcap"):  # label says first that it holds no tactile frames
        assert "not an etouch session; import it first: etouch-tools import" in errors[0], result.output
    assert not (tmp_path / "l.mcap").exists() and not (tmp_path / "v.rrd").exists()


def test_several_bags_and_folders_in_one_import(tmp_path, bags):
    folder = tmp_path / "logs"
    folder.mkdir()
    write_taxel_struct_bag(folder / "a.bag", ros1=True, n=20, taxels=8)
    write_taxel_struct_bag(folder / "nested" / "b", n=25, taxels=8)
    result = run("import", bags / "r1.bag", bags / "r3", folder, "-o", tmp_path / "out", *FIELD)
    assert result.exit_code == 0, result.output
    frames = {}
    for path in sorted((tmp_path / "out").glob("*.mcap")):
        with SessionReader(path) as reader:
            frames[path.name] = len(reader.read_frames())
    assert frames == {"r1.mcap": 30, "r3.mcap": 50, "a.mcap": 20, "b.mcap": 25}
    assert "4 logs: all imported" in result.output


def test_one_bad_bag_among_several_is_one_line_and_the_rest_are_imported(tmp_path, bags):
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 10)
    result = run("import", bags / "r1.bag", bad, bags / "r2", "-o", tmp_path / "out", *FIELD)
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "bad.bag" in errors[0] and "Traceback" not in result.output
    assert sorted(p.name for p in (tmp_path / "out").glob("*.mcap")) == ["r1.mcap", "r2.mcap"]


def test_two_bags_of_one_name_are_refused_before_writing(tmp_path, bags):
    (tmp_path / "x").mkdir()
    write_taxel_struct_bag(tmp_path / "x" / "r1.bag", ros1=True, n=5, taxels=8)
    result = run("import", bags / "r1.bag", tmp_path / "x" / "r1.bag", "-o", tmp_path / "out", *FIELD)
    assert result.exit_code == 1 and "would both be written as r1.mcap" in " ".join(result.output.split())
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind", ["ros1", "ros2-folder", "ros2-db3"])
@pytest.mark.slow
def test_info_shows_start_end_duration_and_size(bags, kind):
    bag = bag_paths(bags)[kind] if kind != "ros2-db3" else bags / "r3"
    n = {"ros1": 30, "ros2-folder": 40, "ros2-db3": 50}[kind]
    (desc,) = json.loads(run("info", "--json", bag).output)
    size = sum(p.stat().st_size for p in bag.rglob("*") if p.is_file()) if bag.is_dir() else bag.stat().st_size
    assert desc["start_ns"] == T0_NS and desc["end_ns"] == T0_NS + (n - 1) * 10_000_000 and desc["size_bytes"] == size
    text = " ".join(run("info", bag).output.split())
    assert f"duration {(n - 1) / 100:.3f} s" in text and "start 2023-11-14 22:13:20.000 UTC (1700000000.000000000)" in text
    assert "size " in text and ("KiB" in text or " B" in text)
