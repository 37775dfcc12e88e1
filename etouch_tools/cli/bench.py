"""`etouch-tools bench`: SNN vs CNN-1D latency, throughput, training time and energy proxy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from etouch_tools.bench import BenchConfig  # its fields are the options: defaults and help live there once
from etouch_tools.cli._app import app, console, guarded
from etouch_tools.cli._options import config_options


@app.command()
@guarded
@config_options(BenchConfig, into="config")
def bench(
    *,
    model_dir: Annotated[Path | None, typer.Option("--model", help="Model directory; default: the shipped model.")] = None,
    config: BenchConfig,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the table.")] = False,
) -> None:
    """Side by side in one run, one thread: window latency (batch 1, encoding included) p50/p99 of the
    SNN (compiled, numpy and torch paths) and a CNN-1D on the same input, throughput at batch 256, training
    time per epoch, and synaptic operations vs MACs with a 45 nm energy estimate."""
    from etouch_tools.snn import load_model
    from etouch_tools.bench import run

    model = load_model(model_dir)
    result = run(model, calls=config.calls, rounds=config.rounds, seed=config.seed)
    result["model_id"] = model.model_id
    if as_json:
        print(json.dumps(result, indent=2))
        return
    print_table(result)


def print_table(r: dict) -> None:
    from etouch_tools.bench import TABLE_HEADER, table_rows

    w = r["window"]
    t = Table(title=f"{r['model_id']}: one {w['window_s']:g}-s window = {w['steps']} steps x {w['step_ms']:g} ms x {w.get('inputs', 192)} inputs ({w.get('encoder', 'rate')}); "
                    f"threads torch {r['threads']['torch']}, blas {r['threads']['blas']}; medians")
    for col in TABLE_HEADER:
        t.add_column(col.format(backend=r["snn_backend"]), justify="left" if col == "measure" else "right")
    for row in table_rows(r):
        t.add_row(*row)
    console.print(t)
    console.print(f"energy: {r['energy_model']}")
