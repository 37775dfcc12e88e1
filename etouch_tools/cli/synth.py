"""`etouch-tools synth ...`: synthetic e-skin sessions and datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_INTERRUPTED, app, console, err_console, fail, guarded, is_interactive
from etouch_tools.cli._options import config_options, from_config
from etouch_tools.synth.dataset import DatasetConfig, ExamplesConfig, SessionConfig  # their fields are the options
from etouch_tools.synth.skin import SkinSpec  # the skin-layout options of dataset and session, once

synth_app = typer.Typer(
    help="Synthesize e-skin touch sessions (stress, neutral, comfort, affection) and datasets.",
    no_args_is_help=True,
)
app.add_typer(synth_app, name="synth")


@synth_app.command("dataset")
@guarded
@config_options(SkinSpec, into="skin")
def dataset(
    out_dir: Annotated[Path, typer.Argument(help="Directory to write sessions/*.mcap, manifest.csv and dataset.json into.")],
    *,
    per_class: int = from_config(DatasetConfig, "per_class", "--per-class"),
    seed: int = from_config(DatasetConfig, "seed", "--seed"),
    subjects: int = from_config(DatasetConfig, "subjects", "--subjects"),
    duration_s: float = from_config(DatasetConfig, "duration_s", "--duration-s"),
    jobs: int = from_config(DatasetConfig, "jobs", "--jobs", "-j"),
    skin: SkinSpec,
    classes: Annotated[str | None, typer.Option("--classes", help="Your own classes, NAME=EMOTION,... e.g. tap=neutral,stroke=comfort,pat=affection: each class is played with that emotion's touch; labels and label map name your classes.", show_default=False)] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing, non-empty OUT_DIR (it then holds exactly the new dataset).")] = False,
) -> None:
    """Write a labelled dataset: one session file per interaction, a manifest with a stratified 70/15/15 split."""
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from etouch_tools.synth.dataset import parse_classes, write_dataset

    layout = skin.layout()
    class_map = parse_classes(classes) if classes else None
    started = time.perf_counter()
    with Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=err_console, disable=not is_interactive(),
    ) as bar:
        task = bar.add_task("synthesizing", total=per_class * len(class_map or "1234"))
        try:
            info = write_dataset(
                out_dir, seed=seed, per_class=per_class, subjects=subjects, duration_s=duration_s, layout=layout,
                jobs=jobs, progress=lambda done, total: bar.update(task, completed=done), classes=class_map,
                overwrite=overwrite,
            )
        except KeyboardInterrupt:
            fail(f"interrupted: nothing written to {out_dir} (the dataset is renamed into place only when whole)",
                 code=EXIT_INTERRUPTED)
    elapsed = time.perf_counter() - started
    console.print(
        f"wrote {info['sessions']} sessions ({len(info['subjects'])} subjects, seed {seed}) to {out_dir} "
        f"in {elapsed:.1f} s"
    )


@synth_app.command("session")
@guarded
@config_options(SkinSpec, into="skin")
def session(
    out: Annotated[Path, typer.Argument(help="Session file to write (.mcap).")],
    *,
    script: Annotated[str, typer.Option("--script", help='Segments in order, CLASS:SECONDS,... e.g. "neutral:5,stress:5".')],
    seed: int = from_config(SessionConfig, "seed", "--seed"),
    skin: SkinSpec,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing OUT.")] = False,
) -> None:
    """Write one scripted session (as fast as possible) with a truth label per segment; an existing OUT is refused unless --overwrite."""
    from etouch_tools.synth import parse_script
    from etouch_tools.synth.dataset import write_scripted_session

    from etouch_tools.session.atomic import check_new_output

    check_new_output(out, overwrite=overwrite)  # before synthesizing
    segments = parse_script(script)
    block, labels = write_scripted_session(out, segments, seed=seed, layout=skin.layout(), overwrite=overwrite)
    console.print(f"wrote {out}: {len(block)} frames, {len(labels)} segments")
    for label in labels:
        console.print(f"  {label.class_name:<9} {label.start_time_ns / 1e9:7.2f}-{label.end_time_ns / 1e9:7.2f} s  {label.gesture}")


@synth_app.command("examples")
@guarded
def examples(
    out_dir: Annotated[Path, typer.Argument(help="Directory for the example sessions.")] = Path("recordings"),
    *,
    seed: int = from_config(ExamplesConfig, "seed", "--seed"),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing example files.")] = False,
) -> None:
    """Write the small example sessions shipped in recordings/: one 5-s session per class and one mixed session."""
    from etouch_tools.synth.dataset import write_examples

    for path in write_examples(out_dir, seed=seed, overwrite=overwrite):
        console.print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
