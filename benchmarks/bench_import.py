"""Import of tactile bags against merely reading them with rosbags: a Float32MultiArray bag
(16 x 16 taxels @ 100 Hz) and a bag of per-taxel structs (64 taxels as `points[:].force` @ 100 Hz).

Usage: python benchmarks/bench_import.py [--minutes 60] [--repeats 3] [--storage mcap|sqlite3]
                                         [--bags multiarray,struct]
Each bag is written once with rosbags' own writer (quantised pressure with contact blobs, so it
compresses like sensor data). Then, interleaved in one process so machine noise hits both alike
(CPU time of this process as well as wall time: other jobs share the cores):
(a) read every message of the topic with rosbags (raw bytes, no decoding), (b) `import_bag` of the
topic to a session file. The table shows medians, the import's speed against real time and the
ratio of the two. Targets: import >= 500x real time (issue 13: the MultiArray bag; issue 21: the
nested-struct bag).
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the rosbags-written test bags

from foreign_bags import write_multiarray_bag, write_taxel_struct_bag_fast  # noqa: E402

from etouch_tools.ingest.bagimport import BagImportOptions, import_bag  # noqa: E402

RATE_HZ, ROWS, COLS = 100.0, 16, 16
STRUCT_GRID = (8, 8)  # 64 taxels as points[:].force


def blob_values(n: int, *, seed: int = 0, grid: tuple[int, int] = (ROWS, COLS)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows, cols = grid
    yy, xx = np.mgrid[0:rows, 0:cols]
    out = np.empty((n, rows * cols), np.float32)
    for start in range(0, n, 20_000):  # in pieces: a full hour at once would take 3 GB of float64
        k = min(20_000, n - start)
        centre = rng.uniform(0, rows, (k, 2))
        contact = (rng.random(k) < 0.3)[:, None, None]
        blob = 60 * np.exp(-((yy - centre[:, 0, None, None]) ** 2 + (xx - centre[:, 1, None, None]) ** 2) / 6)
        noise = np.abs(rng.normal(0, 0.3, (k, rows, cols)))
        out[start : start + k] = (np.round((noise + contact * blob) / 0.05) * 0.05).reshape(k, -1)
    return out


@contextlib.contextmanager
def _timed(into: list[tuple[float, float]]):
    """(wall s, CPU s of this process): CPU time, because other jobs share the machine's cores."""
    wall, cpu = time.perf_counter(), time.process_time()
    yield
    into.append((time.perf_counter() - wall, time.process_time() - cpu))


def read_only(bag: Path, topic: str) -> int:
    from rosbags.rosbag2 import Reader

    count = 0
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for _ in reader.messages(connections=conns):
            count += 1
    return count


BAGS = {  # name: (row label, topic, import options)
    "multiarray": ("Float32MultiArray 16x16", "/skin/pressure", {}),
    "struct": ("points[:].force 64 taxels", "/xServTopic", {"field": "points[:].force", "shape": STRUCT_GRID}),
}


def write_bag(name: str, bag: Path, n: int, storage: str) -> None:
    if name == "multiarray":
        write_multiarray_bag(bag, values=blob_values(n), rows=ROWS, cols=COLS, rate_hz=RATE_HZ, storage=storage)
    else:
        write_taxel_struct_bag_fast(bag, blob_values(n, seed=1, grid=STRUCT_GRID), rate_hz=RATE_HZ, storage=storage)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--bags", default="multiarray,struct", help="comma-separated: multiarray, struct")
    args = parser.parse_args()
    names = [b.strip() for b in args.bags.split(",") if b.strip()]
    if not names or set(names) - set(BAGS):
        parser.error(f"--bags takes {', '.join(BAGS)}")
    n = int(args.minutes * 60 * RATE_HZ)
    work = Path(tempfile.mkdtemp(prefix="bench-import-"))
    try:
        for name in names:
            t0 = time.perf_counter()
            write_bag(name, work / name, n, args.storage)
            print(f"wrote {n} messages ({args.minutes:g} min) of {BAGS[name][0]} with rosbags in {time.perf_counter() - t0:.1f} s")
        times: dict[tuple[str, str], list[tuple[float, float]]] = {(b, k): [] for b in names for k in ("read", "import")}
        for i in range(args.repeats):
            for name in names:  # interleaved: the same machine noise for every row
                _, topic, extra = BAGS[name]
                with _timed(times[name, "read"]):
                    assert read_only(work / name, topic) == n
                out = work / f"out-{name}-{i}"
                with _timed(times[name, "import"]):
                    report = import_bag(work / name, out, BagImportOptions(topic=topic, **extra))
                assert report.frames == n
                shutil.rmtree(out)
        _table(names, times, n)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _table(names: list[str], times: dict, n: int) -> None:
    duration_s = n / RATE_HZ
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in times.items()}
    print(f"\n{'bag':<27}{'step':<26}{'wall s':>8}{'CPU s':>8}{'msg/s (CPU)':>13}{'x real time (wall/CPU)':>25}{'CPU vs read':>13}")
    for name in names:
        for label, key in (("rosbags read (raw bytes)", "read"), ("import -> session file", "import")):
            wall, cpu = med[name, key]
            print(f"{BAGS[name][0]:<27}{label:<26}{wall:>8.2f}{cpu:>8.2f}{n / cpu:>13,.0f}"
                  f"{duration_s / wall:>13,.0f} / {duration_s / cpu:<9,.0f}{med[name, 'read'][1] / cpu:>11.2f}")
    for name in names:
        wall, cpu = med[name, "import"]
        verdict = "meets" if duration_s / cpu >= 500 else "misses"
        print(f"\nimport of {BAGS[name][0]}: {duration_s / cpu:,.0f}x real time in CPU time ({verdict} the 500x target; "
              f"{duration_s / wall:,.0f}x by the wall clock on this shared machine), "
              f"{cpu / med[name, 'read'][1]:.1f}x the CPU time of reading the bag")


if __name__ == "__main__":
    main()
