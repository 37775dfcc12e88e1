"""The CLI skin (issue 21 item 8, issue 25 item 7): brackets survive in help and in every error line,
usage errors exit 2, one frame rate (the median), `export DIR`, strings from files escaped on the
console."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.cli._app import printable
from etouch_tools.session.model import SkinLayout

from conftest import make_block, write_session

runner = CliRunner()


def flat(text: str) -> str:
    return " ".join(text.replace("│", " ").split())


@pytest.mark.parametrize("command, text", [(["classify"], "extra [fleet]"), (["export"], "needs the [fleet] extra")])
def test_square_brackets_survive_in_help(command, text):
    result = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "300"})
    assert result.exit_code == 0 and text in flat(result.output), result.output


def test_square_brackets_survive_in_error_lines(tmp_path):
    robot = tmp_path / "[robot]"
    robot.mkdir()
    bad = robot / "s.mcap"
    bad.write_bytes(b"not an mcap file at all")
    for command in (["info", str(bad)], ["view", str(bad), "--save", str(tmp_path / "o.rrd")],
                    ["classify", str(bad), "--out-dir", str(tmp_path / "c")]):
        result = runner.invoke(app, command)
        assert result.exit_code == 1, (command, result.output)
        errors = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
        assert errors and all("[robot]/s.mcap" in ln for ln in errors), (command, result.output)


@pytest.mark.parametrize("option", [["--time", "wall"], ["--shape", "3"], ["--shape", "0x3"], ["--split-s", "0"],
                                    ["--pressure-unit", "[psx]"]])
def test_usage_errors_exit_2_and_keep_brackets(tmp_path, option):
    result = runner.invoke(app, ["import", str(tmp_path / "robot.bag"), "-o", str(tmp_path / "out"), "--topic", "/p", *option])
    assert result.exit_code == 2, result.output
    assert f"Invalid value for '{option[0]}'" in flat(result.output)
    if option[1] == "[psx]":
        assert "'[psx]'" in flat(result.output)


def test_one_frame_rate_the_median_everywhere(tmp_path):
    """Frames at 100 Hz with a burst at 1 kHz: the mean would say 181 Hz, the median says 100."""
    times = np.concatenate([np.arange(300) * 10_000_000, 3_000_000_000 + np.arange(300) * 1_000_000])
    layout = dataclasses.replace(SkinLayout.canonical(), sample_rate_hz=100.0)
    block = make_block(len(times), layout=layout)
    block = dataclasses.replace(block, log_time_ns=block.log_time_ns[0] + times.astype(np.int64))
    path = write_session(tmp_path / "s.mcap", block, layout=layout)
    result = runner.invoke(app, ["info", str(path), "--json"])
    assert json.loads(result.output)[0]["frame_rate_hz"] == pytest.approx(100.0)
    result = runner.invoke(app, ["info", str(path)], env={"COLUMNS": "200"})
    assert "100 Hz (median)" in result.output and "181" not in result.output


def test_export_takes_a_directory_as_classify_does(tmp_path):
    from conftest import write_random_model

    model = write_random_model(tmp_path / "model", steps_per_window=8)
    block = make_block(600)
    write_session(tmp_path / "in" / "a.mcap", block) if (tmp_path / "in").mkdir() is None else None
    write_session(tmp_path / "in" / "sub" / "b.mcap", block) if (tmp_path / "in" / "sub").mkdir() is None else None
    result = runner.invoke(app, ["classify", str(tmp_path / "in"), "--model", str(model), "--out-dir", str(tmp_path / "cl")])
    assert result.exit_code == 0, result.output
    shutil.copy(tmp_path / "in" / "a.mcap", tmp_path / "cl" / "a.mcap")  # an unclassified file beside: not a decision source
    by_dir = runner.invoke(app, ["export", str(tmp_path / "cl"), "--csv", str(tmp_path / "dir.csv")])
    files = sorted(str(p) for p in (tmp_path / "cl").glob("*.etouch.mcap"))
    by_files = runner.invoke(app, ["export", *files, "--csv", str(tmp_path / "files.csv")])
    assert by_dir.exit_code == 0 and by_files.exit_code == 0, by_dir.output + by_files.output
    assert (tmp_path / "dir.csv").read_bytes() == (tmp_path / "files.csv").read_bytes()
    assert "from 2 file(s)" in by_dir.output
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["export", str(empty), "--csv", str(tmp_path / "e.csv")])
    assert result.exit_code == 1 and "holds no classified files" in result.output


def test_control_characters_from_files_are_escaped_on_the_console(tmp_path):
    from etouch_tools.session.writer import SessionWriter, session_metadata

    layout = SkinLayout.canonical()
    block = make_block(50)
    path = tmp_path / "hostile.mcap"
    with SessionWriter(path) as w:
        w.write_metadata("session", session_metadata(session_id="x\x1b]0;owned\x07", source="test\x1b[2J", layout=layout,
                                                     note="[bold]not markup[/] \u202eevil"))
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
    result = runner.invoke(app, ["info", str(path)], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "\x1b" not in result.output and "\x07" not in result.output and "\u202e" not in result.output
    assert "x\\x1b]0;owned\\x07" in result.output and "test\\x1b[2J" in result.output
    assert "[bold]not markup[/] \\u202eevil" in result.output


def test_printable_keeps_text_and_line_breaks_only_when_asked():
    assert printable("a [b] c") == "a \\[b] c"  # rich shows "\[" as "["
    assert printable("one\ntwo") == "one\ntwo" and printable("one\ntwo", newlines=False) == "one\\x0atwo"
    assert printable("\x9b31m") == "\\x9b31m"  # the 8-bit CSI too


def test_square_brackets_survive_in_file_names_on_stdout(tmp_path):
    from conftest import write_random_model

    robot = tmp_path / "[robot]"
    robot.mkdir()
    path = write_session(robot / "[a].mcap", make_block(600))
    model = write_random_model(tmp_path / "model", steps_per_window=8)
    result = runner.invoke(app, ["classify", str(path), "--model", str(model)], env={"COLUMNS": "200"})
    assert result.exit_code == 0 and "[a].etouch.mcap" in result.output, result.output
    out = robot / "[a].etouch.mcap"
    result = runner.invoke(app, ["export", str(out), "--csv", str(robot / "[d].csv")])
    assert result.exit_code == 0 and f"{robot}/[d].csv:" in result.output, result.output
    result = runner.invoke(app, ["view", str(out), "--save", str(robot / "[v].rrd")])
    assert result.exit_code == 0 and f"{out} -> {robot}/[v].rrd" in flat(result.output), result.output


def test_csv_cells_that_a_spreadsheet_would_run_are_escaped(tmp_path):
    import csv

    from etouch_tools.tables.columns import Columns
    from etouch_tools.tables.writers import write_csv

    t = Columns()
    t.add("text", "string", ["=HYPERLINK(\"http://x\")", "+1", "-2+3", "@SUM(A1)", "\tx", "plain", "a=b", None])
    t.add("number", "float64", [-0.5, 1.0, -2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    write_csv(t, tmp_path / "t.csv")
    with open(tmp_path / "t.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert [r[0] for r in rows[1:]] == ["'=HYPERLINK(\"http://x\")", "'+1", "'-2+3", "'@SUM(A1)", "'\tx", "plain", "a=b", ""]
    assert rows[1][1] == "-0.5"  # numbers are numbers: a negative one stays as it is


def test_export_csv_escapes_names_from_files(tmp_path):
    import csv

    from conftest import write_random_model

    path = write_session(tmp_path / "=SUM(1+1).mcap", make_block(600))
    model = write_random_model(tmp_path / "model", steps_per_window=8)
    assert runner.invoke(app, ["classify", str(path), "--model", str(model)]).exit_code == 0
    result = runner.invoke(app, ["export", str(tmp_path / "=SUM(1+1).etouch.mcap"), "--csv", str(tmp_path / "d.csv")])
    assert result.exit_code == 0, result.output
    with open(tmp_path / "d.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r["session_id"] == "'=SUM(1+1)" and r["source_file"].startswith("'=SUM") for r in rows)


@pytest.mark.parametrize("entry, words", [
    ({"stress": {"gesture": "w" * 5_000_000}}, "'gesture' is 5000000 characters long; at most 128"),
    ({"x" * 1000: {"gesture": "withdraw"}}, "bad class name 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx'... (1,000 characters)"),
    ({"stress": {"gesture": "wave\x1b[2J"}}, "holds control characters"),
])
def test_behaviour_map_strings_are_bounded_where_the_map_is_loaded(tmp_path, entry, words):
    """A 5 MB gesture would be written into every decision (10 s -> 59 MB): refused at load, one line."""
    path = write_session(tmp_path / "s.mcap", make_block(600))
    (tmp_path / "map.json").write_text(json.dumps(entry))
    result = runner.invoke(app, ["classify", str(path), "--behaviour", str(tmp_path / "map.json")])
    assert result.exit_code == 1 and words in flat(result.output), result.output[:500]
    assert len(result.output.strip().splitlines()) == 1 and len(result.output) < 1000
    assert not (tmp_path / "s.etouch.mcap").exists()


def test_long_strings_from_files_are_bounded_on_the_console(tmp_path):
    from etouch_tools.session.writer import SessionWriter, session_metadata

    layout = SkinLayout.canonical()
    block = make_block(50)
    path = tmp_path / "long.mcap"
    with SessionWriter(path) as w:
        w.write_metadata("session", session_metadata(session_id="s", source="test", layout=layout, note="n" * 1_000_000))
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
    result = runner.invoke(app, ["info", str(path)], env={"COLUMNS": "300"})
    assert result.exit_code == 0 and len(result.output) < 5000, len(result.output)
    assert "... (999600 more characters)" in result.output
    assert printable("x" * 10, max_chars=4) == "xxxx... (6 more characters)"


def test_label_names_from_a_csv_print_as_text(tmp_path):
    """Free-text labels ("[Rest]", an escape sequence) reach the console as written, never as markup or control."""
    path = write_session(tmp_path / "long.mcap", make_block(2000))
    (tmp_path / "seg.csv").write_text("start_s,end_s,label\n0,2,[Rest]\n2,4,tap\x1b[2J\n")
    result = runner.invoke(app, ["label", str(path), "--segments", str(tmp_path / "seg.csv"), "-o", str(tmp_path / "l.mcap")])
    assert result.exit_code == 0, result.output
    assert "[Rest]" in result.output and "\x1b" not in result.output and "tap\\x1b[2J" in result.output
