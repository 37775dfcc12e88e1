"""The public functions of etouch-tools: what `import etouch_tools` exposes (docs/api.md).

Each is a keyword-only entry over the module that does the work (named in its docstring); the CLI
commands are skins over the same modules. Modules are imported inside the functions, so importing
this one stays lean. Errors are `etouch_tools.errors` exceptions (each has an `exit_code`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from etouch_tools.app.live import LiveResult
    from etouch_tools.classify.core import ClassifyOptions
    from etouch_tools.classify.report import FileReport
    from etouch_tools.ingest.bagimport import BagImportReport
    from etouch_tools.ingest.cutting import DatasetReport
    from etouch_tools.ingest.importer import ImportReport
    from etouch_tools.session.model import TouchLabel
    from etouch_tools.session.reader import SessionReader
    from etouch_tools.snn.model import SNNModel
    from etouch_tools.learn.training import TrainConfig
    from etouch_tools.tables.export import TableWritten
    from etouch_tools.view.export import ViewReport

def open_session(path: Path | str) -> SessionReader:
    """A session file for reading (`session.reader.SessionReader`; use it in a `with`): `layout()`,
    `read_frames()`, `labels()`, `channels()`, `metadata()`, `decoded(topic)`."""
    from etouch_tools.session.reader import SessionReader

    return SessionReader(path)


def synth_dataset(out_dir: Path | str, *, overwrite: bool = False, **options: Any) -> dict[str, Any]:
    """A labelled synthetic dataset: OUT_DIR/sessions/*.mcap, manifest.csv (stratified split) and
    dataset.json, whose content is returned (`synth.dataset.write_dataset`; options: seed, per_class,
    subjects, duration_s, layout, jobs, classes, progress; defaults: `synth.dataset.DatasetConfig`)."""
    from etouch_tools.synth.dataset import write_dataset

    return write_dataset(out_dir, overwrite=overwrite, **options)


def synth_session(path: Path | str, script: str, *, overwrite: bool = False, **options: Any) -> list[TouchLabel]:
    """One scripted synthetic session ("neutral:5,stress:5": class:seconds in order); its truth
    labels (`synth.dataset.write_scripted_session`; options: seed, layout, subject, classes)."""
    from etouch_tools.synth import parse_script
    from etouch_tools.synth.dataset import write_scripted_session

    return write_scripted_session(path, parse_script(script), overwrite=overwrite, **options)[1]


def record(output: Path | str, *, stop: threading.Event | None = None, on_status: Callable[[Any], None] | None = None,
           on_ready: Callable[[list[str]], None] | None = None, **options: Any) -> LiveResult:
    """Record a session from the simulator or a device, optionally classified, viewed and sent live
    (`app.live.record_live`). `options` are `app.live.LiveConfig`'s fields (source, script, seed,
    fast, duration_s, classify, model_dir, hop_s, views, send, ...); `stop` a `threading.Event`."""
    from etouch_tools.app.live import LiveConfig, record_live

    return record_live(LiveConfig(output=output, **options), stop=stop, on_status=on_status, on_ready=on_ready)


def import_log(source: Path | str, out_dir: Path | str, *, topic: str | None = None, overwrite: bool = False,
               **options: Any) -> BagImportReport:
    """A tactile topic of a ROS 1/2 bag or MCAP -> unlabelled session(s) in OUT_DIR
    (`ingest.logs.import_log`; options: field, shape, temperature_topic, proximity_topic, time_base,
    split_s, pressure_unit, pressure_full_scale, tare_s, invert)."""
    from etouch_tools.ingest.logs import import_log as run

    return run(source, out_dir, topic=topic, overwrite=overwrite, **options)


def import_dataset(dataset_dir: Path | str, out_dir: Path | str, *, label_map: Path | str | None = None,
                   overwrite: bool = False, **options: Any) -> ImportReport:
    """Foreign captures (NPZ/CSV + manifest.csv) -> a dataset of sessions (`ingest.importer`;
    options: `ingest.ImportOptions`' fields, rate_hz, grid, pressure_unit, ...)."""
    from etouch_tools.ingest.importer import ImportOptions
    from etouch_tools.ingest.importer import import_dataset as run

    return run(dataset_dir, out_dir, label_map=None if label_map is None else Path(label_map),
               options=ImportOptions(**options), overwrite=overwrite)


def label(path: Path | str, segments: Path | str, *, out: Path | str | None = None, in_place: bool = False,
          absolute: bool | None = None, overwrite: bool = False, notes: list[str] | None = None) -> list[TouchLabel]:
    """Truth segments (CSV start_s,end_s,label[,gesture,subject]) into a copy OUT of the session, or
    into the file itself with `in_place` (`ingest.segments.label_file`)."""
    from etouch_tools.ingest.segments import label_file, label_target

    target = label_target(path, out=out, in_place=in_place)
    return label_file(path, segments, out=target, absolute=absolute, overwrite=overwrite or in_place, notes=notes)


def make_dataset(sessions: Sequence[Path | str], out_dir: Path | str, *, overwrite: bool = False,
                 **options: Any) -> DatasetReport:
    """Every labelled segment of long sessions as its own session, with a manifest
    (`ingest.cutting.cut_dataset`; options: min_s; defaults: `ingest.cutting.CutConfig`)."""
    from etouch_tools.ingest.cutting import cut_dataset

    return cut_dataset([Path(s) for s in sessions], out_dir, overwrite=overwrite, **options)


def train(data_dir: Path | str, *, out_dir: Path | str, config: TrainConfig | None = None, recipe: str | None = None,
          **options: Any) -> tuple[SNNModel, dict[str, Any]]:
    """Train the SNN on a dataset folder and write the model to OUT_DIR; (model, report)
    (`learn.training.train`). `config` a TrainConfig, or `recipe` a name of RECIPES (default:
    "default", TrainConfig's defaults); `options`: init, overwrite, on_epoch, stop, val_subjects, ..."""
    from etouch_tools.errors import InvalidDataError
    from etouch_tools.learn.recipes import recipe_config
    from etouch_tools.learn.training import train as run

    if config is not None and recipe is not None:
        raise InvalidDataError("give a TrainConfig or a recipe name, not both")
    return run(data_dir, config if config is not None else recipe_config(recipe or "default"), out_dir=out_dir, **options)


def load_model(path: Path | str | None = None) -> SNNModel:
    """A model directory (model.json + model.safetensors); None: the model shipped in the package."""
    from etouch_tools.snn.model import load_model as load

    return load(path)


def evaluate(data_dir: Path | str, *, model: SNNModel | Path | str | None = None,
             progress: Callable[[int, int], None] | None = None, **options: Any) -> dict[str, Any]:
    """Per-class scores, balanced accuracy, confusion and a summary-feature baseline of a model on a
    split of a dataset (`learn.evaluation.evaluate`; options: split (test, val, train or all), seed,
    by_column; defaults: `learn.evaluation.EvaluateConfig`)."""
    from etouch_tools.learn.evaluation import evaluate as run

    return run(_model(model), data_dir, progress=progress, **options)


def study(data_dir: Path | str, **options: Any) -> dict[str, Any]:
    """Recipes and references leave-one-group-out on the same folds (`study.run_study`; options:
    column, recipes, refs, seeds, epochs, bootstrap_seed, progress)."""
    from etouch_tools.study.harness import run_study

    return run_study(data_dir, **options)


def classify_file(path: Path | str, out: Path | str | None = None, *, model: SNNModel | Path | str | None = None,
                  options: ClassifyOptions | None = None, progress: Callable[[int], None] | None = None,
                  **fields: Any) -> FileReport:
    """Classify one session into OUT (default NAME.etouch.mcap beside it): spikes, class estimates and
    behaviour channels added, every input record kept (`classify.core.classify_file`). `fields`
    override `options` (a ClassifyOptions): window_s, hop_s, seed, behaviour, overwrite, ..."""
    from dataclasses import replace

    from etouch_tools.classify.core import ClassifyOptions, default_output
    from etouch_tools.classify.core import classify_file as run

    options = replace(options or ClassifyOptions(), **fields)
    return run(path, default_output(Path(path)) if out is None else out, _model(model), options, progress=progress)


def classify_many(inputs: Sequence[Path | str], *, model: SNNModel | Path | str | None = None,
                  options: ClassifyOptions | None = None, out_dir: Path | str | None = None,
                  decisions: Path | str | None = None, **run_options: Any) -> list[FileReport]:
    """Classify many files or folders on an engine chosen by `engine`: "local" (`jobs` processes) or
    "ray" (`workers` actors at `address`; extra [fleet]) (`fleet.run.classify_many`; run_options:
    engine, output, jobs, address, workers, skip_existing, on_done, ...; defaults:
    `fleet.run.FleetConfig`). `decisions`: also a Parquet dataset of every decision there. Reports
    in input order."""
    from etouch_tools.fleet.run import classify_many as run

    loaded = _model(model)
    return run(inputs, model=loaded, model_dir=loaded.path if model is not None else None, options=options,
               out_dir=None if out_dir is None else Path(out_dir),
               decisions=None if decisions is None else Path(decisions), **run_options)


def export_decisions(files: Sequence[Path | str], out: Path | str, *, file_format: str | None = None,
                     overwrite: bool = False) -> TableWritten:
    """The decisions of classified files (folders: their NAME.etouch.mcap) as one CSV or Parquet
    table, by OUT's suffix or `file_format` (`tables.export.export_decisions`)."""
    from etouch_tools.tables.export import export_decisions as run

    return run(files, out, file_format=file_format, overwrite=overwrite)


def view(path: Path | str, *, save: Path | str | None = None, spawn: bool = False, connect: str | None = None,
         **options: Any) -> ViewReport:
    """A session in the Rerun viewer: saved as an .rrd (`save`), in the native viewer (`spawn`) or
    streamed to a running one (`connect`, a rerun+http:// URL) (`app.viewer.FileViews`; options:
    `app.viewer.ViewConfig`'s fields, bind, frames_per_block). A foreign log is refused (import it first)."""
    from etouch_tools.app.viewer import FileViews, ViewConfig
    from etouch_tools.errors import InvalidDataError

    if sum((save is not None, spawn, connect is not None)) != 1:
        raise InvalidDataError(f"{path}: view it with one of save=OUT.rrd, spawn=True or connect=URL")
    mode = "save" if save is not None else "spawn" if spawn else "connect"
    views = FileViews([Path(path)], mode, save=None if save is None else Path(save), connect=connect,
                      config=ViewConfig(**options))
    return views.show(path)


def _model(model: SNNModel | Path | str | None) -> SNNModel:
    from etouch_tools.snn.model import SNNModel, load_model as load

    return model if isinstance(model, SNNModel) else load(model)
