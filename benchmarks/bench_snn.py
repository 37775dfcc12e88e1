"""SNN (numpy and torch paths) vs CNN-1D: latency, throughput, training time, energy proxy.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_snn.py [--model DIR] [--calls N] [--json]

Same measurement as `etouch-tools bench`; this script sets the BLAS thread count through the
environment before numpy loads, and prints the table.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

from etouch_tools.snn import load_model  # noqa: E402
from etouch_tools.bench import TABLE_HEADER, run, table_rows  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    ap.add_argument("--calls", type=int, default=2000, help="timed batch-1 calls per implementation")
    ap.add_argument("--rounds", type=int, default=5, help="rounds; implementations take turns in each")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = ap.parse_args()
    model = load_model(args.model)
    r = run(model, calls=args.calls, rounds=args.rounds)
    r["model_id"] = model.model_id
    if args.json:
        print(json.dumps(r, indent=2))
        return
    w = r["window"]
    print(f"{model.model_id}: one {w['window_s']:g}-s window = {w['steps']} steps x {w['step_ms']:g} ms x 192 inputs; "
          f"threads torch {r['threads']['torch']}, blas {r['threads']['blas']}; medians; 'SNN advantage' > 1 favours the SNN")
    rows = [tuple(c.format(backend=r["snn_backend"]) for c in TABLE_HEADER), *table_rows(r)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("| " + " | ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(row)) + " |")
        if k == 0:
            print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    print(f"energy: {r['energy_model']}")


if __name__ == "__main__":
    main()
