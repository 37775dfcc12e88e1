"""`etouch-tools study`: a training recipe and its references, leave-one-group-out on the same folds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from etouch_tools.cli._app import EXIT_DATA_LOST, app, console, err_console, guarded, warn
from etouch_tools.cli._options import from_config
from etouch_tools.study.fewshot import FewShotConfig  # its fields and StudyConfig's are the options: defaults live there once
from etouch_tools.study.harness import StudyConfig


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


@app.command()
@guarded
def study(
    data_dir: Annotated[Path, typer.Argument(help="Dataset directory (manifest.csv + sessions).", show_default=False)],
    *,
    column: str = from_config(StudyConfig, "column", "--cv"),
    recipes: str = from_config(StudyConfig, "recipes", "--recipe"),
    refs: str = from_config(StudyConfig, "refs", "--refs"),
    seeds: str = from_config(StudyConfig, "seeds", "--seeds"),
    epochs: int | None = from_config(StudyConfig, "epochs", "--epochs"),
    bootstrap_seed: int = from_config(StudyConfig, "bootstrap_seed", "--bootstrap-seed"),
    nested: bool = from_config(StudyConfig, "nested", "--nested"),
    inner_folds: int = from_config(StudyConfig, "inner_folds", "--inner-folds"),
    json_out: Annotated[Path | None, typer.Option("--json", help="Write every prediction and score as JSON here.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Draw the pooled and per-fold scores to this PNG.")] = None,
    shots: Annotated[str | None, typer.Option(help="Few-shot adaptation instead: K[,K...] touches per class of the held-out person fine-tune the readout (0 = the base model); one --recipe, one seed.")] = None,
    draws: int = from_config(FewShotConfig, "draws", "--draws"),
    mode: str = from_config(FewShotConfig, "mode", "--shots-mode"),
) -> None:
    """Train each recipe once per held-out group (and seed) and score it on that group, beside a
    summary-feature baseline, a random forest and gradient-boosted trees on touch features and a
    non-spiking CNN fitted on the same folds. --nested adds the score of choosing the recipe (and the
    references' hyper-parameters) on each outer fold's training groups alone.

    Prints per-fold and pooled balanced accuracy with bootstrap intervals. Exit code 3 if some
    sessions could not be used.
    """
    from etouch_tools.study import run_study
    from etouch_tools.threads import one_thread

    one_thread()  # one BLAS/OpenMP thread: spare threads only spin on a shared 2-core box

    try:
        seed_list = [int(s) for s in _names(seeds)]
    except ValueError:
        raise typer.BadParameter(f"--seeds {seeds!r}: comma-separated integers") from None
    ref_list = [] if refs.strip() == "none" else _names(refs)
    if shots is not None:  # few-shot adaptation (study/fewshot.py)
        from etouch_tools.cli._fewshot import run_shots

        return run_shots(data_dir, shots=shots, draws=draws, mode=mode, column=column, recipes=_names(recipes),
                         seeds=seed_list, epochs=epochs, bootstrap_seed=bootstrap_seed, json_out=json_out)
    def say(line: str) -> None:
        err_console.print(line, highlight=False)
    result = run_study(data_dir, column=column, recipes=_names(recipes), refs=ref_list, seeds=seed_list, epochs=epochs,
                       bootstrap_seed=bootstrap_seed, progress=say, nested=nested, inner_folds=inner_folds)
    for line in result["skipped"]:
        warn(f"skipped {line}")
    print_study(result)
    if json_out:
        from etouch_tools.session.atomic import write_text

        write_text(json_out, json.dumps(result, indent=1) + "\n", overwrite=True)  # replaced, as before: a report of a run
        console.print(f"wrote {json_out}")
    if plot:
        from etouch_tools.study.plots import study_figure

        study_figure(result, plot)
        console.print(f"drew {plot}")
    if result["skipped"]:
        raise typer.Exit(EXIT_DATA_LOST)


def _ci(s: dict[str, Any]) -> str:
    lo, hi = s["ci"]
    return f"{lo:.2f}-{hi:.2f}"


def print_study(r: dict[str, Any]) -> None:
    """Two narrow tables (they fit 80 columns): pooled scores, then each held-out group's."""
    classes = ", ".join(f"{k} {v}" for k, v in r["classes"].items())
    console.print(f"[bold]leave one {r['group_column']} out[/]: {r['data_dir']}, {r['sessions']} sessions ({classes}), "
                  f"{len(r['folds'])} folds, seeds {', '.join(map(str, r['seeds']))}", highlight=False)
    many = len(r["seeds"]) > 1
    t = Table(title=f"pooled over the held-out groups ({'median over seeds; ' if many else ''}"
                    f"{r['ci_percent']:g} % bootstrap interval over sessions)")
    for col in ("method", "bal. acc.", "interval", "accuracy") + (("per seed",) if many else ()):
        t.add_column(col, justify="left" if col == "method" else "right", no_wrap=True)
    for m in r["methods"]:
        run = m["runs"][m["median_run"]]
        p = run["pooled"]
        cells = [m["name"], f"{p['balanced_accuracy']:.3f}", _ci(p), f"{p['accuracy']:.3f}"]
        if many:
            cells.append(" ".join(f"{x['pooled']['balanced_accuracy']:.2f}" for x in m["runs"]))
        t.add_row(*cells)
    console.print(t)
    f = Table(title="balanced accuracy per held-out group (the median run; interval below)")
    f.add_column(r["group_column"], no_wrap=True)
    f.add_column("n", justify="right")
    for m in r["methods"]:
        f.add_column(m["name"].replace("SNN ", "SNN\n"), justify="right", no_wrap=True)
    for k, fold in enumerate(r["folds"]):
        cells = [fold["held_out"] or "(empty)", str(fold["n_test"])]
        for m in r["methods"]:
            s = m["runs"][m["median_run"]]["folds"][k]
            cells.append(f"{s['balanced_accuracy']:.3f}\n{_ci(s)}")
        f.add_row(*cells)
    console.print(f)
    if "nested" in r:
        print_nested(r)
    for m in r["methods"]:
        console.print(f"  {m['name']}: {m['description']}", highlight=False)


def print_nested(r: dict[str, Any]) -> None:
    """What each outer fold chose, and each nested score beside the best fixed row it chose among."""
    nested = [m for m in r["methods"] if m["kind"] == "nested"]
    if not nested:
        return
    inner = r["nested"]["inner_folds"]
    t = Table(title=f"nested: chosen on the training groups ({'leave one out' if not inner else f'{inner} grouped folds'}; "
                    "the median run)")
    t.add_column(r["group_column"], no_wrap=True)
    for m in nested:
        t.add_column(m["name"], no_wrap=True)
    for k, fold in enumerate(r["folds"]):
        t.add_row(fold["held_out"] or "(empty)", *[m["runs"][m["median_run"]]["chosen"][k]["chosen"] for m in nested])
    console.print(t)
    by_name = {m["name"]: m for m in r["methods"]}
    for m in nested:
        p = m["runs"][m["median_run"]]["pooled"]
        line = f"  {m['name']}: {p['balanced_accuracy']:.3f} ({_ci(p)})"
        if m["best_fixed"]:
            b = by_name[m["best_fixed"]]
            q = b["runs"][b["median_run"]]["pooled"]
            line += (f" beside the best fixed row, {b['name']}: {q['balanced_accuracy']:.3f} ({_ci(q)}), "
                     "which was picked by its held-out scores")
        console.print(line, highlight=False)
