"""export-model --nir of the shipped model: wall time of the whole command, beside `etouch-tools
--version` (the interpreter and CLI start-up every command pays) and the in-process export alone.

Usage: python benchmarks/bench_export.py [--runs 5] [--model DIR]

Each run is a fresh process (`python -m etouch_tools ...`), round-robin with the start-up
baseline, so load on the shared machine hits both alike. Prints medians. Target (issue 15): the
command under 2 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

TARGET_S = 2.0
CLI = [sys.executable, "-m", "etouch_tools"]


def wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def in_process(model_dir: str | None, out: Path) -> tuple[float, float]:
    """(load_model s, export_nir s) in this process, after a warm-up export."""
    from etouch_tools.snn import load_model
    from etouch_tools.export.nir import export_nir

    export_nir(load_model(model_dir), out, overwrite=True)
    t0 = time.perf_counter()
    model = load_model(model_dir)
    t1 = time.perf_counter()
    export_nir(model, out, overwrite=True)
    return t1 - t0, time.perf_counter() - t1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    args = ap.parse_args()
    model_arg = [args.model] if args.model else []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "model.nir"
        startup, export = [], []
        for _ in range(args.runs):
            startup.append(wall([*CLI, "--version"]))
            export.append(wall([*CLI, "export-model", *model_arg, "--nir", str(out), "--overwrite"]))
        loads, writes = zip(*(in_process(args.model, out) for _ in range(args.runs)))
        size = out.stat().st_size
    rows = [
        ("etouch-tools --version (start-up)", statistics.median(startup)),
        ("etouch-tools export-model --nir (whole command)", statistics.median(export)),
        ("  in process: load_model", statistics.median(loads)),
        ("  in process: export_nir (build, write, read back)", statistics.median(writes)),
    ]
    print(f"{'measure (median of ' + str(args.runs) + ' runs)':<52} {'seconds':>8} {'/ target 2 s':>13}")
    for name, s in rows:
        print(f"{name:<52} {s:>8.3f} {s / TARGET_S:>12.2f}x")
    print(f"export-model minus start-up: {statistics.median(export) - statistics.median(startup):.3f} s; file {size} bytes")


if __name__ == "__main__":
    main()
