"""The demo: a scripted synthetic session, classified with the shipped model, saved as a Rerun view.

Library functions only (no subprocesses): synth -> session file -> classify -> .rrd.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from etouch_tools.config import option
from etouch_tools.view import ViewReport, export_rrd


@dataclass(frozen=True)
class DemoConfig:
    """The demo's touch: `run_demo`'s defaults (and `demo`'s options)."""

    script: str = option("neutral:10,comfort:10,affection:10,stress:10",  # segments twice the model's 5-s window
                         "Touch script: class:seconds,... (stress, neutral, comfort, affection).")
    seed: int = option(7, "Seed of the synthetic session (recorded in its metadata).")


@dataclass
class DemoResult:
    session: Path
    classified: Path
    rrd: Path
    view: ViewReport
    summary: str
    files: list[tuple[Path, str]] = field(default_factory=list)


def run_demo(
    out_dir: Path | str,
    *,
    script: str = DemoConfig.script,
    seed: int = DemoConfig.seed,
    model_dir: Path | str | None = None,
    progress: Callable[[str], None] = lambda msg: None,
) -> DemoResult:
    from etouch_tools.classify import ClassifyOptions, classify_file
    from etouch_tools.snn import load_model
    from etouch_tools.synth import parse_script
    from etouch_tools.synth.dataset import write_scripted_session

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    session, classified, rrd = out_dir / "demo.mcap", out_dir / "demo.etouch.mcap", out_dir / "demo.rrd"
    steps = parse_script(script)  # bad text: one InvalidDataError line, before anything is written
    progress(f"synthesizing {script} (seed {seed}) -> {session}")
    write_scripted_session(session, steps, seed=seed, overwrite=True)  # the demo folder is the demo's own: re-runs replace it
    model = load_model(model_dir)
    progress(f"classifying with model {model.model_id} -> {classified}")
    report = classify_file(session, classified, model, ClassifyOptions(overwrite=True))
    progress(f"exporting the Rerun view -> {rrd}")
    view = export_rrd(classified, rrd)
    share = ", ".join(f"{k} {v:.0%}" for k, v in report.class_share.items() if v > 0)
    agreement = "" if report.truth_agreement is None else f"; agrees with the script {report.truth_agreement:.0%} of the time"
    summary = f"{report.windows} windows classified ({share}){agreement}"
    files = [
        (session, f"synthetic session, {sum(d for _, d in steps):g} s, truth labels"),
        (classified, "classified: + input/hidden spikes, class, behaviour"),
        (rrd, "Rerun recording with the layout embedded"),
    ]
    return DemoResult(session, classified, rrd, view, summary, files)
