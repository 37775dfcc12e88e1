"""CLI options built from the config dataclasses (cli/_options.py): each default, help text and bound
exists once, in the dataclass field; the option shows exactly that."""

from __future__ import annotations

import dataclasses

import pytest
import typer

from etouch_tools.app.demo import DemoConfig
from etouch_tools.app.live import LiveConfig
from etouch_tools.app.viewer import ViewConfig
from etouch_tools.bench import BenchConfig
from etouch_tools.classify.behaviour import BehaviourConfig
from etouch_tools.classify.core import ClassifyOptions
from etouch_tools.cli import app
from etouch_tools.cli._options import from_config, option_default
from etouch_tools.export.nir import NirExportConfig
from etouch_tools.fleet.run import FleetConfig
from etouch_tools.ingest.cutting import CutConfig
from etouch_tools.learn.adapt import AdaptConfig
from etouch_tools.learn.evaluation import CalibrateConfig, EvaluateConfig
from etouch_tools.learn.training import TrainConfig
from etouch_tools.record.emulate import DeviceConfig, Faults
from etouch_tools.study.fewshot import FewShotConfig
from etouch_tools.study.harness import StudyConfig
from etouch_tools.synth.dataset import DatasetConfig, ExamplesConfig, SessionConfig
from etouch_tools.synth.skin import SkinSpec

# command -> the dataclasses its options come from (every field with help is an option)
SOURCES = {
    "train": (TrainConfig,), "classify": (BehaviourConfig, ClassifyOptions, FleetConfig), "record": (LiveConfig,), "view": (ViewConfig,),
    "synth dataset": (DatasetConfig, SkinSpec), "synth session": (SessionConfig, SkinSpec),
    "synth examples": (ExamplesConfig,), "study": (StudyConfig, FewShotConfig), "demo": (DemoConfig,),
    "emulate": (DeviceConfig, Faults), "export-model": (NirExportConfig,),
    "evaluate": (EvaluateConfig,), "calibrate": (CalibrateConfig,),
    "dataset": (CutConfig,), "adapt": (AdaptConfig,), "bench": (BenchConfig,),
}
PAIRS = [(command, cls) for command, classes in SOURCES.items() for cls in classes]


# a field whose option has another name than --FIELD-NAME
RENAMED = {("train", "pressure_gain_jitter"): "--gain-jitter", ("adapt", "shots_per_class"): "--shots",
           ("emulate", "duration_s"): "--duration", ("study", "column"): "--cv", ("study", "recipes"): "--recipe",
           ("study", "mode"): "--shots-mode", ("export-model", "target"): "--for"}


def _options(command: str) -> dict[str, object]:
    group = typer.main.get_command(app)
    for word in command.split():
        group = group.commands[word]  # type: ignore[attr-defined]
    return {p.name: p for p in group.params}  # type: ignore[attr-defined]


def _documented(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata]


@pytest.mark.parametrize("command, cls", PAIRS, ids=[f"{c}:{k.__name__}" for c, k in PAIRS])
def test_every_documented_field_is_an_option_with_its_default_help_and_bounds(command: str, cls: type) -> None:
    options = _options(command)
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
        wanted = {"default": option_default(f.default), "help": f.metadata["help"], "min": f.metadata.get("min"), "max": f.metadata.get("max")}
        if shown != wanted:
            wrong.append(f"{f.name}: option {shown} != field {wanted}")
        flag = RENAMED.get((command, f.name), "--" + f.name.replace("_", "-"))
        if flag not in option.opts:  # type: ignore[attr-defined]
            wrong.append(f"{f.name}: option {option.opts} is not {flag}")  # type: ignore[attr-defined]
    assert wrong == []


def _train_config(args: list[str], preset: str | None = None) -> TrainConfig:
    from etouch_tools.cli.train import _config
    from etouch_tools.learn.recipes import recipe_config

    command = typer.main.get_command(app).commands["train"]
    ctx = command.make_context("train", ["data", "--out", "model", *args, *(["--preset", preset] if preset else [])])
    config = TrainConfig(**{f.name: ctx.params[f.name] for f in _documented(TrainConfig)})
    return _config(ctx, preset, config, recipe_config)


def test_the_cli_config_matches_the_dataclass_defaults() -> None:
    """No option given: the TrainConfig train builds is TrainConfig() (no default restated elsewhere)."""
    assert _train_config([]) == TrainConfig()
    assert _train_config(["--gain-jitter", "0.3", "--epochs", "7"]) == dataclasses.replace(
        TrainConfig(), pressure_gain_jitter=0.3, epochs=7)


def test_train_shows_every_training_field_recipes_set_and_a_preset_keeps_what_was_typed() -> None:
    from etouch_tools.learn.recipes import RECIPES, recipe_config

    options = _options("train")
    set_by_recipes = {name for recipe in RECIPES.values() if recipe is not RECIPES["paper"] for name in recipe}
    assert set_by_recipes <= set(options), set_by_recipes - set(options)  # a recipe's setting can be typed too
    assert _train_config([], preset="person-norm") == recipe_config("person-norm")
    assert _train_config(["--norm-per", "site", "--rate-jitter", "0.2"], preset="people-aug") == recipe_config(
        "people-aug", norm_per="site", rate_jitter=0.2)
    assert _train_config(["--norm-per-typical", "--norm-per", "subject"]).norm_per_typical is True


def test_a_field_without_help_is_no_option() -> None:
    with pytest.raises(TypeError, match="TrainConfig.sub_steps: an option needs"):
        from_config(TrainConfig, "sub_steps")


# import: the defaults are the importers' dataclasses' (their help stays in the CLI: ingest owns the fields)
IMPORT_SOURCES = {
    "rate_hz": "ImportOptions", "grid": "ImportOptions", "pressure_unit": "ShapingOptions",
    "pressure_full_scale": "ShapingOptions", "tare_s": "ShapingOptions", "invert": "ShapingOptions",
    "field": "BagImportOptions", "shape": "BagImportOptions", "temperature_topic": "BagImportOptions",
    "proximity_topic": "BagImportOptions", "time_base": "BagImportOptions", "split_s": "BagImportOptions",
}


def test_the_import_options_have_the_importers_defaults() -> None:
    from etouch_tools.ingest import bagimport, importer, shaping

    classes = {"ImportOptions": importer.ImportOptions, "ShapingOptions": shaping.ShapingOptions,
               "BagImportOptions": bagimport.BagImportOptions}
    options = _options("import")
    wrong = {name: (options[name].default, f.default) for name, cls in IMPORT_SOURCES.items()  # type: ignore[attr-defined]
             for f in dataclasses.fields(classes[cls]) if f.name == name and options[name].default != f.default}  # type: ignore[attr-defined]
    assert wrong == {}
    assert all(options[name].help for name in IMPORT_SOURCES)  # type: ignore[attr-defined]


def test_the_library_functions_take_their_defaults_from_the_same_dataclasses() -> None:
    """The keyword defaults of the functions the commands call are the dataclass fields, not literals."""
    import inspect

    from etouch_tools.study.fewshot import run_fewshot
    from etouch_tools.study.harness import run_study
    from etouch_tools.synth.dataset import write_dataset, write_examples, write_scripted_session

    def defaults(fn) -> dict[str, object]:
        return {n: p.default for n, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}

    from etouch_tools.app.demo import run_demo
    from etouch_tools.bench import run as run_bench
    from etouch_tools.export.nir import export_nir
    from etouch_tools.fleet.run import classify_many
    from etouch_tools.ingest.cutting import cut_dataset
    from etouch_tools.learn.adapt import adapt
    from etouch_tools.learn.evaluation import calibrate, evaluate

    for fn, cls in ((run_study, StudyConfig), (write_dataset, DatasetConfig), (write_examples, ExamplesConfig),
                    (run_fewshot, FewShotConfig), (classify_many, FleetConfig), (run_demo, DemoConfig),
                    (export_nir, NirExportConfig),
                    (write_scripted_session, SessionConfig), (evaluate, EvaluateConfig), (calibrate, CalibrateConfig),
                    (cut_dataset, CutConfig), (adapt, AdaptConfig), (run_bench, BenchConfig)):
        got = defaults(fn)
        for f in _documented(cls):
            assert got[f.name] == f.default, (fn.__name__, f.name)
    assert defaults(run_fewshot)["column"] == StudyConfig.column  # the few-shot study holds out what study does
    assert defaults(run_fewshot)["adapt_epochs"] == AdaptConfig.epochs  # and adapts as adapt does
    assert (defaults(adapt)["lr"], defaults(adapt)["batch_size"]) == (AdaptConfig.lr, AdaptConfig.batch_size)


def test_one_skin_spec_serves_both_synth_commands() -> None:
    from etouch_tools.session.model import SkinLayout

    layout_names = [f.name for f in _documented(SkinSpec)]
    for command in ("synth dataset", "synth session"):
        assert set(layout_names) <= set(_options(command))
    assert SkinSpec().layout() == SkinLayout.canonical()
    small = SkinSpec(rows=8, cols=6, temperature_channels=0, rate_hz=100.0).layout()
    assert (small.rows, small.cols, small.temperature_count, small.sample_rate_hz, small.sensor_model) == (
        8, 6, 0, 100.0, "etouch-sim-8x6")


def test_a_grouped_option_reaches_the_command_as_one_dataclass(tmp_path) -> None:
    from typer.testing import CliRunner

    from etouch_tools.session.reader import SessionReader

    out = tmp_path / "s.mcap"
    result = CliRunner().invoke(app, ["synth", "session", str(out), "--script", "neutral:1", "--rows", "5",
                                      "--electrostatic-channels", "3"])
    assert result.exit_code == 0, result.output
    with SessionReader(out) as reader:
        layout = reader.layout()
    assert (layout.rows, layout.cols, layout.electrostatic_count) == (5, 12, 3)
    bad = CliRunner().invoke(app, ["synth", "session", str(tmp_path / "b.mcap"), "--script", "neutral:1", "--rows", "0"])
    assert bad.exit_code == 1 and "rows, cols, pitch and rate > 0" in bad.output
