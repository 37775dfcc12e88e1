"""`etouch-tools evaluate`: score a model on labelled sessions."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from etouch_tools.cli._app import EXIT_DATA_LOST, app, console, err_console, guarded, is_interactive, warn
from etouch_tools.cli._options import from_config
from etouch_tools.learn.evaluation import EvaluateConfig  # its fields are the options: defaults and help live there once


@app.command()
@guarded
def evaluate(
    data_dir: Annotated[Path, typer.Argument(help="Dataset directory (manifest.csv + sessions, or labelled .mcap files).", show_default=False)],
    *,
    model_dir: Annotated[Path | None, typer.Option("--model", help="Model directory; default: the model shipped in the package.")] = None,
    split: str = from_config(EvaluateConfig, "split", "--split"),
    seed: int | None = from_config(EvaluateConfig, "seed", "--seed"),
    by_column: str | None = from_config(EvaluateConfig, "by_column", "--by-column"),
    plot: Annotated[Path | None, typer.Option(help="Draw the confusion matrix to this PNG file.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of tables.")] = False,
) -> None:
    """Per-class accuracy, precision, recall and F1, macro-F1, balanced accuracy and the confusion
    matrix, beside the paper's figures and a summary-feature baseline scored on the same sessions.

    Exit code 3 if some sessions could not be used (each is named on stderr).
    """
    from rich.progress import Progress

    from etouch_tools.snn import load_model
    from etouch_tools.learn.evaluation import evaluate as run

    model = load_model(model_dir)
    with Progress(console=err_console, disable=not is_interactive() or as_json, transient=True) as progress:
        task = progress.add_task("reading sessions", total=None)
        report = run(model, data_dir, split=split, seed=seed, by_column=by_column,
                     progress=lambda done, total: progress.update(task, completed=done, total=total))
    for line in report.get("label_notes", []):
        warn(line)
    for line in report["skipped"]:
        warn(f"skipped {line}")
    if plot:
        draw_confusion(report, plot)
    if as_json:
        print(json.dumps(report, indent=2))
    else:
        print_report(report)
        if plot:
            console.print(f"confusion matrix drawn to {plot}")
    if report["skipped"]:
        raise typer.Exit(EXIT_DATA_LOST)


def print_report(r: dict[str, Any]) -> None:
    console.print(f"[bold]{r['model_id']}[/] on {r['data_dir']} ({r['split']}, {r['sessions']} sessions, encoder seed {r['encoder_seed']})")
    d = r.get("decision") or {}
    if d and (d["temperature"] != 1.0 or any(d["log_prior_shift"] or ()) or d["unsure_margin"] > 0):
        console.print(f"  decision: temperature {d['temperature']:.3g}, log prior shift {d['log_prior_shift']}, "
                      f"unsure margin {d['unsure_margin']:.3f} (the model card's)", markup=False)
    for note in r["notes"]:
        console.print(f"  note: {note}")
    base = r["baseline"]
    t = Table(title="per class (accuracy = recall: share of the class classified right)")
    for col in ("class", "n", "precision", "recall", "F1", "accuracy", "paper accuracy", "baseline F1"):
        t.add_column(col, justify="right" if col != "class" else "left")
    for name, s in r["per_class"].items():
        paper = r["paper"]["per_class_accuracy"].get(name)  # the paper scored the four emotions only
        t.add_row(name, str(s["support"]), f"{s['precision']:.3f}", f"{s['recall']:.3f}", f"{s['f1']:.3f}",
                  f"{s['accuracy']:.3f}", "" if paper is None else f"{paper:.2f}", f"{base['per_class'][name]['f1']:.3f}")
    console.print(t)
    lo, hi = r["paper"]["f1_range"]
    paper = f"paper: F1 {lo:.2f}-{hi:.2f}; " if set(r["class_names"]) <= set(r["paper"]["per_class_accuracy"]) else ""
    console.print(f"accuracy {r['accuracy']:.3f}  balanced accuracy {r['balanced_accuracy']:.3f}  macro-F1 {r['macro_f1']:.3f}  "
                  f"({paper}chance {r['chance']:.2f})")
    console.print(f"baseline (class-weighted logistic regression on 12 summary features of the pressure; {base['protocol']}): "
                  f"accuracy {base['accuracy']:.3f}  balanced {base['balanced_accuracy']:.3f}  macro-F1 {base['macro_f1']:.3f}")
    c = Table(title="confusion (rows: true, columns: predicted)")
    c.add_column("")
    for name in r["class_names"]:
        c.add_column(name, justify="right")
    for name, row in zip(r["class_names"], r["confusion"]):
        c.add_row(name, *(str(v) for v in row))
    console.print(c)
    if "by_column" in r:
        b = Table(title=f"by {r['by_column']['column']}")
        for col in ("value", "label", "n", "accuracy", *r["class_names"]):
            b.add_column(col, justify="left" if col in ("value", "label") else "right")
        for value, g in r["by_column"]["groups"].items():
            b.add_row(value or "(empty)", g["label"], str(g["n"]), f"{g['accuracy']:.3f}", *(str(g["predicted"][k]) for k in r["class_names"]))
        console.print(b)


def draw_confusion(r: dict[str, Any], path: Path) -> None:
    from etouch_tools.study.plots import confusion_figure

    confusion_figure(r["confusion"], r["class_names"], path, title=f"{r['model_id']} · {r['split']} · macro-F1 {r['macro_f1']:.2f}")
