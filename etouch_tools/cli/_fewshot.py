"""`study --shots`: run the few-shot study (`etouch_tools.study.fewshot`) and print its table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from etouch_tools.cli._app import EXIT_DATA_LOST, console, err_console, warn


def run_shots(data_dir: Path, *, shots: str, draws: int, mode: str, column: str, recipes: list[str], seeds: list[int],
              epochs: int | None, bootstrap_seed: int, json_out: Path | None) -> None:
    from etouch_tools.study.fewshot import run_fewshot

    try:
        ks = [int(t) for t in shots.split(",") if t.strip()]
    except ValueError:
        raise typer.BadParameter(f"--shots {shots!r}: comma-separated integers (0 = the base model)") from None
    if len(recipes) != 1 or len(seeds) != 1:
        raise typer.BadParameter("--shots measures one recipe with one seed: give --recipe NAME and --seeds N")
    result = run_fewshot(data_dir, shots=ks, draws=draws, column=column, recipe=recipes[0], seed=seeds[0], epochs=epochs,
                         mode=mode, bootstrap_seed=bootstrap_seed,
                         progress=lambda line: err_console.print(line, highlight=False))
    for line in result["skipped"]:
        warn(f"skipped {line}")
    print_shots(result)
    if json_out:  # replaced like study's --json, but through the one atomic writer
        from etouch_tools.session.atomic import write_text

        write_text(json_out, json.dumps(result, indent=1) + "\n", overwrite=True)
        console.print(f"wrote {json_out}")
    if result["skipped"]:
        raise typer.Exit(EXIT_DATA_LOST)


def print_shots(r: dict[str, Any]) -> None:
    console.print(f"[bold]few-shot, leave one {r['group_column']} out[/]: {r['data_dir']}, {r['sessions']} sessions, "
                  f"{len(r['class_names'])} classes, recipe {r['recipe']} (seed {r['seed']}), mode {r['mode']}, "
                  f"{r['draws']} draws", highlight=False)
    t = Table(title=f"pooled balanced accuracy (median over draws; {r['ci_percent']:g} % bootstrap interval of the median draw)")
    for col in ("K", "bal. acc.", "interval", "draws", "base*", "people", "scored", "s"):
        t.add_column(col, justify="right", no_wrap=True)
    for row in r["shots"]:
        if row["median_run"] is None:
            t.add_row(str(row["shots"]), "-", "-", "-", "-", "0", "0", f"{row['seconds']:.0f}")
            continue
        run = row["runs"][row["median_run"]]
        p, same = run["pooled"], run.get("base_same_touches")
        lo, hi = p["ci"]
        t.add_row(str(row["shots"]), f"{row['median_balanced_accuracy']:.3f}", f"{lo:.2f}-{hi:.2f}",
                  f"{row['range'][0]:.2f}-{row['range'][1]:.2f}", f"{same['balanced_accuracy']:.3f}" if same else "",
                  str(len(row["people"])), str(p["n"]), f"{row['seconds']:.0f}")
    console.print(t)
    console.print("  draws: range over draws; base*: the base model (K = 0) on the same touches as the median draw; "
                  "scored: touches scored (never the shots); s: seconds", highlight=False)
    for row in r["shots"]:  # one line per K (the reasons, per person, are in the JSON)
        if row["excluded"]:
            who = ", ".join(line.split(":")[0] for line in row["excluded"])
            console.print(f"  K={row['shots']}: {len(row['excluded'])} excluded (a class with {row['shots']} or fewer "
                          f"touches): {who}", highlight=False)
