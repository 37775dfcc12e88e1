"""The type checker runs in CI: mypy is a dev dependency, .ci/run calls it after ruff, and the file
layer (session/) and the model (snn/) are checked strictly ([tool.mypy] in pyproject.toml)."""

from __future__ import annotations

import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STRICT_FLAGS = ("disallow_untyped_defs", "disallow_incomplete_defs", "disallow_any_generics", "warn_return_any",
                "no_implicit_reexport", "strict_equality", "check_untyped_defs")


def test_ci_runs_mypy_after_ruff() -> None:
    lines = [ln.split("#")[0].strip() for ln in (REPO / ".ci" / "run").read_text().splitlines()]
    ruff = next(i for i, ln in enumerate(lines) if ln.startswith("ruff check"))
    assert lines[ruff + 1] == "mypy"
    dev = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["dev"]
    assert any(r.startswith("mypy>=") and "<" in r for r in dev)


def test_the_file_layer_is_checked_strictly() -> None:
    mypy = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["mypy"]
    assert mypy["files"] == ["etouch_tools"]
    (session,) = [o for o in mypy["overrides"] if o["module"] == ["etouch_tools.session.*"]]
    assert all(session.get(flag) is True for flag in STRICT_FLAGS), session
    (snn,) = [o for o in mypy["overrides"] if o["module"] == ["etouch_tools.snn.*"]]  # less warn_return_any (numpy, torch)
    assert all(snn.get(flag) is True for flag in STRICT_FLAGS if flag != "warn_return_any"), snn
    skipped = {m for o in mypy["overrides"] if o.get("ignore_errors") for m in o["module"]}
    assert not any(m.startswith(("etouch_tools.session", "etouch_tools.snn")) for m in skipped)
