"""pyproject's bounds: met by the environment the tests run in, and every bound that excludes an
advisory is named in docs/dependencies.md."""

from __future__ import annotations

import re
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parents[1]


def _requirements() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    texts = project["dependencies"] + [r for extra in project["optional-dependencies"].values() for r in extra]
    return [Requirement(t) for t in texts if not t.startswith("etouch-tools")]


def test_every_bound_is_met_by_the_installed_version() -> None:
    unmet = []
    for req in _requirements():
        try:
            installed = version(req.name)
        except PackageNotFoundError:
            continue  # an extra not installed here
        if not req.specifier.contains(installed, prereleases=True):
            unmet.append(f"{req} (installed {installed})")
    assert unmet == []


def test_the_advisory_bounds_are_documented() -> None:
    doc = (REPO / "docs" / "dependencies.md").read_text()
    bounds = {str(r.name): str(r.specifier) for r in _requirements()}
    for name, floor in (("pyarrow", "14.0.1"), ("torch", "2.8"), ("scikit-learn", "1.5"), ("duckdb", "1.1")):
        assert f">={floor}" in bounds[name], (name, bounds[name])
        assert f"`{name}>={floor}" in doc
    assert re.search(r"CVE-2023-47248", doc)
