"""One file layer (issue 22): guards that fail when a second copy of a file mechanism comes back.

- MCAP is read and written only in `etouch_tools/session/` (no other module imports `mcap`);
- files are renamed only in `session/atomic.py` (no `os.replace`/`os.rename`/`Path.replace`/
  `Path.rename`/`shutil.move` elsewhere), so every temporary is named by its one rule and swept
  by its one sweep, and no string spells a temp scheme of its own (`.partial`, `.tmp`, ...);
- the ".mcap" stripping rule lives in `outpath.py` only;
- inside `session/`, a module imports only the modules ranked below it (`SESSION_RANK`).
"""

from __future__ import annotations

import pytest
import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "etouch_tools"
SESSION = PACKAGE / "session"
ATOMIC = SESSION / "atomic.py"

# session/ from the bottom: limits and atomic need nothing of it; records, then the scan and the
# walk; the writer and the codec; the reader; the rewriter; what runs on it (recover, summary)
SESSION_RANK = {
    "__init__": 0, "limits": 0, "atomic": 0, "cdr": 0, "timing": 0,
    "mcap_records": 1, "model": 1,
    "mcap_scan": 2, "codec": 2,
    "mcap_io": 3, "mcap_out": 3,
    "writer": 4, "reader": 4,
    "rewrite": 5,
    "recover": 6, "summary": 6,
}


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _tree(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"))


def _imports(tree: ast.AST) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            if node.module == "etouch_tools.session":
                names.update(f"etouch_tools.session.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_only_the_file_layer_imports_mcap() -> None:
    outside = [f"{p.relative_to(PACKAGE)} imports {name}" for p in _modules() if SESSION not in p.parents
               for name in sorted(_imports(_tree(p))) if name == "mcap" or name.startswith("mcap.")]
    assert outside == []


def _renames(tree: ast.AST) -> list[int]:
    """Lines of calls that rename a file: os.replace/rename/renames, shutil.move, PATH.replace(one) / PATH.rename."""
    lines = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        attr, owner = node.func.attr, node.func.value
        module = owner.id if isinstance(owner, ast.Name) else ""
        if (module == "os" and attr in ("replace", "rename", "renames")) or (module == "shutil" and attr == "move") \
                or attr == "rename" or (attr == "replace" and len(node.args) == 1 and not node.keywords and module != "os"):
            lines.append(node.lineno)   # str.replace takes two arguments, Path.replace one
    return lines


def test_only_atomic_renames_files() -> None:
    found = [f"{p.relative_to(PACKAGE)}:{line}" for p in _modules() if p != ATOMIC for line in _renames(_tree(p))]
    assert found == []


def test_the_rename_guard_sees_the_spellings_it_forbids() -> None:
    tree = ast.parse("import os, shutil\nos.replace(a, b)\np.replace(q)\np.rename(q)\nshutil.move(a, b)\n's'.replace('a', 'b')\n")
    assert _renames(tree) == [2, 3, 4, 5]
    assert _renames(_tree(ATOMIC))  # the one home does rename


TEMP_SCHEME = re.compile(r"\.(partial|part|tmp|temp)(\.\w+)?$")


@pytest.mark.slow
def test_no_temp_name_scheme_but_the_one() -> None:
    spelt = [f"{p.relative_to(PACKAGE)}:{node.lineno} {node.value!r}" for p in _modules() for node in ast.walk(_tree(p))
             if isinstance(node, ast.Constant) and isinstance(node.value, str) and TEMP_SCHEME.search(node.value)]
    assert spelt == []


def test_the_mcap_stripping_rule_is_outpath_s() -> None:
    outpath = PACKAGE / "outpath.py"
    copies = [f"{p.relative_to(PACKAGE)}:{node.lineno}" for p in _modules() if p != outpath for node in ast.walk(_tree(p))
              if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr in ("removesuffix", "endswith") and node.args
              and isinstance(node.args[0], ast.Constant) and node.args[0].value == ".mcap"]
    sliced = [f"{p.relative_to(PACKAGE)}" for p in _modules() if p != outpath
              if 'len(".mcap")' in p.read_text(encoding="utf-8")]
    assert copies == [] and sliced == []


def test_session_modules_import_only_below_themselves() -> None:
    names = {p.stem for p in SESSION.glob("*.py")}
    assert sorted(names - SESSION_RANK.keys()) == []   # a new module of the file layer gets its rank here
    upward = [f"session/{p.name} imports {dep}" for p in sorted(SESSION.glob("*.py"))
              for dep in sorted(n.split(".")[2] for n in _imports(_tree(p)) if n.startswith("etouch_tools.session."))
              if SESSION_RANK[dep] >= SESSION_RANK[p.stem] and dep != p.stem]
    assert upward == []
