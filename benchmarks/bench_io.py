"""Session file throughput: write, read+decode to numpy, and the bare mcap reader (the ceiling).

Usage: python benchmarks/bench_io.py [--frames 100000] [--repeats 5]
All three run on the same file in one process, interleaved, so machine noise hits them alike;
the table shows medians and ratios. Targets (issue 2): write >= 50k frames/s, decode >= 70 % of the
bare reader.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from etouch_tools import wellknown as wk
from etouch_tools.session import codec
from etouch_tools.session.model import FrameBlock, SkinLayout
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.writer import SessionWriter


def quantised_frames(n: int, *, seed: int = 0) -> FrameBlock:
    """Idle noise with contact blobs 30 % of the time, quantised like ADC data (so it compresses realistically)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:12, 0:12]
    centre = rng.uniform(0, 12, (n, 2))
    contact = (rng.random(n) < 0.3)[:, None, None]
    blob = 60 * np.exp(-((yy - centre[:, 0, None, None]) ** 2 + (xx - centre[:, 1, None, None]) ** 2) / 6)
    pressure = np.round((np.abs(rng.normal(0, 0.3, (n, 12, 12))) + contact * blob) / 0.05) * 0.05
    return FrameBlock(
        np.arange(n, dtype=np.int64) * 5_000_000,
        np.arange(n, dtype=np.uint64),
        pressure.astype(np.float32),
        (np.round((31 + rng.normal(0, 0.05, (n, 24))) * 16) / 16).astype(np.float32),
        (np.round(rng.random((n, 24)) * 1024) / 1024).astype(np.float32),
    )


def write_file(path: Path, block: FrameBlock) -> float:
    start = time.perf_counter()
    with SessionWriter(path) as writer:
        writer.write_layout(SkinLayout.canonical(), log_time_ns=0)
        for i in range(0, len(block), 4096):
            writer.write_frames(block[i : i + 4096])
    return time.perf_counter() - start


def read_decode(path: Path) -> float:
    start = time.perf_counter()
    with SessionReader(path) as reader:
        frames = sum(len(b.pressure_kpa) for b in reader.iter_frame_blocks())
    assert frames > 0
    return time.perf_counter() - start


def bare_reader(path: Path, *, log_time_order: bool = True) -> float:
    start = time.perf_counter()
    with open(path, "rb") as f:
        messages = make_reader(f, validate_crcs=True).iter_messages(topics=[wk.TOPIC_FRAME], log_time_order=log_time_order)
        count = sum(1 for _ in messages)
    assert count > 0
    return time.perf_counter() - start


def rosbags_decode(path: Path, limit: int) -> float:
    """Per-message rosbags decoding (the general path), for scale."""
    start = time.perf_counter()
    with open(path, "rb") as f:
        for i, (_, _, msg) in enumerate(make_reader(f).iter_messages(topics=[wk.TOPIC_FRAME])):
            m = codec.decode(wk.MSG_TACTILE_FRAME, msg.data)
            np.asarray(m.pressure).reshape(m.rows, m.cols)
            if i + 1 == limit:
                break
    return (time.perf_counter() - start) * 1.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    n = args.frames
    block = quantised_frames(n)
    times: dict[str, list[float]] = {"write": [], "read+decode": [], "bare reader": [], "bare, file order": [], "rosbags decode": []}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        for _ in range(args.repeats):
            times["write"].append(write_file(path, block))
            times["read+decode"].append(read_decode(path))
            times["bare reader"].append(bare_reader(path))
            times["bare, file order"].append(bare_reader(path, log_time_order=False))
            times["rosbags decode"].append(rosbags_decode(path, n))
        size_mb = path.stat().st_size / 1e6
    rate = {k: n / statistics.median(v) for k, v in times.items()}
    ceiling = rate["bare reader"]
    print(f"{n} canonical frames (12x12 + 24 + 24 float32, 200 Hz), file {size_mb:.1f} MB, zstd; medians of {args.repeats}")
    print("bare reader = mcap make_reader(validate_crcs=True).iter_messages() in log-time order, no decoding")
    print(f"{'path':<16}{'frames/s':>12}{'x real time':>13}{'vs bare reader':>16}")
    for name, value in rate.items():
        print(f"{name:<16}{value:>12,.0f}{value / 200:>13,.0f}{value / ceiling:>15.0%}")
    print(f"targets: write >= 50,000 frames/s -> {'met' if rate['write'] >= 50_000 else 'MISSED'}; "
          f"read+decode >= 70 % of bare -> {'met' if rate['read+decode'] >= 0.7 * ceiling else 'MISSED'}")


if __name__ == "__main__":
    main()
