"""`etouch-tools calibrate`: fit a model's decision on labelled sessions it never saw."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_DATA_LOST, app, console, err_console, guarded, is_interactive, warn
from etouch_tools.cli._options import from_config
from etouch_tools.learn.evaluation import CalibrateConfig  # its fields are the options: defaults and help live there once


@app.command()
@guarded
def calibrate(
    model_dir: Annotated[Path, typer.Argument(help="Model directory to calibrate (left as it is).", show_default=False)],
    data_dir: Annotated[Path, typer.Argument(help="Labelled sessions the model was not trained on (manifest.csv + sessions).", show_default=False)],
    *,
    out: Annotated[Path, typer.Option("--out", "-o", help="Model directory to write: the same weights, the fitted decision in its card.")],
    split: str = from_config(CalibrateConfig, "split", "--split"),
    unsure_wrong_share: float = from_config(CalibrateConfig, "unsure_wrong_share", "--unsure-wrong-share"),
    capture_like: bool = from_config(CalibrateConfig, "capture_like", "--capture-like"),
    seed: int | None = from_config(CalibrateConfig, "seed", "--seed"),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a model already in --out.")] = False,
) -> None:
    """Fit the decision (temperature by log-likelihood, class prior shift to balanced predicted
    shares, unsure margin) on DATA_DIR and write MODEL_DIR's network with it to --out.

    classify, evaluate and view then use the calibrated probabilities; an unsure window holds still.
    Exit code 3 if some sessions could not be used (each is named on stderr).
    """
    from rich.progress import Progress

    from etouch_tools.cli.train import decision_line
    from etouch_tools.snn import load_model, save_model
    from etouch_tools.learn.evaluation import calibrate as run
    from etouch_tools.learn.training import check_model_output

    model = load_model(model_dir)
    check_model_output(out, overwrite=overwrite)
    with Progress(console=err_console, disable=not is_interactive(), transient=True) as progress:
        task = progress.add_task("reading sessions", total=None)
        calibrated, fit = run(model, data_dir, split=split, seed=seed, unsure_wrong_share=unsure_wrong_share,
                              capture_like=capture_like,
                              progress=lambda done, total: progress.update(task, completed=done, total=total))
    for line in fit["label_notes"]:
        warn(line)
    for line in fit["skipped"]:
        warn(f"skipped {line}")
    saved = save_model(out, calibrated.arrays, calibrated.card)
    console.print("  " + decision_line(saved), highlight=False)
    console.print(f"wrote {out} ({saved.model_id}, the weights of {model.model_id})", highlight=False)
    if fit["skipped"]:
        raise typer.Exit(EXIT_DATA_LOST)
