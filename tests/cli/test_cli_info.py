"""`etouch-tools info` on good, truncated and bad files."""

from __future__ import annotations

import pytest
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.session.model import FrameBlock

from conftest import make_block, without_summary, write_session

runner = CliRunner()


def test_info_json_describes_the_file(session_file: Path) -> None:
    result = runner.invoke(app, ["info", "--json", str(session_file)])
    assert result.exit_code == 0, result.output
    (entry,) = json.loads(result.stdout)
    assert entry["path"] == str(session_file)
    assert entry["frames"] == entry["channels"][wk.TOPIC_FRAME] == 2000
    assert entry["duration_s"] == 10.0
    assert round(entry["frame_rate_hz"], 6) == 200.0
    assert entry["labels"] == {"comfort": 10.0}
    assert entry["truncated"] is False and entry["dropped_frames"] == 0
    assert entry["metadata"]["label_map"] == wk.LABEL_MAP


def test_info_counts_sequence_gaps(tmp_path: Path) -> None:
    block = make_block(100)
    keep = np.ones(100, bool)
    keep[[10, 11, 12, 50]] = False  # two gaps, four frames
    dropped = FrameBlock(*(getattr(block, f)[keep] for f in ("log_time_ns", "sequence", "pressure_kpa", "temperature_c", "electrostatic")))
    path = write_session(tmp_path / "drops.mcap", dropped)
    (entry,) = json.loads(runner.invoke(app, ["info", "--json", str(path)]).stdout)
    assert (entry["sequence_gaps"], entry["dropped_frames"], entry["frames"]) == (2, 4, 96)


def test_info_on_a_truncated_file_says_so_and_suggests_recover(session_file: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session_file.read_bytes()[: session_file.stat().st_size * 2 // 3])
    result = runner.invoke(app, ["info", str(cut)])
    assert result.exit_code == 3
    assert "truncated" in result.stderr and "etouch-tools recover" in result.stderr
    assert "TRUNCATED" in result.stdout


@pytest.mark.slow
def test_info_on_bad_files_gives_one_line_each_and_no_traceback(tmp_path: Path, session_file: Path) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello")
    result = subprocess.run(
        [sys.executable, "-m", "etouch_tools", "info", str(tmp_path / "empty.mcap"), str(tmp_path / "text.mcap"),
         str(tmp_path / "missing.mcap"), str(session_file)],
        capture_output=True, text=True,
    )
    assert result.returncode == 1
    errors = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(errors) == 3 and "Traceback" not in result.stderr
    assert "empty file" in errors[0] and "not an MCAP file" in errors[1] and "no such file" in errors[2]
    assert str(session_file) in result.stdout  # the good file is still described


def _leaf_commands(group, prefix=()):
    for name, cmd in group.commands.items():
        if hasattr(cmd, "commands"):  # a command group
            yield from _leaf_commands(cmd, (*prefix, name))
        else:
            yield (*prefix, name), cmd


@pytest.mark.slow
def test_every_command_and_option_has_help() -> None:
    import typer.main

    root = typer.main.get_command(app)
    leaves = dict(_leaf_commands(root))
    assert ("info",) in leaves
    for path, cmd in leaves.items():
        result = runner.invoke(app, [*path, "--help"])
        assert result.exit_code == 0, (path, result.output)
        assert cmd.help, f"{' '.join(path)} has no help text"
        for param in cmd.params:
            if param.param_type_name == "option" and param.name != "help":
                assert param.help, f"{' '.join(path)} {param.opts[0]} has no help text"


def test_info_and_classify_take_a_whole_unindexed_file_as_complete(tmp_path: Path) -> None:

    data = write_session(tmp_path / "s.mcap", make_block(1200)).read_bytes()
    path = tmp_path / "unindexed.mcap"
    path.write_bytes(without_summary(data))
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert "TRUNCATED" not in result.output and "truncated" not in result.output
    result = runner.invoke(app, ["classify", str(path), "-o", str(tmp_path / "out.etouch.mcap")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out.etouch.mcap").exists()
