"""Export time and peak memory of `view` (session file -> .rrd), for a 5-s and a 10-minute session.

    python benchmarks/bench_view.py [--repeats 5]

Sessions are canonical 200 Hz skin files with every annotated channel, written by the test helper
(tests/view_sessions.py): spike rasters on a 5 ms step grid with 1-s windows every 0.5 s, which is
25x more raster rows than the shipped model's 125 ms steps, so the raster cost is an upper bound.
Times are medians (and the best) of in-process runs after one warm-up (rerun imported); "read only" is decoding
the same frames with SessionReader, to show what the Rerun logging adds. Peak RSS is measured in
a fresh process per export (VmHWM), next to the RSS of that process once its imports are done.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _rss_mb() -> float:
    """Peak RSS of this process image (VmHWM; ru_maxrss would carry the parent's peak over fork)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(src: str, out: str) -> None:
    """Run in a fresh process: one export, then print RSS after imports and peak RSS."""
    import rerun  # noqa: F401 - imports count in the baseline, not in the export

    from etouch_tools.view import export_rrd

    base = _rss_mb()
    export_rrd(src, out)
    print(json.dumps({"rss_after_imports_mb": base, "peak_rss_mb": _rss_mb()}))


def _timed_s(fn, repeats: int) -> tuple[float, float]:
    """(best, median) wall seconds over `repeats` runs after a warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times), statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description="view export benchmark")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per session (median)")
    parser.add_argument("--child", nargs=2, metavar=("SRC", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
        return

    from view_sessions import write_view_session

    from etouch_tools.session.reader import SessionReader
    from etouch_tools.view import export_rrd

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        d = Path(tmp)
        for name, seconds, repeats in (("5 s", 5.0, args.repeats * 3), ("10 min", 600.0, max(1, args.repeats // 2))):
            src = d / f"s{int(seconds)}.etouch.mcap"
            half = seconds / 2
            write_view_session(src, segments=(("comfort", half), ("stress", half)), seed=1)
            out = d / f"s{int(seconds)}.rrd"

            def read(src=src):
                with SessionReader(src) as r:
                    for _ in r.iter_frame_blocks(frames_per_block=4096, check_finite=False):
                        pass

            _, read_s = _timed_s(read, repeats)
            best_s, export_s = _timed_s(lambda src=src, out=out: export_rrd(src, out), repeats)
            report = export_rrd(src, out)
            run = subprocess.run([sys.executable, __file__, "--child", str(src), str(d / "child.rrd")],
                                 capture_output=True, text=True, check=True)
            mem = json.loads(run.stdout.strip().splitlines()[-1])
            rows.append({
                "session": name, "frames": report.frames, "raster_steps": report.spike_steps.get("input", 0),
                "mcap_mb": src.stat().st_size / 1e6, "rrd_mb": out.stat().st_size / 1e6,
                "read_s": read_s, "export_s": export_s, "best_s": best_s, "realtime_x": seconds / export_s, **mem,
            })
    head = (f"{'session':<8} {'frames':>7} {'raster':>7} {'mcap MB':>8} {'rrd MB':>7} {'read s':>8} "
            f"{'export s':>9} {'best s':>7} {'export/read':>11} {'x realtime':>10} {'RSS base MB':>11} {'peak RSS MB':>11}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['session']:<8} {r['frames']:>7} {r['raster_steps']:>7} {r['mcap_mb']:>8.2f} {r['rrd_mb']:>7.2f} "
              f"{r['read_s']:>8.4f} {r['export_s']:>9.4f} {r['best_s']:>7.4f} {r['export_s'] / r['read_s']:>11.1f} "
              f"{r['realtime_x']:>10.0f} {r['rss_after_imports_mb']:>11.0f} {r['peak_rss_mb']:>11.0f}")
    short, long = rows
    print(f"\n10 min / 5 s: {long['frames'] / short['frames']:.0f}x the frames, "
          f"{long['export_s'] / short['export_s']:.0f}x the export time, "
          f"peak RSS above the imports {short['peak_rss_mb'] - short['rss_after_imports_mb']:.0f} MB vs "
          f"{long['peak_rss_mb'] - long['rss_after_imports_mb']:.0f} MB")


if __name__ == "__main__":
    main()
