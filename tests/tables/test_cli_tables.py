"""Console tables never cut file names, however narrow the terminal (issue 12)."""

from __future__ import annotations

import shutil
from pathlib import Path

from typer.testing import CliRunner

from etouch_tools.cli import app

runner = CliRunner()
LONG_STEM = "a_session_recorded_on_the_left_forearm_of_the_robot_during_the_long_afternoon_trial_number_017"
NARROW = {"COLUMNS": "60", "NO_COLOR": "1"}


def _unfolded(text: str) -> str:
    """The output with line breaks removed, so a name folded over lines reads whole again."""
    return "".join(text.split())


def test_classify_table_keeps_long_names_whole_in_a_narrow_terminal(session_file: Path, tmp_path: Path) -> None:
    src = tmp_path / f"{LONG_STEM}.mcap"
    shutil.copy(session_file, src)
    result = runner.invoke(app, ["classify", str(src), "--out-dir", str(tmp_path / "out")], env=NARROW)
    assert result.exit_code == 0, result.output
    assert "…" not in result.stdout
    assert f"{LONG_STEM}.etouch.mcap" in _unfolded(result.stdout)


def test_classify_table_is_a_table_when_it_fits(session_file: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["classify", str(session_file), "--out-dir", str(tmp_path / "out")], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    header = next(line for line in result.stdout.splitlines() if line.startswith("output"))
    assert "dominant" in header and "status" in header
    assert any(line.startswith("session.etouch.mcap ") for line in result.stdout.splitlines())


def test_info_keeps_long_names_whole_in_a_narrow_terminal(session_file: Path, tmp_path: Path) -> None:
    src = tmp_path / f"{LONG_STEM}.mcap"
    shutil.copy(session_file, src)
    result = runner.invoke(app, ["info", str(src)], env=NARROW)
    assert result.exit_code == 0, result.output
    assert "…" not in result.stdout
    assert str(src) in _unfolded(result.stdout)
    assert "etouch_msgs/msg/TactileFrame" in _unfolded(result.stdout)
