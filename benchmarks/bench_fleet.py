"""Fleet benchmark: N sessions of 5 minutes through `classify` on Ray (2 workers, 1 worker) and on
the local pool (`--jobs 1`, `--jobs 2`), measured side by side in one run; then a run with a
worker SIGKILLed mid-file, the decisions table checked against the reports, a DuckDB query over the
sessions, and where each engine's time goes.

    nice -n 10 python benchmarks/bench_fleet.py --sessions 200 --repeats 3   # the issue's size (~9 GB of files)
    python benchmarks/bench_fleet.py --sessions 60 --minutes 2 --repeats 2   # the per-file cost check

Prints a table of wall times and ratios. Each configuration runs once per repeat, the
configurations interleaved within a round so that load on a shared machine hits them alike
(medians over --repeats); every run includes its engine's start-up. The last table takes one run
apart, in this process (`fleet.local.ProcessEngine` and `fleet.ray_engine.RayEngine` on the same
files): engine start, first file (worker start and model load), the round trip of each later
file, and CPU seconds per file counted over every process of the run (Ray's own included); from
these, the run size from which Ray 2 workers take at most 1.15x the time of `--jobs 2`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from etouch_tools import wellknown as wk  # noqa: E402
from etouch_tools.fleet.digest import content_digest  # noqa: E402
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel  # noqa: E402
from etouch_tools.session.writer import SessionWriter, session_metadata  # noqa: E402
from etouch_tools.synth import synthesize_session  # noqa: E402

TEMP = re.compile(r"^\..+\.(\d+)(?:-[0-9a-f]+\.etouch-tmp|\.tmp)$")  # a writer's temp file: its pid
RATIO_TARGET = 1.15  # Ray 2 workers / --jobs 2
DAY_NS = 86_400 * 10**9
BASE_NS = 1_796_000_000 * 10**9  # 2026-12-01
SCRIPTS = ("stress:60,neutral:60,comfort:60,affection:60,stress:60", "comfort:100,affection:100,neutral:100",
           "neutral:150,stress:150", "affection:75,comfort:75,stress:75,neutral:75")


def make_sessions(d: Path, n: int, minutes: float) -> None:
    """n sessions from a few synthesized ones, shifted in time over two days and ten robots."""
    layout = SkinLayout.canonical()
    seconds = minutes * 60
    bases = []
    for k, script in enumerate(SCRIPTS):
        parts = [p.split(":") for p in script.split(",")]
        scale = seconds / sum(float(s) for _, s in parts)
        bases.append(synthesize_session(",".join(f"{c}:{float(s) * scale:g}" for c, s in parts), seed=k))
    for i in range(n):
        block, labels = bases[i % len(bases)]
        shift = BASE_NS + (i % 2) * DAY_NS + i * 17 * 60 * 10**9
        moved = FrameBlock(block.log_time_ns + shift, block.sequence, block.pressure_kpa, block.temperature_c, block.electrostatic)
        with SessionWriter(d / f"robot{i % 10:02d}-{i:04d}.mcap") as w:
            w.write_metadata(wk.METADATA_SESSION, session_metadata(session_id=f"s{i:04d}", source="bench", layout=layout,
                                                                   robot_id=f"robot-{i % 10:02d}"))
            w.write_metadata(wk.METADATA_LABEL_MAP, wk.LABEL_MAP)
            w.write_layout(layout, log_time_ns=int(moved.log_time_ns[0]))
            for lab in labels:
                w.write_label(TouchLabel(lab.class_name, lab.start_time_ns + shift, lab.end_time_ns + shift, gesture=lab.gesture))
            w.write_frames(moved)


def classify(inputs: Path, out: Path, env: dict[str, str], *extra: str, kill: bool = False) -> tuple[float, bool]:
    """Wall seconds of one `classify` command; with kill, one Ray worker is SIGKILLed mid-file."""
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cmd = [sys.executable, "-m", "etouch_tools", "classify", str(inputs), "--out-dir", str(out), *extra]
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    killed = not kill
    while not killed and proc.poll() is None:
        for p in out.iterdir():
            m = TEMP.match(p.name)
            if m and int(m.group(1)) != proc.pid:
                try:
                    os.kill(int(m.group(1)), signal.SIGKILL)
                    killed = True
                except ProcessLookupError:
                    continue
                break
        time.sleep(0.005)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    return time.perf_counter() - started, killed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, default=200)
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=None, help="work directory (default: a temp dir, removed)")
    args = ap.parse_args()
    work = args.dir or Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    token = work / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(RAY_AUTH_TOKEN_PATH=str(token), PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0",
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")  # Ray on the loopback interface
    inputs = work / "in"
    inputs.mkdir(exist_ok=True)
    t = time.perf_counter()
    make_sessions(inputs, args.sessions, args.minutes)
    print(f"{args.sessions} sessions of {args.minutes:g} min written in {time.perf_counter() - t:.0f} s", flush=True)
    try:
        run(work, inputs, env, args)
        os.environ.update({k: v for k, v in env.items() if k.startswith("RAY_")})
        profile(inputs, work)
    finally:
        if args.dir is None:
            shutil.rmtree(work, ignore_errors=True)


def run(work: Path, inputs: Path, env: dict[str, str], args) -> None:
    # jobs1: the machine's own scaling from one core to two, the ceiling Ray's 2-vs-1 is read against
    configs = {"jobs1": ["--jobs", "1"], "jobs2": ["--jobs", "2"], "ray1": ["--engine", "ray", "--workers", "1"], "ray2": ["--engine", "ray", "--workers", "2"]}
    times: dict[str, list[float]] = {k: [] for k in configs}
    digests: dict[str, dict[str, str]] = {}
    for _ in range(args.repeats):
        for name, extra in configs.items():  # interleaved, so load changes on the shared box hit all alike
            out = work / name
            times[name].append(classify(inputs, out, env, *extra)[0])
            print(f"  {name}: {times[name][-1]:.1f} s", flush=True)
            digests[name] = {p.name: content_digest(p) for p in out.glob("*.etouch.mcap")}
            shutil.rmtree(out)
    tiny = work / "tiny"
    tiny.mkdir(exist_ok=True)
    shutil.copy(sorted(inputs.glob("*.mcap"))[0], tiny / "one.mcap")
    startup = classify(tiny, work / "tiny-out", env, "--engine", "ray", "--workers", "2")[0]
    single = classify(tiny, work / "tiny-out", env, "--jobs", "1")[0]

    out, dec, report = work / "kill", work / "dec", work / "report.json"
    kill_s, killed = classify(inputs, out, env, "--engine", "ray", "--workers", "2", "--decisions", str(dec), "--report", str(report), kill=True)
    kill_digests = {p.name: content_digest(p) for p in out.glob("*.etouch.mcap")}
    partial = [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    reports = json.loads(report.read_text())
    import duckdb

    con = duckdb.connect()
    rows = con.execute(f"select count(*) from read_parquet('{dec}/decisions/**/*.parquet', hive_partitioning=true)").fetchall()[0][0]
    query_s = []
    for _ in range(5):
        t = time.perf_counter()
        con.execute(f"select robot_id, date, sum(share_stress * duration_s) / 60 from '{dec}/sessions.parquet' group by all").fetchall()
        con.execute(f"select robot_id, date, count(*) from read_parquet('{dec}/decisions/**/*.parquet', hive_partitioning=true) "
                    "where estimate = 'stress' group by all").fetchall()
        query_s.append(time.perf_counter() - t)

    med = {k: statistics.median(v) for k, v in times.items()}
    touch_h = args.sessions * args.minutes / 60
    n = args.sessions
    print(f"\nfleet benchmark: {n} sessions x {args.minutes:g} min ({touch_h:.1f} h of touch), {os.cpu_count()} cores, "
          f"repeats={args.repeats} (interleaved rounds), load avg {os.getloadavg()[0]:.1f} at the end (the machine may be shared)")
    print(f"{'measure':44s} {'value':>12s} {'target':>10s}")
    rows_out = [
        ("jobs 1 wall s", f"{med['jobs1']:.1f}", ""),
        ("jobs 2 wall s", f"{med['jobs2']:.1f}", ""),
        ("ray 1 worker wall s", f"{med['ray1']:.1f}", ""),
        ("ray 2 workers wall s", f"{med['ray2']:.1f}", ""),
        ("ray start-up + 1 file, wall s", f"{startup:.1f}", ""),
        ("jobs 1, 1 file, wall s", f"{single:.1f}", ""),
        ("speed-up ray 2 vs ray 1", f"{med['ray1'] / med['ray2']:.2f}x", ">= 1.8x"),
        ("speed-up ray 2 vs ray 1, start-ups taken off", f"{(med['ray1'] - startup) / max(1e-9, med['ray2'] - startup):.2f}x", ""),
        ("speed-up jobs 2 vs jobs 1 (the box's own)", f"{med['jobs1'] / med['jobs2']:.2f}x", ""),
        ("ray 2 / jobs 2 (time ratio)", f"{med['ray2'] / med['jobs2']:.2f}", f"<= {RATIO_TARGET}"),
        ("ray 2 / jobs 2, start-ups taken off", f"{(med['ray2'] - startup) / max(1e-9, med['jobs2'] - single):.2f}", f"<= {RATIO_TARGET}"),
        ("speed-up ray 2 vs ray 1, per round (median)", f"{statistics.median(a / b for a, b in zip(times['ray1'], times['ray2'])):.2f}x", ""),
        ("outputs equal to jobs 2 (ray1, ray2)", f"{sum(digests['ray1'][k] == v for k, v in digests['jobs2'].items())}, "
                                                  f"{sum(digests['ray2'][k] == v for k, v in digests['jobs2'].items())} of {n}", f"{n} of {n}"),
        ("worker SIGKILLed mid-file", "yes" if killed else "missed", ""),
        ("  files classified after the kill", f"{sum(r['ok'] for r in reports)} of {n}", f"{n} of {n}"),
        ("  outputs equal to jobs 2", f"{sum(kill_digests.get(k) == v for k, v in digests['jobs2'].items())} of {n}", f"{n} of {n}"),
        ("  partial (.tmp) files left", str(len(partial)), "0"),
        ("decisions rows = sum of windows", f"{rows} = {sum(r['windows'] for r in reports)}", "equal"),
        ("DuckDB: two queries over the sessions, s", f"{statistics.median(query_s):.3f}", "< 1"),
        ("touch hours per core-hour (ray 1 worker)", f"{touch_h / (med['ray1'] / 3600):.0f}", ""),
        ("bytes per touch hour, input + output", f"{_bytes_per_hour(inputs, out, touch_h):.3g}", ""),
        ("decisions Parquet bytes per touch hour", f"{_tree_bytes(dec / 'decisions') / touch_h:.3g}", ""),
    ]
    for name, value, target in rows_out:
        print(f"{name:44s} {value:>12s} {target:>10s}")


def profile(inputs: Path, work: Path) -> None:
    """Where the time goes, for one process pool and one Ray run of 2 workers on the same files."""
    from etouch_tools.classify.core import ClassifyOptions
    from etouch_tools.fleet.local import ProcessEngine
    from etouch_tools.fleet.ray_engine import RayEngine
    from etouch_tools.snn import load_model

    files = sorted(inputs.glob("*.mcap"))
    options = ClassifyOptions()
    load_model(None)
    engines = {
        "--jobs 2": lambda: ProcessEngine(2, model_dir=None, options=options, decisions=None),
        "ray 2 workers": lambda: RayEngine(address=None, workers=2, files=len(files), model_dir=None, options=options, decisions=None),
    }
    got = {name: _one_run(make, files, work / "profile") for name, make in engines.items()}
    print(f"\nwhere the time goes ({len(files)} files, one run each, this process; load avg {os.getloadavg()[0]:.1f})")
    print(f"{'':44s} {'--jobs 2':>12s} {'ray 2 workers':>14s}")
    for key, label in (("start_s", "engine start (ray.init + actors; pool: spawn), s"),
                       ("first_s", "first file result (worker start + model load), s"),
                       ("trip_ms", "round trip per later file (wall - worker), ms"),
                       ("worker_s", "worker time per file, s"),
                       ("cpu_s", "CPU per file after start, every process, s"),
                       ("wall_s", "whole run (start to last file), s")):
        print(f"{label:44s} {got['--jobs 2'][key]:>12.3f} {got['ray 2 workers'][key]:>14.3f}")
    pool, ray = got["--jobs 2"], got["ray 2 workers"]
    per_pool, per_ray = (pool["wall_s"] - pool["start_s"]) / len(files), (ray["wall_s"] - ray["start_s"]) / len(files)
    print(f"{'wall per file after start, s':44s} {per_pool:>12.3f} {per_ray:>14.3f}  (ray / pool {per_ray / per_pool:.2f})")
    if RATIO_TARGET * per_pool > per_ray:
        n = max(0.0, (ray["start_s"] - RATIO_TARGET * pool["start_s"]) / (RATIO_TARGET * per_pool - per_ray))
        print(f"ray 2 / --jobs 2 <= {RATIO_TARGET} from about {n:.0f} files of this size "
              f"({n * per_pool * 2 / 60:.1f} core-minutes of work) on; below that Ray's start-up dominates")
    else:
        print(f"ray 2 / --jobs 2 stays above {RATIO_TARGET} at every size here: Ray's per-file cost is {per_ray / per_pool:.2f}x the pool's")


def _one_run(make, files: list[Path], out: Path) -> dict[str, float]:
    import psutil

    from etouch_tools.classify.batch import output_paths

    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    pairs = list(zip(files, output_paths(files, out=None, out_dir=out)))

    def tree_cpu() -> float:
        total = 0.0
        for proc in [psutil.Process(), *psutil.Process().children(recursive=True)]:
            try:
                c = proc.cpu_times()
                total += c.user + c.system + c.children_user + c.children_system
            except psutil.Error:
                continue
        return total

    t0 = time.perf_counter()
    eng = make()
    start_s, cpu0 = time.perf_counter() - t0, tree_cpu()  # CPU per file: counted from here
    queue, pending, submitted, trips, worker = list(range(len(pairs))), {}, {}, [], []
    try:
        while queue or pending:
            while queue and eng.idle():
                i = queue.pop(0)
                pending[eng.submit(*pairs[i])] = i
                submitted[i] = time.perf_counter()
            for handle, outcome in eng.wait(list(pending), 1.0):
                i = pending.pop(handle)
                report, _ = outcome
                trips.append(time.perf_counter() - submitted[i] - report.seconds)
                worker.append(report.seconds)
        wall_s = time.perf_counter() - t0
        cpu_s = (tree_cpu() - cpu0) / len(pairs)
    finally:
        eng.close()
    shutil.rmtree(out, ignore_errors=True)
    return {"start_s": start_s, "first_s": trips[0] + worker[0], "trip_ms": 1000 * statistics.median(trips[1:] or trips),
            "worker_s": statistics.median(worker), "cpu_s": cpu_s, "wall_s": wall_s}


def _tree_bytes(d: Path) -> int:
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file())


def _bytes_per_hour(inputs: Path, out: Path, touch_h: float) -> float:
    return (sum(p.stat().st_size for p in inputs.glob("*.mcap")) + _tree_bytes(out)) / touch_h


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
