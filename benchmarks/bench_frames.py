"""Frames out as tables and arrays: `export --frames --parquet` and `--frames --npz` of a 30-min
200 Hz session, against reading its frames alone (the session reader's blocks) in the same process.

A scripted session (synthetic touch, all four classes, truth labels) is written once (the
benchmark of `classify` makes it the same way); then rounds interleave the three stages, each
timed in this process after one warm-up. Target: export >= 200x real time.

    python benchmarks/bench_frames.py [--minutes 30] [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.bench_classify import make_session  # noqa: E402 - one way to make the benchmark session

TARGET_X = 200.0


def read_only(src: Path) -> int:
    from etouch_tools.session.reader import SessionReader
    from etouch_tools.tables.frames import FRAMES_PER_BLOCK

    with SessionReader(src) as r:
        return sum(len(b) for b in r.iter_frame_blocks(frames_per_block=FRAMES_PER_BLOCK))


def main() -> None:
    from etouch_tools.tables.frames import export_frames_npz, export_frames_parquet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        src = tmp / "session.mcap"
        frames = make_session(src, args.minutes)
        real_s = frames / 200.0
        stages = {
            "read frames (baseline)": lambda: read_only(src),
            "--frames --parquet": lambda: export_frames_parquet([src], tmp / "f.parquet", overwrite=True),
            "--frames --npz": lambda: export_frames_npz([src], tmp / "f.npz", overwrite=True),
        }
        times: dict[str, list[float]] = {name: [] for name in stages}
        for fn in stages.values():
            fn()  # warm-up: imports, page cache
        for _ in range(args.rounds):
            for name, fn in stages.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
        sizes = {"--frames --parquet": (tmp / "f.parquet").stat().st_size, "--frames --npz": (tmp / "f.npz").stat().st_size}
        load = os.getloadavg()[0]
    base = statistics.median(times["read frames (baseline)"])
    print(f"\n{frames:,} frames ({args.minutes:g} min at 200 Hz, {src.name}); median of {args.rounds} interleaved rounds; "
          f"load average {load:.1f} (2 cores, shared)\n")
    print("| stage | median s | best s | x real time (median) | time vs reading alone | output MB | >= 200x |")
    print("|---|---|---|---|---|---|---|")
    for name, ts in times.items():
        med = statistics.median(ts)
        mb = f"{sizes[name] / 1e6:.0f}" if name in sizes else "-"
        ok = "yes" if real_s / med >= TARGET_X else "no"
        print(f"| {name} | {med:.2f} | {min(ts):.2f} | {real_s / med:,.0f} | {med / base:.2f}x | {mb} | {ok} |")


if __name__ == "__main__":
    main()
