"""`etouch-tools adapt`: adapt a model's readout to one person from K labelled touches per class."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import app, console, guarded, warn


@app.command()
@guarded
def adapt(
    model: Annotated[Path, typer.Argument(help="Model directory to adapt (model.safetensors + model.json).", show_default=False)],
    data_dir: Annotated[Path, typer.Argument(help="Dataset directory (manifest.csv + sessions) of the person.", show_default=False)],
    *,
    out: Annotated[Path, typer.Option("--out", "-o", help="Model directory to write.")],
    shots: Annotated[int, typer.Option("--shots", min=0, help="Labelled touches per class used (drawn with --seed); "
                                       "0 (or left out) with --mode norm.")] = 0,
    subject: Annotated[str | None, typer.Option(help="Use only this subject's rows of the manifest.")] = None,
    mode: Annotated[str, typer.Option(help="readout (the model's normalisation kept), readout+norm (refitted on every touch "
                                      "of the person, labels unused), norm (that refit alone: no shots, no labels, the "
                                      "weights kept) or prototype (no training: the shots' hidden spike counts give a "
                                      "prototype per class, mixed into the readout).")] = "readout",
    seed: Annotated[int, typer.Option(help="Seed of the draw of the shots and of training.")] = 0,
    epochs: Annotated[int, typer.Option(min=1, help="Epochs of readout training (the shots choose the best).")] = 60,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a model already in --out (else refused before training).")] = False,
) -> None:
    """Keep the model's hidden layer (frozen) and fine-tune its readout on K touches per class of
    one person; the new card records the base model, shots, files, seed and mode."""
    from etouch_tools.learn.adapt import adapt as run_adapt

    command = "etouch-tools adapt " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2 else ""
    new, report = run_adapt(model, data_dir, shots_per_class=shots, seed=seed, mode=mode, subject=subject, out_dir=out,
                            epochs=epochs, overwrite=overwrite, command=command)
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
