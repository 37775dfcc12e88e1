"""CLI options built from the library's config dataclasses, so that each default exists once: in
the dataclass field, with the option's help (and bounds) in its metadata.

    epochs: int = from_config(TrainConfig, "epochs")              # --epochs, default 120, min 1
"""

from __future__ import annotations

import dataclasses
from typing import Any

import typer

OPTION_KEYS = ("help", "min", "max")  # what a field's metadata may give its option


def config_field(cls: type, name: str) -> dataclasses.Field[Any]:
    """The dataclass field `name` of `cls` (a KeyError names a field that is not there)."""
    return {f.name: f for f in dataclasses.fields(cls)}[name]


def from_config(cls: type, name: str, *param_decls: str, **overrides: Any) -> Any:
    """A typer option whose default, help and bounds are the field's (`overrides` add to them)."""
    field = config_field(cls, name)
    if field.default is dataclasses.MISSING or "help" not in field.metadata:
        raise TypeError(f"{cls.__name__}.{name}: an option needs a plain default and help in the field's metadata")
    settings = {k: field.metadata[k] for k in OPTION_KEYS if k in field.metadata}
    return typer.Option(field.default, *param_decls, **{**settings, **overrides})
