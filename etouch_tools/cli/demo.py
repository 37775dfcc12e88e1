"""`etouch-tools demo`: the whole chain on built-in defaults, in one command."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.app.demo import DemoConfig  # its fields are the options: defaults and help live there once
from etouch_tools.cli._app import EXIT_OK, app, console, guarded, warn
from etouch_tools.cli._options import from_config


@app.command()
@guarded
def demo(
    *,
    out: Annotated[Path, typer.Option("--out", help="Directory for the demo files (created if missing).")] = Path("etouch-demo"),
    script: str = from_config(DemoConfig, "script", "--script"),
    seed: int = from_config(DemoConfig, "seed", "--seed"),
    model: Annotated[
        Path | None,
        typer.Option("--model", help="Model directory (model.json + model.safetensors); default: the shipped model.", show_default=False),
    ] = None,
    open_viewer: Annotated[
        bool | None,
        typer.Option("--open/--no-open", help="Open the Rerun viewer on the result; default: when a display is available.", show_default=False),
    ] = None,
) -> None:
    """Record a scripted synthetic session, classify it with the shipped SNN model, and save the Rerun
    view (opening it when a display is available). Prints what it made and how to open it.
    """
    from etouch_tools.app.demo import run_demo
    from etouch_tools.view.targets import has_display, open_rrd

    result = run_demo(out, script=script, seed=seed, model_dir=model, progress=lambda msg: console.print(f"[dim]{msg}[/]", highlight=False, soft_wrap=True))
    console.print(f"[bold]demo[/] ({script}, seed {seed}) in {out}/:", highlight=False)
    for path, what in result.files:
        console.print(f"  {path}  ({path.stat().st_size / 1e6:.2f} MB)  {what}", highlight=False, soft_wrap=True)
    console.print(result.summary, highlight=False, soft_wrap=True)
    console.print(f"open the view with:  rerun {result.rrd}", highlight=False, soft_wrap=True)
    console.print(f"or stream it:        etouch-tools view {result.classified}", highlight=False, soft_wrap=True)
    if open_viewer is None:
        open_viewer = has_display()
    if open_viewer:
        if open_rrd(result.rrd):
            console.print("opened the Rerun viewer", highlight=False)
        else:
            warn("the `rerun` executable is not on PATH; open the .rrd file with the Rerun viewer yourself")
    raise typer.Exit(EXIT_OK)
