"""Strings from maps and files are length-bounded where names are checked (classes.py
`check_class_name`, 1-64 characters): a 10 MB label field in a segments CSV, a 1 MB class name or
key in a label map, 10^5 classes in a card are one short line, exit 1, nothing written (issue 25 item 7)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.classes import MAX_NAME_CHARS, check_class_name, check_class_names, names_of_label_map
from etouch_tools.errors import InvalidDataError
from conftest import make_block, write_session

CLI = [sys.executable, "-m", "etouch_tools"]
MB = 1 << 20


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "COLUMNS": "300"})


def one_short_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 1, (proc.stdout[-500:], proc.stderr[-500:])
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr[-2000:]
    assert len(lines[0]) < 400, lines[0][:500]
    return lines[0]


@pytest.fixture
def session(tmp_path: Path) -> Path:
    return write_session(tmp_path / "s.mcap", make_block(200))


@pytest.mark.parametrize("label, expected", [
    ("x" * (10 * MB), "line 2"),  # over csv's field limit
    ("x" * 100_000, "over 4096 characters"),
    ("x" * (MAX_NAME_CHARS + 1), "over 64 characters"),
    ("\x1b]0;owned\x07" * 20, "over 64 characters"),  # a long terminal escape: cut and escaped
])
@pytest.mark.slow
def test_label_segments_with_a_huge_label_is_one_line(session: Path, tmp_path: Path, label: str, expected: str) -> None:
    segments = tmp_path / "seg.csv"
    segments.write_text(f"start_s,end_s,label\n0,0.5,{label}\n")
    proc = cli("label", session, "--segments", segments, "-o", tmp_path / "out.mcap")
    line = one_short_line(proc)
    assert expected in line and "seg.csv" in line, line
    assert "\x1b" not in line
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.slow
def test_label_segments_with_a_64_character_label_is_written(session: Path, tmp_path: Path) -> None:
    segments = tmp_path / "seg.csv"
    segments.write_text(f"start_s,end_s,label\n0,0.5,{'y' * MAX_NAME_CHARS}\n")
    proc = cli("label", session, "--segments", segments, "-o", tmp_path / "out.mcap")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out.mcap").stat().st_size > 0


@pytest.mark.parametrize("mapping, expected", [
    ({"stress": "b" * MB, "calm": "neutral"}, "bad class name"),
    ({"k" * MB: "tap", "stress": "pat"}, "over 4096 characters"),  # a huge key (a source label): shown cut
    ({"stress": ["a"] * 1000}, "maps to a list"),
])
@pytest.mark.slow
def test_import_with_a_hostile_label_map_is_one_line(tmp_path: Path, mapping: dict, expected: str) -> None:
    src = tmp_path / "src"
    src.mkdir()
    np.savez(src / "a.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 10.0)
    (src / "manifest.csv").write_text("file,label,subject\na.npz,stress,s1\n")
    (tmp_path / "map.json").write_text(json.dumps(mapping))
    proc = cli("import", src, "-o", tmp_path / "out", "--label-map", tmp_path / "map.json")
    line = one_short_line(proc)
    assert expected in line and "map.json" in line, line
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.mcap"))


def test_names_are_shown_cut_with_their_length() -> None:
    with pytest.raises(InvalidDataError) as info:
        check_class_name("z" * MB)
    assert len(str(info.value)) < 300 and "1,048,576 characters" in str(info.value)
    with pytest.raises(InvalidDataError) as info:
        check_class_names([f"c{i}" for i in range(100_000)])
    assert len(str(info.value)) < 400 and "100000 class(es)" in str(info.value)
    with pytest.raises(InvalidDataError) as info:
        names_of_label_map({"0": "a", "1": "q" * MB})
    assert len(str(info.value)) < 300 and "over 64 characters" in str(info.value)
    assert names_of_label_map({"0": "a", "1": "q" * MAX_NAME_CHARS}) == ("a", "q" * MAX_NAME_CHARS)
    with pytest.raises(InvalidDataError):
        check_class_name(7)  # not a string


@pytest.mark.parametrize("mapping, expected", [
    ({"c" * MB: {"gesture": "wave"}}, "bad class name"),
    ({"stress": [0] * 200_000}, "got a list"),
    ({"stress": {"gesture": "wave", "touch_gain": "9" * MB}}, "touch_gain must be a number"),
    ({"stress": {"gesture": "wave", **{f"f{i}" * 1000: 1 for i in range(1000)}}}, "unknown field(s)"),
    ({"stress": {"gesture": "w" * MB}}, "at most 128"),
])
def test_a_hostile_behaviour_map_is_one_short_line(mapping: dict, expected: str) -> None:
    from etouch_tools.classify.behaviour_map import parse_map

    with pytest.raises(InvalidDataError) as info:
        parse_map(mapping)
    assert expected in str(info.value) and len(str(info.value)) < 400, str(info.value)[:500]
