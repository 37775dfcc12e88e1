"""`etouch-tools adapt`: adapt a model's readout to one person from K labelled touches per class."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import app, console, guarded, warn
from etouch_tools.cli._options import config_options
from etouch_tools.learn.adapt import AdaptConfig  # its documented fields are the options: defaults and help live there once


@app.command()
@guarded
@config_options(AdaptConfig, into="config", names={"shots_per_class": "--shots"})
def adapt(
    model: Annotated[Path, typer.Argument(help="Model directory to adapt (model.safetensors + model.json).", show_default=False)],
    data_dir: Annotated[Path, typer.Argument(help="Dataset directory (manifest.csv + sessions) of the person.", show_default=False)],
    *,
    out: Annotated[Path, typer.Option("--out", "-o", help="Model directory to write.")],
    config: AdaptConfig,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a model already in --out (else refused before training).")] = False,
) -> None:
    """Keep the model's hidden layer (frozen) and fine-tune its readout on K touches per class of
    one person; the new card records the base model, shots, files, seed and mode."""
    from etouch_tools.learn.adapt import adapt as run_adapt

    command = "etouch-tools adapt " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2 else ""
    shots, subject, mode = config.shots_per_class, config.subject, config.mode
    new, report = run_adapt(model, data_dir, shots_per_class=shots, seed=config.seed, mode=mode, subject=subject,
                            out_dir=out, epochs=config.epochs, overwrite=overwrite, command=command)
    a = report["adaptation"]
    if mode == "norm":
        console.print(f"wrote {out} ({new.model_id}) from {a['base_model']}: weights kept, normalisation {a['normalisation']}",
                      highlight=False)
        return
    for name in a["classes_without_shots"]:
        warn(f"class {name!r} has no touch in {data_dir}{f' (subject {subject})' if subject else ''}: its readout learns no example")
    if mode == "prototype":
        p = a["prototype"]
        console.print(f"wrote {out} ({new.model_id}) from {a['base_model']}: {len(report['files'])} shots ({shots} per "
                      f"class), mode prototype: mix {p['mix']:g} ({p['mix_chosen_by']}), the network right on "
                      f"{p['shots_accuracy']:.0%} of its shots", highlight=False)
        return
    tr = new.card["training"]
    console.print(f"wrote {out} ({new.model_id}) from {a['base_model']}: {len(report['files'])} shots "
                  f"({shots} per class), mode {mode}, normalisation {a['normalisation']}; {tr['epochs_run']} epochs, "
                  f"best epoch {tr['best_epoch']}, {tr['seconds']:.0f} s", highlight=False)
