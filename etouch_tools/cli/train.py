"""`etouch-tools train`: train the SNN on a directory of labelled sessions."""

from __future__ import annotations

import shlex
import signal
import sys
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_DATA_LOST, EXIT_INTERRUPTED, app, console, err_console, guarded, is_interactive, warn
from etouch_tools.cli._options import from_config
from etouch_tools.learn.training import TrainConfig  # its fields are the options: defaults and help live there once


@app.command()
@guarded
def train(
    ctx: typer.Context,
    data_dir: Annotated[Path, typer.Argument(help="Dataset directory: manifest.csv (file,label,subject[,split]) + sessions.", show_default=False)],
    *,
    out: Annotated[Path, typer.Option("--out", "-o", help="Model directory to write (model.safetensors + model.json).")],
    preset: Annotated[str | None, typer.Option(help="Start from a named recipe (paper, default, shipped, ...); options given on the command line override it.")] = None,
    val_subjects: Annotated[str | None, typer.Option(help="Comma-separated subjects for validation (implies a split by subject).")] = None,
    test_subjects: Annotated[str | None, typer.Option(help="Comma-separated subjects for test (implies a split by subject).")] = None,
    plot: Annotated[Path | None, typer.Option(help="Draw the training curves beside the confusion matrix (test, else validation) to this PNG.")] = None,
    init: Annotated[Path | None, typer.Option(help="Fine-tune from this model directory instead of a fresh network; with other classes, keep its hidden layer and train a new readout (transfer).")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a model already in --out (else refused before training).")] = False,
    split: str = from_config(TrainConfig, "split"),
    seed: int = from_config(TrainConfig, "seed"),
    epochs: int = from_config(TrainConfig, "epochs"),
    patience: int = from_config(TrainConfig, "patience"),
    batch_size: int = from_config(TrainConfig, "batch_size"),
    lr: float = from_config(TrainConfig, "lr"),
    step_ms: float = from_config(TrainConfig, "step_ms"),
    steps_per_window: int = from_config(TrainConfig, "steps_per_window"),
    modality_dropout: float = from_config(TrainConfig, "modality_dropout"),
    pressure_only_prob: float = from_config(TrainConfig, "pressure_only_prob"),
    noise_std: float = from_config(TrainConfig, "noise_std"),
    pressure_gain_jitter: float = from_config(TrainConfig, "pressure_gain_jitter", "--gain-jitter"),
    encoder_seed: int = from_config(TrainConfig, "encoder_seed"),
    splice_prob: float = from_config(TrainConfig, "splice_prob"),
    pressure_knee_kpa: float = from_config(TrainConfig, "pressure_knee_kpa"),
    flip_prob: float = from_config(TrainConfig, "flip_prob"),
    max_shift_taxels: int = from_config(TrainConfig, "max_shift_taxels"),
    zoom_prob: float = from_config(TrainConfig, "zoom_prob"),
    val_pressure_only_weight: float = from_config(TrainConfig, "val_pressure_only_weight"),
    warmth_prob: float = from_config(TrainConfig, "warmth_prob"),
    touch_crop_prob: float = from_config(TrainConfig, "touch_crop_prob"),
    uncalibrated_prob: float = from_config(TrainConfig, "uncalibrated_prob"),
    encoder: str = from_config(TrainConfig, "encoder"),
    delta_threshold: float = from_config(TrainConfig, "delta_threshold"),
    class_weighted: bool = from_config(TrainConfig, "class_weighted"),
    fit_window_steps: int = from_config(TrainConfig, "fit_window_steps"),
    label_smoothing: float = from_config(TrainConfig, "label_smoothing"),
    weight_decay: float = from_config(TrainConfig, "weight_decay"),
    delta_noise_z: float = from_config(TrainConfig, "delta_noise_z"),
    calibrate: Annotated[bool, typer.Option("--calibrate", help="Fit the model's decision (temperature, class prior shift, unsure margin) on the validation sessions and store it in the card (docs/snn.md, 'The decision').")] = False,
) -> None:
    """Train the LIF network (192 inputs, 480 with --encoder rate+delta, 600 with rate+delta+global; 128 hidden; N outputs) (surrogate-gradient BPTT, cross-entropy, Adam) and write the model.

    N is the number of classes: the sessions' label map (2-16 names; the four emotions by default).
    Works on any labelled sessions with a manifest (synthetic or imported). Prints validation and
    test scores next to a summary-feature baseline; exit code 3 if some sessions could not be used.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from etouch_tools.learn.recipes import recipe_config
    from etouch_tools.learn.training import StopRequest
    from etouch_tools.learn.training import train as run_training

    cfg = _config(ctx, preset, recipe_config)
    command = "etouch-tools train " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2 else ""
    interactive = is_interactive()
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), console=err_console, disable=not interactive, transient=False)
    with progress:
        loading = progress.add_task("loading sessions", total=None, info="")
        fitting = progress.add_task("training", total=cfg.epochs, info="", visible=False)

        def on_load(done: int, total: int) -> None:
            progress.update(loading, completed=done, total=total)

        def on_epoch(row: dict) -> None:
            info = _epoch_line(row)
            progress.update(fitting, completed=row["epoch"], visible=True, info=info)
            if not interactive:  # logs still show training move (and when an epoch is done)
                err_console.print(f"epoch {row['epoch']}/{cfg.epochs}: {info}", highlight=False)

        def on_split(subjects: dict, sizes: dict) -> None:
            for part, names in subjects.items():
                progress.console.print(f"  {part:5s} {sizes[part]:4d} sessions, subjects: {', '.join(names) or '-'}", highlight=False)

        stop = StopRequest()

        def on_sigint(signum: int, frame: object) -> None:
            # First Ctrl-C: finish the batch, keep the best model; a second one stops at once.
            stop.requested = True
            signal.signal(signal.SIGINT, signal.default_int_handler)
            progress.console.print("stopping after this batch; Ctrl-C again to abort without saving", highlight=False)

        previous = signal.signal(signal.SIGINT, on_sigint)
        try:
            model, report = run_training(data_dir, cfg, out_dir=out, init=init, on_load=on_load, on_epoch=on_epoch,
                                         command=command, val_subjects=tuple(_names(val_subjects)),
                                         test_subjects=tuple(_names(test_subjects)), on_split=on_split, stop=stop,
                                         overwrite=overwrite, calibrate=calibrate)
        except KeyboardInterrupt:
            err_console.print("interrupted: nothing saved", highlight=False)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        finally:
            signal.signal(signal.SIGINT, previous)
    for line in report.get("label_notes", []):
        warn(line)
    for line in report["skipped"]:
        warn(f"skipped {line}")
    tr = model.card["training"]
    console.print(f"  classes: {', '.join(model.class_names)}", highlight=False)
    counts = (model.card.get("data") or {}).get("split_counts") or {}
    console.print("  sessions: " + ", ".join(f"{name} {counts.get(name, 0)}" for name in ("train", "val", "test")),
                  highlight=False)
    fitted_to_s = tr.get("window_fitted_to_median_s")
    console.print(f"  window: {model.steps_per_window} x {model.step_ns / 1e6:g} ms = {model.steps_per_window * model.step_ns / 1e9:g} s"
                  + (f", fitted to the median training session ({fitted_to_s:g} s)" if fitted_to_s else ""), highlight=False)
    for note in model_notes(model) + training_notes(model.card):
        warn(note)
    ev = report["evaluation"]
    if plot:
        _plot(report, ev, plot, model.model_id)
    if report["interrupted_epoch"] is not None:
        err_console.print(f"interrupted in epoch {report['interrupted_epoch']}: saved the best model so far, from epoch "
                          f"{tr['best_epoch']}{_val(tr)}, to {out} ({model.model_id})", highlight=False)
        raise typer.Exit(EXIT_INTERRUPTED)
    for name in ("test", "test_pressure_only", "baseline_test"):
        s = ev.get(name)
        if s:
            f1 = " ".join(f"{k} {v['f1']:.2f}" for k, v in s["per_class"].items())
            console.print(f"  {name:18s} accuracy {s['accuracy']:.3f}  balanced {s['balanced_accuracy']:.3f}  macro-F1 {s['macro_f1']:.3f}  F1: {f1}")
    if calibrate:
        console.print("  " + decision_line(model), highlight=False)
    console.print(f"wrote {out} ({model.model_id}); {tr['epochs_run']} epochs, best epoch {tr['best_epoch']}{_val(tr)}, "
                  f"{tr['seconds']:.0f} s ({tr['median_epoch_s']:.2f} s/epoch)")
    if report["skipped"]:
        raise typer.Exit(EXIT_DATA_LOST)


def _names(text: str | None) -> list[str]:
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def _val(tr: dict) -> str:
    """The best epoch's validation figure, the one the progress bar showed for it."""
    v = tr.get("best_val_acc")
    return f" (validation accuracy {v:.3f})" if v is not None else ""


def _epoch_line(row: dict) -> str:
    return (f"loss {row['loss']:.3f} train acc {row['train_acc']:.3f} val acc {row['val_acc']:.3f} "
            f"(best {row['best_val_acc']:.3f} @ {row['best_epoch']})")


def _config(ctx: typer.Context, preset: str | None, recipe_config: Callable[..., TrainConfig]) -> TrainConfig:
    """TrainConfig from the command line; with --preset, the recipe's values where no option was given."""
    known = {f.name for f in fields(TrainConfig)}
    given = {name: value for name, value in ctx.params.items()
             if name in known and (preset is None or _typed(ctx, name))}
    if (_typed(ctx, "step_ms") or _typed(ctx, "steps_per_window")) and not _typed(ctx, "fit_window_steps"):
        given["fit_window_steps"] = 0  # a window asked for is the window used
    return recipe_config(preset or "default", **given)


def _typed(ctx: typer.Context, name: str) -> bool:
    """The option was given (command line or environment), not left at its default."""
    source = ctx.get_parameter_source(name)  # typer ships its own click: compare by name
    return getattr(source, "name", "") in ("COMMANDLINE", "ENVIRONMENT", "PROMPT")


def _plot(report: dict, ev: dict, path: Path, model_id: str) -> None:
    from etouch_tools.study.plots import training_figure

    part = "test" if ev.get("test") else "val"
    scores = dict(ev[part], part=part) if ev.get(part) else None
    training_figure(report["history"], scores, path, title=f"{model_id}: training")
    console.print(f"drew {path}")


def model_notes(model) -> list[str]:
    """What a user should know about what the model was trained with."""
    mods = model.card.get("modalities") or {}
    without = [m for m in ("temperature", "electrostatic") if mods.get(m) is False]
    if not without:
        return []
    return [f"the model was trained without {' and '.join(without)} channels: classify keeps them silent on files that have them"]


def training_notes(card: dict) -> list[str]:
    """What a user should know about how the training went: a model that has not learnt yet, and
    scores that are missing (a split too small to have test sessions)."""
    import math

    notes = []
    tr, counts = card["training"], (card.get("data") or {}).get("split_counts") or {}
    best = next((row for row in tr["history"] if row["epoch"] == tr["best_epoch"]), None)
    # Equal probabilities for every validation window: the output neurons never fire (cross-entropy
    # of a uniform guess is exactly ln K), so every estimate is the first class.
    if best is not None and abs(best.get("val_loss", math.nan) - math.log(len(card["class_names"]))) < 1e-4:
        notes.append(f"the model written (epoch {tr['best_epoch']}) gives every validation window equal class "
                     "probabilities (its output neurons stay silent): it has not learnt yet; train more optimiser "
                     "steps (more --epochs, a smaller --batch-size)")
    if counts and not counts.get("test"):
        notes.append("no test sessions (too few per class for a 70/15/15 split): no test score; the validation "
                     "sessions chose the epoch, so their score is optimistic")
    return notes



def decision_line(model) -> str:
    """The model's decision in one line (train --calibrate, calibrate)."""
    d, fit = model.decision, (model.card.get("decision") or {}).get("fit") or {}
    shift = ", ".join(f"{n} {v:+.2f}" for n, v in zip(model.class_names, d.log_prior_shift or ()))
    return (f"decision: temperature {d.temperature:.3g}, log prior shift ({shift or 'none'}), unsure below a "
            f"top-1 - top-2 gap of {d.unsure_margin:.3f}"
            + (f" (fitted on {fit.get('windows')} windows of the {fit.get('data')}: NLL {fit['nll_before']:.3f} -> "
               f"{fit['nll_after']:.3f}, {100 * fit['unsure_wrong_share']:.0f} % of wrong and "
               f"{100 * fit['unsure_right_share']:.0f} % of right answers unsure)" if fit else ""))
