"""`etouch-tools synth ...`: synthetic e-skin sessions and datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_INTERRUPTED, app, console, err_console, fail, guarded, is_interactive

synth_app = typer.Typer(
    help="Synthesize e-skin touch sessions (stress, neutral, comfort, affection) and datasets.",
    no_args_is_help=True,
)
app.add_typer(synth_app, name="synth")

_LAYOUT_HELP = "Skin layout option; the default is the canonical 12x12 skin with 24 temperature and 24 electrostatic channels."


def _layout(rows: int, cols: int, pitch_mm: float, temperature: int, electrostatic: int, rate_hz: float):
    from etouch_tools.errors import InvalidDataError
    from etouch_tools.session.model import SkinLayout

    if rows < 1 or cols < 1 or pitch_mm <= 0 or rate_hz <= 0 or temperature < 0 or electrostatic < 0:
        raise InvalidDataError("the skin needs rows, cols, pitch and rate > 0 and channel counts >= 0")
    base = SkinLayout.canonical()
    if (rows, cols, pitch_mm, temperature, electrostatic, rate_hz) == (
        base.rows, base.cols, base.taxel_pitch_mm, base.temperature_count, base.electrostatic_count, base.sample_rate_hz
    ):
        return base
    return SkinLayout(
        rows=rows, cols=cols, sample_rate_hz=rate_hz, sensor_model=f"etouch-sim-{rows}x{cols}", taxel_pitch_mm=pitch_mm,
        pressure_full_scale=base.pressure_full_scale,
        temperature_names=tuple(f"T{i:02d}" for i in range(temperature)),
        electrostatic_names=tuple(f"E{i:02d}" for i in range(electrostatic)),
    )


RowsOpt = Annotated[int, typer.Option("--rows", help="Pressure grid rows. " + _LAYOUT_HELP)]
ColsOpt = Annotated[int, typer.Option("--cols", help="Pressure grid columns.")]
PitchOpt = Annotated[float, typer.Option("--pitch-mm", help="Distance between taxel centres, mm.")]
TempOpt = Annotated[int, typer.Option("--temperature-channels", help="Number of temperature channels (degC).")]
ElecOpt = Annotated[int, typer.Option("--electrostatic-channels", help="Number of electrostatic proximity channels (0-1).")]
RateOpt = Annotated[float, typer.Option("--rate-hz", help="Frame rate, Hz.")]


@synth_app.command("dataset")
@guarded
def dataset(
    out_dir: Annotated[Path, typer.Argument(help="Directory to write sessions/*.mcap, manifest.csv and dataset.json into.")],
    *,
    per_class: Annotated[int, typer.Option("--per-class", help="Interactions (session files) per class.")] = 300,
    seed: Annotated[int, typer.Option("--seed", help="Dataset seed: the subjects, gestures and split follow from it.")] = 0,
    subjects: Annotated[int, typer.Option("--subjects", help="Number of simulated people in the dataset.")] = 24,
    duration_s: Annotated[float, typer.Option("--duration-s", help="Length of each interaction, seconds.")] = 5.0,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="Worker processes (capped at the CPU count).")] = 1,
    rows: RowsOpt = 12,
    cols: ColsOpt = 12,
    pitch_mm: PitchOpt = 4.0,
    temperature_channels: TempOpt = 24,
    electrostatic_channels: ElecOpt = 24,
    rate_hz: RateOpt = 200.0,
    classes: Annotated[str | None, typer.Option("--classes", help="Your own classes, NAME=EMOTION,... e.g. tap=neutral,stroke=comfort,pat=affection: each class is played with that emotion's touch; labels and label map name your classes.", show_default=False)] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing, non-empty OUT_DIR (it then holds exactly the new dataset).")] = False,
) -> None:
    """Write a labelled dataset: one session file per interaction, a manifest with a stratified 70/15/15 split."""
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from etouch_tools.errors import InvalidDataError
    from etouch_tools.synth.dataset import parse_classes, write_dataset

    if duration_s <= 0:
        raise InvalidDataError("--duration-s must be positive")
    layout = _layout(rows, cols, pitch_mm, temperature_channels, electrostatic_channels, rate_hz)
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
def session(
    out: Annotated[Path, typer.Argument(help="Session file to write (.mcap).")],
    *,
    script: Annotated[str, typer.Option("--script", help='Segments in order, CLASS:SECONDS,... e.g. "neutral:5,stress:5".')],
    seed: Annotated[int, typer.Option("--seed", help="Seed: the subject and every gesture follow from it.")] = 0,
    rows: RowsOpt = 12,
    cols: ColsOpt = 12,
    pitch_mm: PitchOpt = 4.0,
    temperature_channels: TempOpt = 24,
    electrostatic_channels: ElecOpt = 24,
    rate_hz: RateOpt = 200.0,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing OUT.")] = False,
) -> None:
    """Write one scripted session (as fast as possible) with a truth label per segment; an existing OUT is refused unless --overwrite."""
    from etouch_tools.synth import parse_script
    from etouch_tools.synth.dataset import write_scripted_session

    from etouch_tools.session.atomic import check_new_output

    check_new_output(out, overwrite=overwrite)  # before synthesizing
    segments = parse_script(script)
    layout = _layout(rows, cols, pitch_mm, temperature_channels, electrostatic_channels, rate_hz)
    block, labels = write_scripted_session(out, segments, seed=seed, layout=layout, overwrite=overwrite)
    console.print(f"wrote {out}: {len(block)} frames, {len(labels)} segments")
    for label in labels:
        console.print(f"  {label.class_name:<9} {label.start_time_ns / 1e9:7.2f}-{label.end_time_ns / 1e9:7.2f} s  {label.gesture}")


@synth_app.command("examples")
@guarded
def examples(
    out_dir: Annotated[Path, typer.Argument(help="Directory for the example sessions.")] = Path("recordings"),
    *,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the examples.")] = 7,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing example files.")] = False,
) -> None:
    """Write the small example sessions shipped in recordings/: one 5-s session per class and one mixed session."""
    from etouch_tools.synth.dataset import write_examples

    for path in write_examples(out_dir, seed=seed, overwrite=overwrite):
        console.print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
