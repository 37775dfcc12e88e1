"""The `etouch-tools` command line: a thin layer over the library.

Every module in this package registers its commands on `app` (see `_app.py`); they are
found by listing the package, so adding a command means adding one module, named after its
command (`export-model` -> `export_model.py`, `import` -> `import_.py`).

`from etouch_tools.cli import app` gives every command. `main` (the console script) loads only the
module of the command it is asked for: each module imports the library its options come from,
and a command should not pay at start-up for every other command's (0.2 s against 0.7 s).
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from typing import Any

from etouch_tools.cli._app import app as _app


def command_modules() -> list[str]:
    return [m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")]


def _load(names: list[str]) -> None:
    for name in names:
        importlib.import_module(f"{__name__}.{name}")


def module_of(argv: list[str]) -> str | None:
    """The module of the command `argv` names; None when it names none (--help, --version, a typo)."""
    if not argv or argv[0].startswith("-"):
        return None
    name = argv[0].replace("-", "_")
    return next((m for m in (name, f"{name}_") if m in command_modules()), None)


def main() -> None:
    wanted = module_of(sys.argv[1:])
    _load([wanted] if wanted else command_modules())  # without one: every command, for the help or a suggestion
    _app()


def __getattr__(name: str) -> Any:
    if name == "app":  # the whole command line, as tests and the docs' runner use it
        _load(command_modules())
        return _app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["app", "main"]
