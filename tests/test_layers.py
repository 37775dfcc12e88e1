"""The package is a stack of layers: a module imports only what sits strictly below its own layer.

The ranks are the architecture (docs/architecture.md draws them); a new top-level module or
package must be placed here, which is the point: its place in the stack is a decision."""

from __future__ import annotations

import pytest
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "etouch_tools"

LAYER_OF = {
    # 0: no etouch imports at all
    "errors": 0, "threads": 0, "wellknown": 0, "notes": 0,
    "config": 0,   # how a config dataclass field documents its option (help, bounds): no etouch imports
    "netbind": 0.5,   # where servers listen: above errors only
    "jsonio": 1,   # above errors only: the one bounded JSON reader
    # 1: the file layer and the vocabulary
    "outpath": 0.7,   # output names: above errors only, below the file layer that applies them
    "session": 1, "classes": 1,
    "dataset_dir": 1.5,   # the dataset folder: above the file layer (its atomic writes), below every reader of datasets
    # 2: what reads, makes, recognises or shows one session
    "ingest": 2, "synth": 2, "snn": 2, "view": 2, "learn": 2.5,
    # 3: what uses the model or the simulator
    "record": 3, "classify": 3, "export": 3, "study": 3, "bench": 3,
    # 4-5: tables of decisions, fleets of files, live recording
    "tables": 4, "fleet": 5, "app": 5,
    "api": 5.5,   # the public functions (docs/api.md), over every layer below; the CLI is their skin
    # 6: the skin
    "cli": 6, "__main__": 7, "__init__": 7,
    "__version__": 0,   # from etouch_tools import __version__: the package metadata, below everything
}


def _top(path: Path) -> str:
    parts = path.relative_to(PACKAGE).parts
    return parts[0] if len(parts) > 1 else parts[0].removesuffix(".py")


def _imported(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module == "etouch_tools":
            names.update(f"etouch_tools.{alias.name}" for alias in node.names)   # from etouch_tools import wellknown
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {n.split(".")[1] for n in names if n.startswith("etouch_tools.")}


def test_every_module_has_a_layer() -> None:
    tops = {_top(p) for p in PACKAGE.rglob("*.py")}
    assert sorted(tops - LAYER_OF.keys()) == []


def test_no_import_runs_up_or_sideways() -> None:
    offending = [f"{p.relative_to(PACKAGE)} ({_top(p)}, layer {LAYER_OF[_top(p)]}) imports {name} (layer {LAYER_OF.get(name)})"
                 for p in sorted(PACKAGE.rglob("*.py")) for name in sorted(_imported(p))
                 if name != _top(p) and LAYER_OF.get(name, 99) >= LAYER_OF[_top(p)]]
    assert offending == []


@pytest.mark.slow
def test_no_relative_imports_hide_from_this_check() -> None:
    relative = [str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
                if any(isinstance(n, ast.ImportFrom) and n.level > 0 for n in ast.walk(ast.parse(p.read_text(encoding="utf-8"))))]
    assert relative == []


def test_the_tests_mirror_the_packages() -> None:
    """tests/PKG/ holds the tests of etouch_tools/PKG/: every package has its folder, no folder is a stray."""
    tests = PACKAGE.parent / "tests"
    packages = {p.parent.name for p in PACKAGE.glob("*/*.py")}
    folders = {p.name for p in tests.iterdir() if p.is_dir() and p.name not in ("golden", "__pycache__")}
    assert folders == packages
    assert all(any((tests / name).glob("test_*.py")) for name in packages)
