"""etouch-tools: touch sessions from robot e-skin as MCAP files, classified by a spiking network.

The public functions (docs/api.md), each imported on first use so that `import etouch_tools`
stays fast and needs neither torch nor rerun nor ray:

    import etouch_tools as et
    model, report = et.train("data/", out_dir="model/", config=et.TrainConfig(epochs=20))
    et.classify_file("session.mcap", model=model)                # -> session.etouch.mcap
    et.view("session.etouch.mcap", save="session.rrd")

`record`, `study` and `view` are also the names of subpackages (`etouch_tools.view.export`, ...):
`etouch_tools.view` is that subpackage, and calling it calls the function `api.view`.
"""

from __future__ import annotations

import importlib
import sys
import types

TYPE_CHECKING = False  # not typing's: importing typing would double this module's import time

__version__ = "0.1.0"

# public name -> the module it is taken from
_HOMES = {
    "open_session": "etouch_tools.api", "record": "etouch_tools.api", "import_log": "etouch_tools.api",
    "import_dataset": "etouch_tools.api", "label": "etouch_tools.api", "make_dataset": "etouch_tools.api",
    "train": "etouch_tools.api", "evaluate": "etouch_tools.api", "study": "etouch_tools.api",
    "load_model": "etouch_tools.api", "classify_file": "etouch_tools.api", "classify_many": "etouch_tools.api",
    "export_decisions": "etouch_tools.api", "view": "etouch_tools.api", "synth_dataset": "etouch_tools.api",
    "synth_session": "etouch_tools.api",
    "TrainConfig": "etouch_tools.learn.training", "RECIPES": "etouch_tools.learn.recipes",
    "recipe_config": "etouch_tools.learn.recipes", "ClassifyOptions": "etouch_tools.classify.core",
    "BehaviourConfig": "etouch_tools.classify.behaviour", "EtouchError": "etouch_tools.errors",
}
__all__ = [  # _HOMES' names (a test checks they agree), written out for linters and type checkers
    "RECIPES", "BehaviourConfig", "ClassifyOptions", "EtouchError", "TrainConfig", "__version__", "classify_file",
    "classify_many", "evaluate", "export_decisions", "import_dataset", "import_log", "label", "load_model",
    "make_dataset", "open_session", "recipe_config", "record", "study", "synth_dataset", "synth_session", "train", "view",
]

if TYPE_CHECKING:
    from etouch_tools.api import (
        classify_file, classify_many, evaluate, export_decisions, import_dataset, import_log, label, load_model,
        make_dataset, open_session, synth_dataset, synth_session, train,
    )
    from etouch_tools.classify.behaviour import BehaviourConfig
    from etouch_tools.classify.core import ClassifyOptions
    from etouch_tools.errors import EtouchError
    from etouch_tools.learn.recipes import RECIPES, recipe_config
    from etouch_tools.learn.training import TrainConfig
    from typing import Any


def __getattr__(name: str) -> Any:
    """PEP 562: a public name is imported from its home on first use, then kept here."""
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOMES[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


class _CallableSubpackage(types.ModuleType):
    """A subpackage that is also a public function: `etouch_tools.view(...)` calls `api.view`."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return getattr(importlib.import_module("etouch_tools.api"), self.__name__.rpartition(".")[2])(*args, **kwargs)


def _subpackage(name: str) -> property:
    full = f"{__name__}.{name}"

    def get(_package: types.ModuleType) -> types.ModuleType:
        module = sys.modules.get(full) or importlib.import_module(full)
        if not isinstance(module, _CallableSubpackage):
            import inspect

            module.__class__ = _CallableSubpackage
            setattr(module, "__signature__", inspect.signature(getattr(importlib.import_module("etouch_tools.api"), name)))
        return module

    def set_(_package: types.ModuleType, value: Any) -> None:
        # the import system binds the subpackage here when it is first imported: it is the same module
        if value is not sys.modules.get(full):
            raise AttributeError(f"{full} is a subpackage; it cannot be replaced")

    return property(get, set_, doc=f"the subpackage {full}, callable as the function etouch_tools.api.{name}")


class _Package(types.ModuleType):
    """This package's module type: its three names that are both a subpackage and a function."""

    record = _subpackage("record")
    study = _subpackage("study")
    view = _subpackage("view")


sys.modules[__name__].__class__ = _Package
