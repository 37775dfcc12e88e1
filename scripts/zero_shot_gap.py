#!/usr/bin/env python
"""What the model sees: synthetic training-like windows against imported real captures (issue 23 item 5).

For each source (synthetic sessions as evaluated; the same sessions pressure-only; one touch of
each as `calibrate --capture-like` and `--touch-crop-prob` cut it; an imported real set scaled by
`snn.features.scale_uncalibrated` as classify scales it) and each class, the medians over windows of:

- steps: steps of the window with any pressure (touch duration at the model's step);
- peak / level: highest normalised taxel, mean normalised pressure over touched taxel-steps;
- area: share of the 144 taxels touched (> 0.02) per touched step; load: sum over taxels per touched step;
- rate: mean |change| of the load per touched step over the window's peak load;
- in/step: input spikes per step over the whole window (rate part, ON/OFF part);
- hid/step: hidden spikes per step; out: output spike counts per class (model's order).

    python scripts/zero_shot_gap.py --synthetic DIR --real NAME=DIR [--model DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from etouch_tools.snn.features import N_PRESSURE, PRESSURE  # noqa: E402

TOUCHED = 0.02  # normalised pressure above which a taxel counts as touched


def window_stats(model, x: np.ndarray, *, seed: int) -> dict[str, np.ndarray]:
    """Per-window statistics of (W, T, 192) normalised windows and the model's spikes on them."""
    p = x[:, :, PRESSURE]
    load = p.sum(axis=2)
    on = load > 0
    n_on = np.maximum(on.sum(axis=1), 1)
    touched = p > TOUCHED
    res = model.infer(x, rng=np.random.default_rng(seed))
    spikes = res.input_spikes
    dload = np.abs(np.diff(np.concatenate([np.zeros((len(x), 1)), load], axis=1), axis=1))
    return {
        "steps": on.sum(axis=1).astype(float),
        "peak": p.max(axis=(1, 2)),
        "level": np.where(touched.any(axis=(1, 2)), (p * touched).sum(axis=(1, 2)) / np.maximum(touched.sum(axis=(1, 2)), 1), 0),
        "area": (touched.sum(axis=2) / N_PRESSURE * on).sum(axis=1) / n_on,
        "load": (load * on).sum(axis=1) / n_on,
        "rate": (dload * on).sum(axis=1) / n_on / np.maximum(load.max(axis=1), 1e-9),
        "in_rate": spikes[:, :, :192].sum(axis=(1, 2)) / x.shape[1],
        "in_onoff": spikes[:, :, 192:].sum(axis=(1, 2)) / x.shape[1],
        "hidden": res.hidden_spikes.sum(axis=(1, 2)) / x.shape[1],
        "counts": res.output_counts.astype(float),
    }


def summarise(stats: dict[str, np.ndarray], y: np.ndarray, names: tuple[str, ...]) -> dict[str, dict]:
    out = {}
    for k, name in enumerate(names):
        m = y == k
        if not m.any():
            continue
        row = {key: float(np.median(v[m])) for key, v in stats.items() if key != "counts"}
        row["counts"] = np.median(stats["counts"][m], axis=0).round(1).tolist()
        row["predicted"] = np.bincount(stats["counts"][m].argmax(1), minlength=len(names)).tolist()
        row["windows"] = int(m.sum())
        out[name] = row
    return out


def sources(model, synthetic: Path | None, real: list[str], *, seed: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from etouch_tools.learn.capturelike import capture_windows
    from etouch_tools.learn.dataset import load_dataset
    from etouch_tools.learn.training import make_windows, pressure_only

    norm, steps = model.normalisation, model.steps_per_window
    out = {}
    load = {"step_ns": model.step_ns, "sub_steps": model.sub_steps, "class_names": model.class_names,
            "uncalibrated_peak_kpa": norm.pressure_typical_peak_kpa}
    if synthetic is not None:
        ds = load_dataset(synthetic, **load)
        idx = list(range(len(ds.items)))
        w = make_windows(ds, idx, norm, steps, modalities=model.modalities)
        out["synthetic"] = (w.x, w.y)
        out["synthetic, pressure only"] = (pressure_only(w).x, w.y)
        x, kept = capture_windows([it.raw for it in ds.items], steps, norm=norm, reference_kpa=norm.pressure_typical_peak_kpa,
                                  rng=np.random.default_rng([seed, 0xCA97]), step_s=model.step_ns / 1e9,
                                  step_peaks_by_session=[it.step_peaks_kpa for it in ds.items])
        out["synthetic, capture-like"] = (x, ds.labels()[kept])
    for item in real:
        name, _, path = item.partition("=")
        ds = load_dataset(Path(path), **load)
        w = make_windows(ds, list(range(len(ds.items))), norm, steps, modalities=model.modalities)
        out[name] = (w.x, w.y)
    return out


def main(argv: list[str] | None = None) -> int:
    from etouch_tools.snn import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--synthetic", type=Path, default=None, help="a synthetic dataset directory (synth dataset)")
    ap.add_argument("--real", action="append", default=[], help="NAME=DIR of an `etouch-tools import` output")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    model = load_model(args.model)
    table = {}
    for name, (x, y) in sources(model, args.synthetic, args.real, seed=args.seed).items():
        table[name] = summarise(window_stats(model, x, seed=args.seed), y, model.class_names)
    keys = ["windows", "steps", "peak", "level", "area", "load", "rate", "in_rate", "in_onoff", "hidden"]
    print("| source | class | " + " | ".join(keys) + " | out counts | predicted |")
    print("|" + "---|" * (len(keys) + 4))
    for name, rows in table.items():
        for cls, row in rows.items():
            vals = " | ".join(f"{row[k]:.3g}" for k in keys)
            print(f"| {name} | {cls} | {vals} | {row['counts']} | {row['predicted']} |")
    if args.json:
        args.json.write_text(json.dumps(table, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
