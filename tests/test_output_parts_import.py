"""A split import names its parts by the same rule as a split recording (outpath.part_output):
NAME-001.mcap, NAME-002.mcap, ...; `existing_parts` finds them, and only them."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from etouch_tools.outpath import existing_parts, part_output

PACKAGE = Path(__file__).resolve().parents[1] / "etouch_tools"


def test_existing_parts_are_the_part_names_beside_the_output(tmp_path: Path) -> None:
    for name in ("s-001.mcap", "s-002.mcap", "s-010.mcap", "s.mcap", "s-1.mcap", "s-001.mcap.tmp", "t-001.mcap",
                 "s[x]-001.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in existing_parts(tmp_path / "s.mcap")] == ["s-001.mcap", "s-002.mcap", "s-010.mcap"]
    assert [p.name for p in existing_parts(tmp_path / "s[x].mcap")] == ["s[x]-001.mcap"]  # a glob character is a character
    assert existing_parts(tmp_path / "s.mcap")[0] == part_output(tmp_path / "s.mcap", 1)


def test_there_is_no_part_zero() -> None:
    with pytest.raises(ValueError, match="from 1"):
        part_output("s.mcap", 0)


def test_no_module_but_outpath_spells_a_part_number() -> None:
    """A part's '-NNN.mcap' (`:03d` right before the suffix) is spelt in outpath alone. (A dataset's
    segment files, NAME-NNN-CLASS.mcap, are another name: the segment's row, not a part.)"""
    spelt = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "outpath.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.JoinedStr):
                text = ast.unparse(node)
                if "-{" in text and (":03d}." in text or ":03d}{" in text):
                    spelt.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert spelt == []
