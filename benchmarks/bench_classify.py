"""classify throughput and memory, beside the time to merely read the same file (the ceiling).

Usage: python benchmarks/bench_classify.py [--minutes 10] [--rss-minutes 60] [--repeats 3] [--model DIR]

A scripted 200 Hz session (synthetic touch, all four classes, truth labels) is written once. Each
measurement runs in a fresh process on one core (one BLAS thread), round-robin, and reports the
process CPU time of the operation (the machine is shared; CPU time is the less noisy number) and
the peak RSS. Stages, each including the ones before it:

  read      SessionReader.iter_frame_blocks: read, decompress, decode to numpy (the ceiling)
  raw read  the bare mcap reader, frames as bytes, no decoding
  chunk read  classify's own read: each chunk read, decompressed, CRC-checked, its frames found by
            a struct walk and decoded to numpy (what the one-pass classify reads with; the
            stricter ceiling)
  + prep    + preprocessing to model steps (resampling, filtering, normalisation)
  + snn     + windows, rate coding and the SNN on every window (no output written)
  classify  classify_file end to end: + spike packing, messages, behaviour, the rewritten file.
            Its frames come from the copy's own read of each chunk (one pass; a struct walk over
            the decompressed records), not from the session reader, so it can beat "+ snn".

Targets (issue 4): classify >= 500x real time on one core, >= 50 % of the read ceiling, peak RSS
under 500 MB for a 1-hour session.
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
STAGES = ("read", "raw read", "chunk read", "+ prep", "+ snn", "classify")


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


def child(stage: str, src: Path, model_dir: str | None, out: Path) -> dict:
    """One measurement in this (fresh) process."""
    import resource
    import time

    import numpy as np

    from etouch_tools.session.reader import SessionReader
    from etouch_tools.snn import load_model

    model = load_model(model_dir)
    from etouch_tools.classify.core import ClassifyOptions, classify_file, plan
    from etouch_tools.classify.windows import Windower

    frames = 0
    cpu0, wall0 = time.process_time(), time.perf_counter()
    if stage == "raw read":
        from mcap.reader import make_reader

        with open(src, "rb") as f:
            for _ in make_reader(f, validate_crcs=True).iter_messages(topics=["/etouch/skin/frame"], log_time_order=False):
                frames += 1
    elif stage == "chunk read":
        from mcap.reader import make_reader as _mr

        from etouch_tools.classify.rewrite import _chunk_messages, _in_time_order
        from etouch_tools.session import codec

        with open(src, "rb") as f:
            summary = _mr(f).get_summary()
            ids = {c.id for c in summary.channels.values() if c.topic == "/etouch/skin/frame"}
            pending = []
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                f.seek(ci.chunk_start_offset)
                pending += _in_time_order(_chunk_messages(memoryview(f.read(ci.chunk_length + ci.message_index_length)), ids))[0]
                if len(pending) >= 4096:
                    frames += len(codec.decode_frames(pending))
                    pending = []
            frames += len(codec.decode_frames(pending)) if pending else 0
    elif stage == "classify":
        report = classify_file(src, out, model, ClassifyOptions())
        frames = report.frames
        assert report.one_pass, "the benchmark file should take the one-pass path"
    else:
        p = plan(model, ClassifyOptions())
        rng = np.random.default_rng(p.seed)
        with SessionReader(src) as r:
            prep = model.preprocessor(r.layout()) if stage != "read" else None
            win = Windower(window_steps=p.window_steps, hop_steps=p.hop_steps, step_ns=p.step_ns)
            for block in r.iter_frame_blocks():
                frames += len(block)
                if prep is None:
                    continue
                feats, ends = prep.features(block)
                for batch in win.push(feats, ends):
                    if stage == "+ snn":
                        model.infer(batch.features, rng=rng, backend=ClassifyOptions().backend)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"stage": stage, "frames": frames, "cpu_s": cpu, "wall_s": wall, "rss_mb": rss_mb}


def measure(stage: str, src: Path, model_dir: str | None, out: Path) -> dict:
    args = [sys.executable, __file__, "--child", stage, str(src), str(out)] + (["--model", model_dir] if model_dir else [])
    done = subprocess.run(args, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{stage} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="session length for the rate table")
    ap.add_argument("--rss-minutes", type=float, default=60.0, help="session length for the peak-RSS run (0: skip)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    ap.add_argument("--child", nargs=3, metavar=("STAGE", "SRC", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        stage, src, out = a.child
        print(json.dumps(child(stage, Path(src), a.model, Path(out))))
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
              f"median of {a.repeats} fresh processes, CPU time, one core\n")
        ceiling = statistics.median(r["cpu_s"] for r in runs["read"])
        own = statistics.median(r["cpu_s"] for r in runs["chunk read"])
        print("| stage | CPU s | frames/s | x real time | share of read ceiling | share of chunk-read ceiling | peak RSS MB |")
        print("|---|---|---|---|---|---|---|")
        for stage in STAGES:
            cpu = statistics.median(r["cpu_s"] for r in runs[stage])
            rss = max(r["rss_mb"] for r in runs[stage])
            print(f"| {stage} | {cpu:.2f} | {frames / cpu:,.0f} | {duration_s / cpu:,.0f} | {100 * ceiling / cpu:.0f} % "
                  f"| {100 * own / cpu:.0f} % | {rss:.0f} |")
        out_mb = (tmp / "out.etouch.mcap").stat().st_size / 1e6
        print(f"\noutput {out_mb:.1f} MB ({100 * (out_mb / size_mb - 1):.1f} % larger than the input)")
        if a.rss_minutes > 0:
            big = tmp / "hour.mcap"
            big_frames = make_session(big, a.rss_minutes, seed=2)
            src.unlink()
            r_read = measure("read", big, a.model, tmp / "hour.etouch.mcap")
            r_own = measure("chunk read", big, a.model, tmp / "hour.etouch.mcap")
            r = measure("classify", big, a.model, tmp / "hour.etouch.mcap")
            print(f"\n{a.rss_minutes:g}-min session ({big_frames} frames, {big.stat().st_size / 1e6:.0f} MB): classify peak RSS "
                  f"{r['rss_mb']:.0f} MB (read alone {r_read['rss_mb']:.0f} MB), CPU {r['cpu_s']:.1f} s = "
                  f"{big_frames / 200.0 / r['cpu_s']:,.0f}x real time, {100 * r_read['cpu_s'] / r['cpu_s']:.0f} % of the read ceiling, "
                  f"{100 * r_own['cpu_s'] / r['cpu_s']:.0f} % of the chunk-read ceiling")


if __name__ == "__main__":
    main()
