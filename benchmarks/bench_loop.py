"""Latency from touch to answer: frames in over loopback UDP, the live SNN, commands out.

Two processes, as in use: `etouch-tools emulate --udp ... --receive` (the robot: it streams the
skin and receives the commands) and `etouch-tools record --classify --send udp://...` (the
shipped model, a decision every model step). Per decision:

- loop: from the arrival of the frame that completes the decision window (stamped by the
  recorder's receive thread) to its command leaving the recorder's socket;
- SNN: the model's own share of that (rate coding and the LIF network);
- robot: from the robot sending that frame to it receiving the command (both clocks are this
  machine's CLOCK_MONOTONIC), i.e. both loopback hops included.

Rounds are interleaved over the rates; each row is the median over rounds of each run's
percentile. The frame rates go up to the highest the recorder holds without loss.

    python benchmarks/bench_loop.py [--seconds 20] [--rounds 3] [--rates 200 1000 4000 8000]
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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.test_live_udp import free_udp_port, wait_until_bound  # noqa: E402 - the tests' helpers, one copy

CLI = [sys.executable, "-m", "etouch_tools"]
HOP_S = "0.125"  # one decision per model step of the shipped model: many decisions per run


def one_run(rate_hz: int, seconds: float, tmp: Path) -> dict:
    port, robot_port = free_udp_port(), free_udp_port()
    out, report = tmp / f"loop{rate_hz}.mcap", tmp / "robot.json"
    out.unlink(missing_ok=True)
    rec = subprocess.Popen(
        [*CLI, "record", "--source", f"udp://127.0.0.1:{port}", "--duration", str(seconds), "-o", str(out), "--json",
         "-q", "--classify", "--hop-s", HOP_S, "--send", f"udp://127.0.0.1:{robot_port}"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    wait_until_bound(port, rec, timeout_s=120)
    subprocess.run(
        [*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", str(seconds), "--rate-hz", str(rate_hz),
         "--loop-s", "10", "--receive", "--receive-port", str(robot_port), "--report-json", str(report)],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600,
    )
    summary = json.loads(rec.communicate(timeout=300)[0])
    robot = json.loads(report.read_text())
    sent = np.asarray(robot["frame_sent_mono_ns"], np.int64)
    first = robot["first_sequence"]
    e2e = [(c["receive_mono_ns"] - sent[c["frame_sequence"] - first]) / 1e6 for c in robot["commands"]
           if 0 <= c["frame_sequence"] - first < len(sent) and sent[c["frame_sequence"] - first] > 0]
    e2e = e2e[:-1] if e2e else e2e  # the last may be decided at the end of the stream, not on a frame's arrival
    loop, snn = summary.get("command_latency_ms", {}), summary.get("snn_ms", {})
    return {
        "frames_sent": robot["frames_acquired"], "frames_written": summary["frames"], "drops": summary["stats"]["drops"],
        "decisions": summary.get("classified_windows", 0), "commands_received": len(robot["commands"]),
        "commands_dropped": summary.get("commands_dropped", 0),
        "loop_p50": loop.get("p50", float("nan")), "loop_p99": loop.get("p99", float("nan")), "loop_max": loop.get("max", float("nan")),
        "snn_p50": snn.get("p50", float("nan")), "snn_p99": snn.get("p99", float("nan")),
        "robot_p50": float(np.percentile(e2e, 50)) if e2e else float("nan"),
        "robot_p99": float(np.percentile(e2e, 99)) if e2e else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="stream length per run (s)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (medians reported)")
    ap.add_argument("--rates", type=int, nargs="*", default=[200, 1000, 4000, 8000], help="frame rates (Hz)")
    args = ap.parse_args()
    runs: dict[int, list[dict]] = {r: [] for r in args.rates}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp_dir:
        for _ in range(args.rounds):
            for rate in args.rates:
                runs[rate].append(one_run(rate, args.seconds, Path(tmp_dir)))
    load_after = os.getloadavg()
    print(f"\n{args.rounds} interleaved rounds of {args.seconds:g} s per rate; load average {load_before[0]:.1f} before, "
          f"{load_after[0]:.1f} after (2 cores, shared)\n")
    print("| frames in (Hz) | decisions / run | frames lost (all runs) | commands dropped | loop p50 ms | loop p99 ms | "
          "loop max ms | SNN p50 ms | SNN p99 ms | robot p50 ms | robot p99 ms | p99 runs |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for rate, rs in runs.items():
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        lost = sum(r["frames_sent"] - r["frames_written"] for r in rs)
        p99s = ", ".join(f"{r['loop_p99']:.2f}" for r in rs)
        print(f"| {rate} | {med['decisions']:.0f} | {lost} | {sum(r['commands_dropped'] for r in rs)} | {med['loop_p50']:.2f} | "
              f"{med['loop_p99']:.2f} | {med['loop_max']:.2f} | {med['snn_p50']:.2f} | {med['snn_p99']:.2f} | "
              f"{med['robot_p50']:.2f} | {med['robot_p99']:.2f} | {p99s} |")
    print("\n" + json.dumps({str(k): v for k, v in runs.items()}))


if __name__ == "__main__":
    main()
