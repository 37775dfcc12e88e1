"""classify throughput and memory, side by side with merely reading the same file.

Usage: python benchmarks/bench_classify.py [--minutes 30] [--rss-minutes 60] [--repeats 3] [--model DIR]

A scripted 200 Hz session (synthetic touch, all four classes, truth labels) is written once. Each
measurement runs in a fresh process on one core (one BLAS thread), round-robin, and reports the
wall and CPU time of the operation, the wall time of the whole process (start-up, imports and
model load included) and the peak RSS. Stages:

  bare mcap   the `mcap` package's own reader iterating every message (`iter_messages()`, log-time
              order, no decoding): the reference the target is stated against
  chunk read  the session reader's frame path: each chunk read, decompressed, CRC-checked, its frames
              decoded to numpy at their message-index offsets (the I/O floor of classify)
  + prep      + preprocessing to model steps (resampling, filtering, normalisation)
  + snn       + windows, rate coding and the SNN on every window (no output written)
  classify    classify_file end to end: + spike packing, messages, behaviour, the rewritten file
  CLI         `etouch-tools classify FILE -o OUT` as a user runs it (CLI imports, the progress
              total, the fsync'd output, the summary table); wall = CPU = process wall, from spawn

Targets (issue 12): classify >= 1,000x real time and >= 1.5x the bare mcap reader's rate, in wall
time; peak RSS <= 150 MB for a 1-hour session. The machine is shared: the ratios, measured side by
side, are the numbers to read; medians of the repeats.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

SEGMENTS = ("neutral", "stress", "comfort", "affection")
STAGES = ("bare mcap", "chunk read", "+ prep", "+ snn", "classify", "CLI")


def make_session(path: Path, minutes: float, *, seed: int = 1) -> int:
    """Stream a scripted session to disk segment by segment (label, then its frames)."""
    from etouch_tools import wellknown as wk
    from etouch_tools.session.model import SkinLayout
    from etouch_tools.session.writer import SessionWriter, session_metadata
    from etouch_tools.synth import SkinSimulator

    layout = SkinLayout.canonical()
    sim = SkinSimulator(seed=seed, layout=layout)
    segment_s, frames = 30.0, 0
    with SessionWriter(path) as w:
        w.write_metadata("session", session_metadata(session_id=path.stem, source="sim", layout=layout, seed=seed))
        w.write_metadata(wk.METADATA_LABEL_MAP, wk.LABEL_MAP)
        w.write_layout(layout, log_time_ns=0)
        for i in range(int(round(minutes * 60 / segment_s))):
            block, label = sim.generate(SEGMENTS[i % 4], duration_s=segment_s)
            w.write_label(label)
            w.write_frames(block)
            frames += len(block)
    return frames


def child(stage: str, src: Path, model_dir: str | None, out: Path, process_start: float) -> dict:
    """One measurement in this (fresh) process."""
    import resource
    import time

    import numpy as np

    from etouch_tools.classify.core import ClassifyOptions, classify_file, plan
    from etouch_tools.classify.windows import Windower
    from etouch_tools.session.reader import SessionReader
    from etouch_tools.snn import load_model

    model = load_model(model_dir)
    frames = 0
    cpu0, wall0 = time.process_time(), time.perf_counter()
    if stage == "bare mcap":
        from mcap.reader import make_reader

        with open(src, "rb") as f:
            for _ in make_reader(f).iter_messages():
                frames += 1
    elif stage == "classify":
        report = classify_file(src, out, model, ClassifyOptions(overwrite=True))  # each round replaces its scratch output
        frames = report.frames
        assert report.one_pass, "the benchmark file should take the one-pass path"
    else:
        p = plan(model, ClassifyOptions())
        rng = np.random.default_rng(p.seed)
        with SessionReader(src) as r:
            prep = model.preprocessor(r.layout()) if stage != "chunk read" else None
            win = Windower(window_steps=p.window_steps, hop_steps=p.hop_steps, step_ns=p.step_ns)
            for block in r.frame_runs():
                frames += len(block)
                if prep is None:
                    continue
                feats, ends = prep.features(block)
                for batch in win.push(feats, ends):
                    if stage == "+ snn":
                        model.infer(batch.features, rng=rng, backend=ClassifyOptions().backend)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"stage": stage, "frames": frames, "cpu_s": cpu, "wall_s": wall, "rss_mb": rss_mb,
            "process_wall_s": time.time() - process_start}


def measure(stage: str, src: Path, model_dir: str | None, out: Path) -> dict:
    import time

    if stage == "CLI":
        return measure_cli(src, model_dir, out)
    args = [sys.executable, __file__, "--child", stage, str(src), str(out), repr(time.time())]
    args += ["--model", model_dir] if model_dir else []
    done = subprocess.run(args, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{stage} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure_cli(src: Path, model_dir: str | None, out: Path) -> dict:
    """The command end to end in a subprocess: wall time from spawn to exit; its own CPU and peak RSS."""
    import time

    args = [sys.executable, "-m", "etouch_tools", "classify", str(src), "-o", str(out), "--overwrite"]  # each round replaces its scratch output
    args += ["--model", model_dir] if model_dir else []
    t0 = time.perf_counter()
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _pid, status, usage = os.wait4(proc.pid, 0)  # this child's rusage alone
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"CLI failed:\n{proc.stderr.read().decode()}")
    proc.stderr.close()
    return {"stage": "CLI", "frames": 0, "cpu_s": usage.ru_utime + usage.ru_stime, "wall_s": wall,
            "rss_mb": usage.ru_maxrss / 1024, "process_wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0, help="session length for the rate table")
    ap.add_argument("--rss-minutes", type=float, default=60.0, help="session length for the peak-RSS run (0: skip)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    ap.add_argument("--child", nargs=4, metavar=("STAGE", "SRC", "OUT", "T0"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        stage, src, out, t0 = a.child
        print(json.dumps(child(stage, Path(src), a.model, Path(out), float(t0))))
        return

    with tempfile.TemporaryDirectory(prefix="bench_classify_") as tmp:
        tmp = Path(tmp)
        src = tmp / "session.mcap"
        frames = make_session(src, a.minutes)
        duration_s = frames / 200.0
        runs: dict[str, list[dict]] = {s: [] for s in STAGES}
        for _ in range(a.repeats):  # round-robin: noise hits every stage alike
            for stage in STAGES:
                runs[stage].append(measure(stage, src, a.model, tmp / "out.etouch.mcap"))
        size_mb = src.stat().st_size / 1e6
        print(f"\nsession: {a.minutes:g} min at 200 Hz, {frames} frames, {size_mb:.1f} MB; "
              f"median of {a.repeats} fresh processes, one core\n")
        med = {st: {k: statistics.median(r[k] for r in runs[st]) for k in ("cpu_s", "wall_s", "process_wall_s")} for st in STAGES}
        bare = med["bare mcap"]
        print("| stage | wall s | CPU s | process wall s | x real time (wall) | x real time (process wall) "
              "| rate vs bare mcap (wall) | rate vs bare mcap (CPU) | peak RSS MB |")
        print("|---|---|---|---|---|---|---|---|---|")
        for stage in STAGES:
            m = med[stage]
            rss = max(r["rss_mb"] for r in runs[stage])
            print(f"| {stage} | {m['wall_s']:.2f} | {m['cpu_s']:.2f} | {m['process_wall_s']:.2f} | {duration_s / m['wall_s']:,.0f} "
                  f"| {duration_s / m['process_wall_s']:,.0f} | {bare['wall_s'] / m['wall_s']:.2f}x | {bare['cpu_s'] / m['cpu_s']:.2f}x | {rss:.0f} |")
        out_mb = (tmp / "out.etouch.mcap").stat().st_size / 1e6
        print(f"\noutput {out_mb:.1f} MB ({100 * (out_mb / size_mb - 1):.1f} % larger than the input)")
        if a.rss_minutes > 0:
            big = tmp / "hour.mcap"
            big_frames = make_session(big, a.rss_minutes, seed=2)
            src.unlink()
            r = measure("classify", big, a.model, tmp / "hour.etouch.mcap")
            print(f"\n{a.rss_minutes:g}-min session ({big_frames} frames, {big.stat().st_size / 1e6:.0f} MB): classify peak RSS "
                  f"{r['rss_mb']:.0f} MB, wall {r['wall_s']:.1f} s = {big_frames / 200.0 / r['wall_s']:,.0f}x real time")


if __name__ == "__main__":
    main()
