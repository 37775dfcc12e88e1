"""The public API (`import etouch_tools`, docs/api.md): lean to import, every name resolves, options
keyword-only, and the three names that are also subpackages callable whatever was imported first.
The functions themselves run in docs/api.md's blocks (tests/test_docs.py)."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import etouch_tools
from etouch_tools import api
from etouch_tools.errors import InvalidDataError, UsageError

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "rerun", "ray", "numpy", "mcap", "typer")


def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    return done.stdout.strip()


def test_importing_the_package_imports_nothing_heavy() -> None:
    out = _run("import sys, etouch_tools; print(sorted({m.split('.')[0] for m in sys.modules} & set(%r)))" % (HEAVY,))
    assert out == "[]"
    out = _run("import sys, etouch_tools; print(sorted(m for m in sys.modules if m.startswith('etouch_tools')))")
    assert out == "['etouch_tools']"


def test_every_public_name_resolves_and_is_listed() -> None:
    assert set(etouch_tools.__all__) == {*etouch_tools._HOMES, "__version__"}
    assert set(etouch_tools.__all__) <= set(dir(etouch_tools))
    for name in etouch_tools.__all__:
        assert getattr(etouch_tools, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        etouch_tools.nope  # noqa: B018


def test_options_are_keyword_only() -> None:
    """Inputs and outputs may be positional; every option (a parameter with a default) is keyword-only."""
    positional_ok = {("classify_file", "out"), ("load_model", "path")}
    loose = [f"{name}({p.name})" for name, fn in inspect.getmembers(api, inspect.isfunction)
             if fn.__module__ == api.__name__ and not name.startswith("_")
             for p in inspect.signature(fn).parameters.values()
             if p.default is not p.empty and p.kind is not p.KEYWORD_ONLY and (name, p.name) not in positional_ok]
    assert loose == []


@pytest.mark.parametrize("first", ["import etouch_tools.view.targets", "import etouch_tools", "from etouch_tools.view import export_rrd"])
@pytest.mark.slow
def test_record_study_view_are_subpackages_and_functions_whatever_came_first(first: str) -> None:
    out = _run(f"""{first}
import etouch_tools, inspect, sys
from etouch_tools import view, record, study
import etouch_tools.record.recorder as recorder
for m in (view, record, study):
    assert m is sys.modules[m.__name__] and callable(m), m
print(recorder.__name__, view.export_rrd.__name__, list(inspect.signature(etouch_tools.view).parameters)[:2])
""")
    assert out == "etouch_tools.record.recorder export_rrd ['path', 'save']"


def test_calling_a_subpackage_runs_the_function(tmp_path: Path) -> None:
    with pytest.raises(InvalidDataError, match="one of save=OUT.rrd, spawn=True or connect=URL"):
        etouch_tools.view(tmp_path / "s.mcap")
    with pytest.raises(AttributeError, match="cannot be replaced"):
        etouch_tools.view = print  # type: ignore[assignment,misc]


def test_label_wants_a_copy_or_in_place(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"a copy \(-o OUT\) or --in-place"):
        etouch_tools.label(tmp_path / "s.mcap", tmp_path / "s.csv")
    with pytest.raises(UsageError, match="the output is the input"):
        etouch_tools.label(tmp_path / "s.mcap", tmp_path / "s.csv", out=tmp_path / "s.mcap")


def test_the_package_says_it_is_typed() -> None:
    """PEP 561: py.typed ships with the package (CI installs the wheel, so this checks the wheel)."""
    from importlib.resources import files

    assert (files("etouch_tools") / "py.typed").is_file()


def test_record_refuses_an_existing_output_before_recording(tmp_path: Path) -> None:
    from etouch_tools.session.atomic import OutputExistsError

    out = tmp_path / "live.mcap"
    out.write_bytes(b"precious")
    with pytest.raises(OutputExistsError, match="exists; pass --overwrite"):
        etouch_tools.record(out, source="sim", script="neutral:1", fast=True)
    assert out.read_bytes() == b"precious"
