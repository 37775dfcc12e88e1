"""`etouch-tools classify`: SNN classification written back as annotated channels."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import EXIT_BAD_INPUT, EXIT_DATA_LOST, EXIT_OK, EXIT_USAGE, app, console, err_console, error, fail, guarded, printable, warn
from etouch_tools.cli._options import from_config
from etouch_tools.classify.behaviour import BehaviourConfig  # its field is --max-grip-force-n: the default lives there once
from etouch_tools.classify.core import ClassifyOptions  # these fields are the options: defaults and help live there once
from etouch_tools.fleet.run import FleetConfig


@app.command()
@guarded
def classify(
    inputs: Annotated[list[Path], typer.Argument(help="Session files (.mcap) or directories of them (recursive; *.etouch.mcap skipped).", show_default=False)],
    *,
    model: Annotated[Path | None, typer.Option("--model", help="Model directory (model.json + model.safetensors); default: the model shipped with etouch-tools.")] = None,
    output: Annotated[str | None, typer.Option("-o", "--output", help="Output file (one input only), or a directory (existing, or ending in /) to write NAME.etouch.mcap into. Default: NAME.etouch.mcap next to the input.")] = None,
    out_dir: Annotated[Path | None, typer.Option("--out-dir", help="Write NAME.etouch.mcap files into this directory (created if missing).")] = None,
    window_s: float | None = from_config(ClassifyOptions, "window_s", "--window-s"),
    hop_s: float | None = from_config(ClassifyOptions, "hop_s", "--hop-s"),
    seed: int | None = from_config(ClassifyOptions, "seed", "--seed"),
    max_grip_force_n: float = from_config(BehaviourConfig, "max_grip_force_n", "--max-grip-force-n"),
    behaviour: Annotated[Path | None, typer.Option("--behaviour", help="Behaviour map JSON: class name -> response, grip_force_fraction, touch_gain, response_delay_s, interaction_intensity. Default: the built-in map of the four emotions; a class without an entry holds still.", show_default=False)] = None,
    jobs: int = from_config(FleetConfig, "jobs", "--jobs", "-j"),
    fsync: bool = from_config(ClassifyOptions, "fsync", "--fsync"),
    report: Annotated[Path | None, typer.Option("--report", help="Write the per-file summary as JSON to this file.")] = None,
    engine: str = from_config(FleetConfig, "engine", "--engine"),
    address: str | None = from_config(FleetConfig, "address", "--address"),
    workers: int | None = from_config(FleetConfig, "workers", "--workers"),
    skip_existing: bool = from_config(FleetConfig, "skip_existing", "--skip-existing"),
    decisions: Annotated[Path | None, typer.Option("--decisions", help="Also write every decision as a Parquet dataset (partitioned by date) plus sessions.parquet into this directory.")] = None,
    overwrite: bool = from_config(ClassifyOptions, "overwrite", "--overwrite"),
) -> None:
    """Slide the SNN over each session and write NAME.etouch.mcap: every input record unchanged, plus
    input/hidden spike rasters per window, a class estimate per hop, a behaviour command per
    decision, `provenance` metadata and the model card (model.json) as an attachment.

    An existing output is refused (that file fails, its output left as it is) unless --overwrite.
    Exit code 0 when every file was classified, 1 when any file failed (the others still are),
    3 when a file was truncated or damaged (its complete part was classified).
    """
    from etouch_tools.classify.behaviour import check_limit
    from etouch_tools.classify.behaviour_map import read_map_json
    from etouch_tools.classify.core import plan
    from etouch_tools.errors import InvalidDataError
    from etouch_tools.fleet import classify_many
    from etouch_tools.snn import load_model

    try:  # a limit that is no limit (inf, nan, 1e308, <= 0) is a usage error, before any work
        check_limit("max_grip_force_n", max_grip_force_n)
    except InvalidDataError as exc:
        fail(f"--max-grip-force-n: {exc}", code=EXIT_USAGE)
    from etouch_tools.session.atomic import check_new_output, write_text

    if report is not None:
        check_new_output(report, overwrite=overwrite)  # before any work
    loaded = load_model(model)  # a bad model is one line, before any work starts
    behaviour_map = read_map_json(behaviour) if behaviour is not None else None
    options = ClassifyOptions(window_s=window_s, hop_s=hop_s, seed=seed, behaviour=BehaviourConfig(max_grip_force_n=max_grip_force_n),
                              behaviour_map=behaviour_map, fsync=fsync, overwrite=overwrite)
    for note in plan(loaded, options).notes:
        warn(note)
    with _Progress() as progress:
        reports = classify_many(inputs, model=loaded, options=options, model_dir=model, output=output, out_dir=out_dir,
                                engine=engine, jobs=jobs, address=address, workers=workers, skip_existing=skip_existing,
                                decisions=decisions, on_start=progress.start, on_done=progress.done, on_progress=progress.frames)
    _print_table(reports, loaded.class_names)
    skipped = sum(r.skipped for r in reports)
    if skipped:
        warn(f"{skipped} of {len(reports)} file(s) skipped: their outputs are up to date (--skip-existing)")
    _warn_notes(reports)
    if report is not None:
        write_text(report, json.dumps([r.to_json() for r in reports], indent=2) + "\n", overwrite=overwrite)
    failed = [r for r in reports if not r.ok]
    for r in reports:
        if r.ok and r.truncated:
            warn(f"{r.input}: {r.notes[-1]}")
    if failed:
        for r in failed:
            error(f"{r.error}")
        raise typer.Exit(EXIT_BAD_INPUT)
    raise typer.Exit(EXIT_DATA_LOST if any(r.truncated for r in reports) else EXIT_OK)


class _Progress:
    """One bar on a terminal: frames done (local engine, when the files' summaries count them), else
    files; hours of touch done; where the work runs. The run's first line says where."""

    def __enter__(self) -> _Progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.bar = Progress(
            TextColumn("[bold]classify"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[unit]}"),
            TextColumn("{task.fields[hours]:.2f} h of touch"), TimeElapsedColumn(), TimeRemainingColumn(),
            console=err_console, transient=True, disable=not err_console.is_terminal,
        )
        self.bar.__enter__()
        self.task = self.bar.add_task("classify", total=None, unit="files", hours=0.0)
        self.by_frames = False
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)

    def start(self, s) -> None:
        self.by_frames = s.frames is not None
        self.bar.update(self.task, total=s.frames if self.by_frames else s.files, unit="frames" if self.by_frames else "files")
        if s.engine == "ray":
            log = f" (Ray's own messages: {s.log})" if s.log else ""
            err_console.print(f"classify: {s.where}{log}", highlight=False, soft_wrap=True)

    def done(self, r) -> None:
        self.bar.update(self.task, advance=0 if self.by_frames else 1,
                        hours=self.bar.tasks[0].fields["hours"] + r.duration_s / 3600)

    def frames(self, n: int) -> None:
        if self.by_frames:
            self.bar.advance(self.task, n)


def _warn_notes(reports) -> None:
    """Notes a user must see (not only in --report): modalities not used or missing, unmapped classes,
    pressure normalised per recording or scaled by a full scale,
    files retried after their worker died, decisions that could not be written."""
    from etouch_tools.notes import FILE, RESULT, kind_of

    files: dict[str, list[str]] = {}  # note -> files (a batch of one robot's files says it once)
    for r in reports:
        for note in r.notes:
            if kind_of(note) == RESULT:
                files.setdefault(note, []).append(Path(r.input).name)
            elif kind_of(note) == FILE:
                warn(f"{r.input}: {note}")
    for note, names in files.items():
        warn(f"{names[0] if len(names) == 1 else f'{len(names)} files'}: {note}")


def _print_table(reports, class_names) -> None:
    from etouch_tools import wellknown as wk
    from etouch_tools.cli._tables import print_named_rows

    # share of decision time per class (the emotions as before: their first four letters)
    short = [c[:4] if c in wk.EMOTIONS else c[:8] for c in class_names]
    rows = []
    for r in reports:
        if not r.ok:
            rows.append([printable(Path(r.input).name), "", "", *([""] * len(class_names)), "", "", "[red]failed[/]"])
            continue
        if r.skipped:  # nothing was done: no figures to show
            rows.append([printable(Path(r.output).name), "", "", *([""] * len(class_names)), "", "", "[dim]skipped[/]"])
            continue
        shares = [f"{100 * r.class_share.get(c, 0.0):.0f} %" for c in class_names]
        agree = "" if r.truth_agreement is None else f"{100 * r.truth_agreement:.1f} %"
        status = "[yellow]truncated[/]" if r.truncated else "ok"
        rows.append([printable(Path(r.output).name), f"{r.duration_s:.1f}", str(r.windows), *shares, r.dominant_class or "", agree, status])
    print_named_rows(console, ["output", "dur s", "windows", *short, "dominant", "truth", "status"], rows)
    console.print("[dim]class columns: share of decision time; truth: agreement with /etouch/label/truth "
                  "(one window after each change excluded)[/]", soft_wrap=True)
