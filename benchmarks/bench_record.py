"""Highest frame rate the live recorder sustains over loopback UDP with zero drops, and its CPU share.

Two processes, as in use: `etouch-tools emulate --udp` (the device, cycling 1 s of simulated touch)
streams to `etouch-tools record --source udp://...`. For each skin and each rate the recorder's
CPU time is sampled (psutil) when it is listening and again when the stream ends: the steady
state, without start-up. A rate counts as sustained when every frame sent was
written and no drop was counted, in the median of the repeats.

    python benchmarks/bench_record.py [--seconds 3] [--repeats 3]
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

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.test_live_udp import free_udp_port, wait_until_bound  # noqa: E402 - the tests' helpers, one copy

CLI = [sys.executable, "-m", "etouch_tools"]
SKINS = {"12x12 canonical": ("12x12", [200, 1000, 2000, 4000, 8000]), "64x64": ("64x64", [200, 1000, 2000, 4000, 8000])}


def one_run(grid: str, rate_hz: int, seconds: float, tmp: Path) -> dict:
    port = free_udp_port()
    out, report = tmp / f"b{grid}_{rate_hz}.mcap", tmp / "em.json"
    for p in tmp.glob("b*.mcap"):
        p.unlink()
    rec = subprocess.Popen(
        [*CLI, "record", "--source", f"udp://127.0.0.1:{port}", "--duration", str(seconds + 1), "-o", str(out), "--json", "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    wait_until_bound(port, rec)
    proc = psutil.Process(rec.pid)
    cpu_before = sum(proc.cpu_times()[:2])  # after start-up (imports, socket): the steady state only
    subprocess.run(
        [*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", str(seconds), "--rate-hz", str(rate_hz),
         "--grid", grid, "--loop-s", "1", "--report-json", str(report)],
        check=True, stderr=subprocess.DEVNULL, timeout=120,
    )
    cpu_stream = sum(proc.cpu_times()[:2]) - cpu_before
    stdout = rec.stdout.read()
    _pid, status, usage = os.wait4(rec.pid, 0)
    rec.returncode = os.waitstatus_to_exitcode(status)
    summary, em = json.loads(stdout), json.loads(report.read_text())
    frames = em["frames_acquired"]
    return {
        "sent_hz": frames / em["send_wall_s"],
        "written": summary["frames"] / frames,
        "drops": summary["stats"]["drops"],
        "cpu_share": cpu_stream / em["send_wall_s"],
        "cpu_per_frame_us": cpu_stream / max(summary["frames"], 1) * 1e6,
        "cpu_total_s": usage.ru_utime + usage.ru_stime,
        "mb_s": out.stat().st_size / 1e6 / seconds if out.exists() else 0.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="stream length per run (s)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per configuration (medians reported)")
    ap.add_argument("--skins", nargs="*", default=list(SKINS), help=f"subset of {list(SKINS)}")
    args = ap.parse_args()
    rows, best = [], {}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        for name, (grid, rates) in SKINS.items():
            if name not in args.skins:
                continue
            for rate in rates:
                runs = [one_run(grid, rate, args.seconds, tmp) for _ in range(args.repeats)]
                med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
                ok = med["drops"] == 0 and med["written"] == 1.0 and med["sent_hz"] >= 0.95 * rate
                if ok:
                    best[name] = max(best.get(name, 0), rate)
                rows.append((name, rate, med, ok, sum(r["drops"] for r in runs)))
                print(f"  {name} {rate} Hz: {med}", file=sys.stderr, flush=True)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"\nrecorder over loopback UDP, {args.seconds:g} s per run, median of {args.repeats}; CPU = recorder process "
          f"(user+sys, steady state); {os.cpu_count()} cores, load average at the end {load}")
    print("| skin | target Hz | sent Hz | sent/target | written/sent | drops (all runs) | recorder CPU share | CPU us/frame | file MB/s | zero drops |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, rate, m, ok, all_drops in rows:
        print(f"| {name} | {rate} | {m['sent_hz']:.0f} | {m['sent_hz'] / rate:.2f} | {m['written']:.4f} | {all_drops} | "
              f"{m['cpu_share'] * 100:.1f} % | {m['cpu_per_frame_us']:.0f} | {m['mb_s']:.2f} | {'yes' if ok else 'no'} |")
    print()
    for name in args.skins:
        print(f"highest sustained rate, {name}: {best.get(name, 0)} Hz" + ("  (target >= 1000 Hz)" if name == "64x64" else ""))


if __name__ == "__main__":
    main()
