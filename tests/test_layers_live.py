"""The application layer sits on top: `record/` and `view/` are leaves that know nothing of the
classifier or of each other, and only `app/` (and the CLI above it) combines them.

Walks the package's import statements (module level and inside functions alike)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "etouch_tools"


def imports_of(folder: str) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for path in sorted((PACKAGE / folder).rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
            elif isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
        out[str(path.relative_to(PACKAGE))] = {n for n in names if n.startswith("etouch_tools.")}
    return out


def _offending(folder: str, forbidden: tuple[str, ...]) -> list[str]:
    return [f"{module} imports {name}" for module, names in imports_of(folder).items() for name in sorted(names)
            if name.split(".")[1] in forbidden]


def test_record_imports_neither_the_classifier_nor_the_viewers() -> None:
    assert _offending("record", ("classify", "snn", "view", "app", "cli", "tables", "fleet")) == []


def test_view_imports_neither_the_recorder_nor_the_classifier() -> None:
    assert _offending("view", ("record", "classify", "snn", "app", "cli", "fleet")) == []


def test_only_the_cli_sits_above_the_application_layer() -> None:
    assert _offending("app", ("cli",)) == []
    users = [m for folder in ("record", "view", "classify", "snn", "session", "tables", "synth", "ingest")
             for m, names in imports_of(folder).items() if any(n.startswith("etouch_tools.app") for n in names)]
    assert users == []


def test_the_record_and_demo_commands_are_one_call_into_app() -> None:
    for command, entry in (("record", "record_live"), ("demo", "run_demo")):
        names = imports_of("cli")[f"cli/{command}.py"]
        assert "etouch_tools.app.live" in names or "etouch_tools.app.demo" in names
        assert not {n for n in names if n.split(".")[1] in ("classify", "snn", "view")} - {"etouch_tools.view.targets"}
        assert entry in (PACKAGE / "cli" / f"{command}.py").read_text()


def test_the_record_command_defaults_are_the_library_config_defaults() -> None:
    """The CLI keeps plain values (a fast --help); they must be LiveConfig's."""
    import dataclasses

    import typer.main

    from etouch_tools.app.live import LiveConfig
    from etouch_tools.cli import app

    command = typer.main.get_command(app).commands["record"]
    cli = {p.name: p.default for p in command.params}
    lib = {f.name: f.default for f in dataclasses.fields(LiveConfig) if f.default is not dataclasses.MISSING}
    pairs = {"source": "source", "script": "script", "seed": "seed", "fast": "fast", "duration_s": "duration_s",
             "wait_s": "wait_s", "split_s": "split_s", "fsync": "fsync", "classify": "classify", "model_dir": "model_dir",
             "hop_s": "hop_s", "bind": "bind", "send": "send"}
    assert {k: cli[k] for k in pairs} == {k: lib[v] for k, v in pairs.items()}
