"""The `etouch-tools` command line: a thin layer over the library.

Every module in this package registers its commands on `app` (see `_app.py`); they are
found by listing the package, so adding a command means adding one module.
"""

from __future__ import annotations

import importlib
import pkgutil

from etouch_tools.cli._app import app

for _module in pkgutil.iter_modules(__path__):
    if not _module.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_module.name}")


def main() -> None:
    app()


__all__ = ["app", "main"]
