"""The console script loads only the module of the command it runs (etouch_tools/cli/__init__.py):
that holds only while every command lives in the module named after it."""

from __future__ import annotations

import subprocess
import sys

from etouch_tools.cli import app, command_modules, module_of


def test_every_command_lives_in_the_module_named_after_it() -> None:
    homes = {c.name or c.callback.__name__.replace("_", "-"): c.callback.__module__ for c in app.registered_commands}
    homes |= {g.name: g.typer_instance.registered_commands[0].callback.__module__ for g in app.registered_groups}
    names = list(homes)
    assert sorted(f"etouch_tools.cli.{module_of([n])}" for n in names) == sorted(homes[n] for n in names)
    assert sorted(module_of([n]) for n in names) == sorted(command_modules())  # no module without its command


def test_help_version_and_typos_load_every_command() -> None:
    assert module_of([]) is None and module_of(["--help"]) is None and module_of(["--version"]) is None
    assert module_of(["trian", "data"]) is None  # click then suggests among all of them
    assert module_of(["export-model", "m"]) == "export_model" and module_of(["import", "x"]) == "import_"


def test_a_command_does_not_import_another_commands_library() -> None:
    probe = ("import sys; from etouch_tools import cli; cli._load([cli.module_of(['info'])]); "
             "print(sorted(m for m in ('etouch_tools.learn.training', 'etouch_tools.synth.dataset', 'etouch_tools.app.demo', "
             "'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True).stdout
    assert out.strip() == "[]", out
