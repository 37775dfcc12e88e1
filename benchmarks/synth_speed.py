"""Synthetic e-skin generation speed: frames/s (wall and CPU) and x real time, per layout and class.

    python benchmarks/synth_speed.py [--seconds 10] [--repeats 5]

Each cell generates `--seconds` of touch of one class with a fresh simulator and reports the
median over repeats (one process, one thread). "x real time" is frames/s over the frame rate.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.session.model import SkinLayout
from etouch_tools.synth import SkinSimulator

LAYOUTS = {
    "12x12 @ 200 Hz (canonical)": SkinLayout.canonical(),
    "64x64 @ 1 kHz, 24+24 ch": SkinLayout(
        rows=64, cols=64, sample_rate_hz=1000.0, sensor_model="sim-64x64", taxel_pitch_mm=2.0,
        temperature_names=tuple(f"T{i}" for i in range(24)), electrostatic_names=tuple(f"E{i}" for i in range(24)),
    ),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"| layout | class | frames/s wall (median of {args.repeats}) | frames per CPU-s | x real time (wall) |\n|---|---|---|---|---|")
    for name, layout in LAYOUTS.items():
        for cls in wk.EMOTIONS:
            rates, cpu_rates = [], []
            for r in range(args.repeats):
                sim = SkinSimulator(seed=r, layout=layout)
                t0, c0 = time.perf_counter(), time.process_time()
                block, _ = sim.generate(cls, args.seconds)
                rates.append(len(block) / (time.perf_counter() - t0))
                cpu_rates.append(len(block) / max(time.process_time() - c0, 1e-9))
            fps, cps = float(np.median(rates)), float(np.median(cpu_rates))
            print(f"| {name} | {cls} | {fps:,.0f} | {cps:,.0f} | {fps / layout.sample_rate_hz:.1f} |")


if __name__ == "__main__":
    main()
