"""docs/architecture.md's "mechanism -> module" table is true: every module, function and class its
"the one home" column names exists (a home renamed or removed breaks the page here)."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "architecture.md"
PACKAGE = REPO / "etouch_tools"
TOP = {p.stem for p in PACKAGE.glob("*.py")} | {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}


def _homes() -> list[tuple[str, str]]:
    """(mechanism, its home cell) per row of the table."""
    text = PAGE.read_text(encoding="utf-8")
    table = text.split("## One mechanism, one home", 1)[1]
    rows = [line for line in table.splitlines() if line.startswith("| ") and not line.startswith("| mechanism")]
    return [(cells[0].removeprefix("| ").strip(), cells[1]) for cells in (row.split(" | ") for row in rows) if len(cells) > 2]


def _module(token: str) -> tuple[str, list[str]] | None:
    """'session/atomic.py' -> ('etouch_tools.session.atomic', []); 'classes.class_set' ->
    ('etouch_tools.classes', ['class_set']); None: not a module of the package."""
    path, _, rest = token.partition(".py")
    if rest == "" and token.endswith(".py"):
        return "etouch_tools." + path.replace("/", "."), []
    head, *attrs = token.split(".")
    if "/" in head:
        return "etouch_tools." + head.replace("/", "."), attrs
    if head in TOP and head not in {"py"}:
        return "etouch_tools." + head, attrs
    return None


def test_every_home_the_table_names_exists() -> None:
    missing = []
    for mechanism, cell in _homes():
        modules: list[object] = []
        for token in re.findall(r"`([^`]+)`", cell):
            if (not re.fullmatch(r"[A-Za-z_/.]+[A-Za-z_]", token) or token.endswith(".toml")
                    or token.startswith(("tests/", "."))):
                continue  # prose in backticks, [tool.mypy], a temp name pattern
            found = _module(token)
            if found is not None:
                name, attrs = found
                obj: object = importlib.import_module(name)
                modules.append(obj)
            else:
                attrs = token.split(".")
                owner = next((m for m in reversed(modules) if hasattr(m, attrs[0])), None)
                if owner is None:
                    missing.append(f"{mechanism}: {token} (in none of {[getattr(m, '__name__', m) for m in modules]})")
                    continue
                obj = owner
            for attr in attrs:
                if not hasattr(obj, attr):
                    missing.append(f"{mechanism}: {token}")
                    break
                obj = getattr(obj, attr)
    assert missing == []


def test_the_table_has_a_row_for_each_mechanism_issue_22_names() -> None:
    mechanisms = " ".join(m for m, _ in _homes())
    for wanted in ("reading MCAP", "rewriting a file", "recovering", "atomic writes", "output file names", "dataset folder",
                   "class-set rule", "scaling uncalibrated pressure", "window cutting", "a session's prediction",
                   "baseline", "how it was made", "behaviour map", "thread limits", "classifying many files",
                   "Rerun logging", "frame counts", "class share", "CLI options", "public functions"):
        assert wanted in mechanisms, wanted
