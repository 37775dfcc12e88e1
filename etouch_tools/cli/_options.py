"""CLI options built from the library's config dataclasses, so that each default exists once: in
the dataclass field, with the option's help (and bounds) in its metadata (`etouch_tools.config.option`).

    epochs: int = from_config(TrainConfig, "epochs")              # --epochs, default 120, min 1

A field whose default is a tuple is a comma-separated option ("default,paper"). A group of options
used by several commands is one decorator: `@config_options(SkinSpec, into="skin")` gives the
command every documented field of SkinSpec as an option and hands it one SkinSpec.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from collections.abc import Callable
from typing import Any, TypeVar

import typer

from etouch_tools.config import OPTION_KEYS

F = TypeVar("F", bound=Callable[..., Any])


def config_field(cls: type, name: str) -> dataclasses.Field[Any]:
    """The dataclass field `name` of `cls` (a KeyError names a field that is not there)."""
    return {f.name: f for f in dataclasses.fields(cls)}[name]


def documented_fields(cls: type) -> list[dataclasses.Field[Any]]:
    """The fields of `cls` that are options (they carry help)."""
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata]


def option_default(default: Any) -> Any:
    """How a field's default shows on the command line: a tuple as its comma-separated items."""
    return ",".join(map(str, default)) if isinstance(default, tuple) else default


def from_config(cls: type, name: str, *param_decls: str, **overrides: Any) -> Any:
    """A typer option whose default, help and bounds are the field's (`overrides` add to them; a
    `help` there serves a field of another layer's dataclass that carries none)."""
    field = config_field(cls, name)
    if field.default is dataclasses.MISSING or "help" not in {**field.metadata, **overrides}:
        raise TypeError(f"{cls.__name__}.{name}: an option needs a plain default and help in the field's metadata")
    settings = {k: field.metadata[k] for k in OPTION_KEYS if k in field.metadata}
    return typer.Option(option_default(field.default), *param_decls, **{**settings, **overrides})


def config_options(cls: type, *, into: str, names: dict[str, str] | None = None,
                   settings: dict[str, dict[str, Any]] | None = None) -> Callable[[F], F]:
    """Decorate a command: its parameter `into` becomes one option per documented field of `cls`
    (in its place; named --FIELD-NAME, or `names[field]`; more typer settings in `settings[field]`),
    and the command is called with `into=cls(...)`."""

    def _decls(name: str) -> tuple[str, ...]:
        return (names[name],) if names and name in names else ()

    def decorate(fn: F) -> F:
        fields = [f.name for f in documented_fields(cls)]
        types = typing.get_type_hints(cls)
        signature = inspect.signature(fn)
        params = []
        for param in signature.parameters.values():
            if param.name != into:
                params.append(param)
                continue
            params += [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, annotation=types[n],
                                         default=from_config(cls, n, *_decls(n), **(settings or {}).get(n, {})))
                       for n in fields]

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            config = cls(**{n: kwargs.pop(n) for n in fields})
            return fn(*args, **kwargs, **{into: config})

        wrapper.__signature__ = signature.replace(parameters=params)  # type: ignore[attr-defined]
        annotations = {k: v for k, v in fn.__annotations__.items() if k != into}
        wrapper.__annotations__ = {**annotations, **{n: types[n] for n in fields}}
        return wrapper  # type: ignore[return-value]

    return decorate
