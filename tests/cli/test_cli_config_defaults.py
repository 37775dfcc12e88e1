"""CLI options built from the config dataclasses (cli/_options.py): each default, help text and bound
exists once, in the dataclass field; the option shows exactly that."""

from __future__ import annotations

import dataclasses

import pytest
import typer

from etouch_tools.app.live import LiveConfig
from etouch_tools.classify.behaviour import BehaviourConfig
from etouch_tools.cli import app
from etouch_tools.cli._options import from_config
from etouch_tools.learn.training import TrainConfig

# command -> the dataclass its options come from
SOURCES = {"train": TrainConfig, "classify": BehaviourConfig, "record": LiveConfig}


def _options(command: str) -> dict[str, object]:
    return {p.name: p for p in typer.main.get_command(app).commands[command].params}  # type: ignore[attr-defined]


def _documented(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata]


@pytest.mark.parametrize("command", SOURCES)
def test_every_documented_field_is_an_option_with_its_default_help_and_bounds(command: str) -> None:
    options, cls = _options(command), SOURCES[command]
    fields = _documented(cls)
    assert fields, f"{cls.__name__} has no field with help"
    wrong = []
    for f in fields:
        option = options.get(f.name)
        if option is None:
            wrong.append(f"{f.name}: no option")
            continue
        shown = {"default": option.default, "help": option.help, "min": getattr(option, "min", None),
                 "max": getattr(option, "max", None)}
        wanted = {"default": f.default, "help": f.metadata["help"], "min": f.metadata.get("min"), "max": f.metadata.get("max")}
        if shown != wanted:
            wrong.append(f"{f.name}: option {shown} != field {wanted}")
    assert wrong == []


def test_the_cli_config_matches_the_dataclass_defaults() -> None:
    """No option given: the TrainConfig train builds is TrainConfig() (no default restated elsewhere)."""
    from etouch_tools.cli.train import _config
    from etouch_tools.learn.recipes import recipe_config

    command = typer.main.get_command(app).commands["train"]
    ctx = command.make_context("train", ["data", "--out", "model"])
    assert _config(ctx, None, recipe_config) == TrainConfig()
    ctx = command.make_context("train", ["data", "--out", "model", "--gain-jitter", "0.3", "--epochs", "7"])
    assert _config(ctx, None, recipe_config) == dataclasses.replace(TrainConfig(), pressure_gain_jitter=0.3, epochs=7)


def test_a_field_without_help_is_no_option() -> None:
    with pytest.raises(TypeError, match="TrainConfig.sub_steps: an option needs"):
        from_config(TrainConfig, "sub_steps")
