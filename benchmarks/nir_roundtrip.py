"""The exported NIR files in snnTorch, SpikingJelly and Norse (each through its own importer) against
`model.infer`'s path on the model's own test windows, a stress test of each importer's neuron, and
what the network costs per window (the figures of docs/neuromorphic.md).

Usage: python benchmarks/nir_roundtrip.py [--model DIR] [--encodings 5] [--limit N] [--stress-steps 2000]

The test windows are the card's synthetic dataset, test split, regenerated in memory (180 sessions
for the shipped model). Each window is rate-coded `--encodings` times (the card's encoder seed,
then seeds 1, 2, ...). Every file (`export-model`'s default and each `--for` target) is loaded by
every tool chain, called as docs/neuromorphic.md says (the file's `dt_s` passed where the importer
takes one), and its hidden and output spikes are compared with the project's numpy path.

The stress test feeds random currents on the weights' 2^-12 grid, concentrated around the
threshold (hundreds of membranes land on it exactly), straight into one LIF layer of each file's
parameters in each tool chain: far more near-threshold cases than the test windows hold.
Rockpool is tried when it is installed (it is not part of `[dev]`: its `[nir]` extra pins
nir<=1.0.4).

Then, on the card-seed coding: spikes per window, synaptic operations counted as
`etouch_tools/bench.py` counts them (input spikes x hidden fan-out + hidden spikes x output
fan-out), and energy at published per-operation figures beside its 45 nm estimate.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the oracle: tests/nir_consumers.py

LOIHI1_SOP_PJ = 23.6  # Loihi (first generation), minimum energy per synaptic spike op, Davies et al. 2018 (as quoted)
FILES = ("default", "snntorch", "spikingjelly", "norse")  # export-model's default, then each --for target


def export_all(model, d: Path) -> dict[str, Path]:
    from etouch_tools.export.nir import export_nir

    paths = {}
    for name in FILES:
        paths[name] = d / f"{name}.nir"
        export_nir(model, paths[name], **({} if name == "default" else {"target": name}))
    return paths


def consumers(model, windows: np.ndarray, encodings: int, paths: dict[str, Path]) -> dict[tuple[str, str], object]:
    """(tool chain, file) -> Comparison summed over the encodings, or the error that stopped the load."""
    from nir_consumers import TOOL_CHAINS, combined, compare, load

    runners: dict[tuple[str, str], object] = {}
    for tool in TOOL_CHAINS:
        for name, path in paths.items():
            try:
                runners[tool, name] = load(tool, path)
            except Exception as exc:  # noqa: BLE001 - a failed import is a result here
                runners[tool, name] = f"cannot load: {type(exc).__name__}: {exc}"
    parts: dict[tuple[str, str], list] = {k: [] for k, v in runners.items() if callable(v)}
    for k in range(encodings):
        spikes = model.infer(windows, rng=None if k == 0 else np.random.default_rng(k)).input_spikes
        for key in parts:
            parts[key].append(compare(model, runners[key], spikes, backend="numpy"))
    return {key: combined(parts[key]) if key in parts else runners[key] for key in runners}


def stress_currents(steps: int, *, neurons: int = 512, batch: int = 16, seed: int = 1) -> np.ndarray:
    """(batch, steps, neurons) float32 currents on the 2^-12 grid; half of them around 0.6 so that
    reset membranes often land exactly on the threshold."""
    rng = np.random.default_rng(seed)
    shape = (batch, steps, neurons)
    near = np.round(rng.normal(0.6, 0.35, shape) * 4096) / 4096
    small = np.round(rng.normal(0.0, 0.05, shape) * 4096) / 4096
    return np.where(rng.random(shape) < 0.5, near, small).astype(np.float32)


def stress(model, paths: dict[str, Path], steps: int) -> tuple[dict, int, int, np.ndarray]:
    """Each file's LIF parameters as one layer behind an identity Affine, in each tool chain."""
    import nir

    from etouch_tools.snn import lif
    from nir_consumers import TOOL_CHAINS, load

    currents = stress_currents(steps)
    n = currents.shape[-1]
    ref = lif.lif_scan_numpy(currents.transpose(1, 0, 2), beta=model.beta, threshold=model.threshold).transpose(1, 0, 2)
    theta = np.float32(model.threshold)
    v, on_threshold = np.zeros(currents.shape[::2], np.float32), np.zeros(2, np.int64)
    for t in range(currents.shape[1]):
        h = np.float32(model.beta) * v + currents[:, t]
        on_threshold += [(h == theta).sum(), (h == np.nextafter(theta, np.float32(2))).sum()]
        v = np.where(h > theta, np.float32(0), h).astype(np.float32)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in paths.items():
            lif1 = nir.read(str(path)).nodes["lif1"]
            def full(a) -> np.ndarray:
                return np.full(n, a[0], np.float32)
            nodes = {"input": nir.Input(input_type={"input": np.array([n])}),
                     "fc1": nir.Affine(weight=np.eye(n, dtype=np.float32), bias=np.zeros(n, np.float32)),
                     "lif1": nir.LIF(tau=full(lif1.tau), r=full(lif1.r), v_leak=full(lif1.v_leak), v_threshold=full(lif1.v_threshold),
                                     v_reset=full(lif1.v_reset)),
                     "output": nir.Output(output_type={"output": np.array([n])})}
            graph = nir.NIRGraph(nodes=nodes, edges=[("input", "fc1"), ("fc1", "lif1"), ("lif1", "output")],
                                 metadata=dict(nir.read(str(path)).metadata))
            one = Path(tmp) / f"{name}.nir"
            nir.write(str(one), graph)
            for tool in TOOL_CHAINS:
                _, spikes = load(tool, one)(currents)
                out[tool, name] = int((spikes != ref).sum())
    return out, int(ref.size), int(ref.sum()), on_threshold


def rockpool(path: Path) -> str:
    try:
        import rockpool
        from rockpool.nn.modules.torch.nir import from_nir
    except Exception as exc:  # noqa: BLE001
        return f"not installed here ({type(exc).__name__}: {exc})"
    try:
        import nir

        from_nir(nir.read(str(path)))
    except Exception as exc:  # noqa: BLE001
        return f"rockpool {rockpool.__version__}: cannot load: {type(exc).__name__}: {exc}"
    return f"rockpool {rockpool.__version__}: loaded"


def costs(model, windows: np.ndarray) -> dict[str, float]:
    from etouch_tools.bench import ADD_PJ, MAC_PJ
    from etouch_tools.snn.network import CNN1D

    out = model.infer(windows)
    n_hid, n_out = model.arrays["fc1.weight"].shape[0], model.arrays["fc2.weight"].shape[0]
    steps = model.steps_per_window
    in_spikes = float(out.input_spikes.sum(axis=(1, 2)).mean())
    hid_spikes = float(out.hidden_spikes.sum(axis=(1, 2)).mean())
    sops = in_spikes * n_hid + hid_spikes * n_out
    updates = steps * (n_hid + n_out)
    cnn_macs = CNN1D().macs(steps)
    return {
        "input spikes / window": in_spikes, "hidden spikes / window": hid_spikes,
        "output spikes / window": float(out.output_spikes.sum(axis=(1, 2)).mean()),
        "synaptic ops (SOPs) / window": sops, "neuron updates / window": float(updates),
        "dense MACs / window (same net, no sparsity)": float(steps * model.arrays["fc1.weight"].size + steps * model.arrays["fc2.weight"].size),
        "CNN-1D MACs / window": float(cnn_macs),
        "SNN 45 nm fp32 estimate (etouch_tools/bench.py), uJ": (sops * ADD_PJ + updates * MAC_PJ) / 1e6,
        "CNN-1D 45 nm fp32 estimate (etouch_tools/bench.py), uJ": cnn_macs * MAC_PJ / 1e6,
        f"SNN SOPs x {LOIHI1_SOP_PJ} pJ (Loihi 1), uJ": sops * LOIHI1_SOP_PJ / 1e6,
    }


def _versions() -> str:
    from importlib.metadata import version

    return ", ".join(f"{p} {version(p)}" for p in ("nir", "nirtorch", "snntorch", "spikingjelly", "norse", "torch"))


def main() -> None:
    import torch

    from etouch_tools.export.nir import footprint
    from etouch_tools.snn import load_model
    from etouch_tools.threads import one_thread
    from nir_consumers import card_test_windows

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--encodings", type=int, default=5)
    ap.add_argument("--limit", type=int, default=None, help="at most this many test sessions")
    ap.add_argument("--subjects", type=int, default=24, help="subject count of the card's synthetic dataset")
    ap.add_argument("--stress-steps", type=int, default=2000, help="time steps of the stress test (16 x 512 neurons)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    one_thread()
    model = load_model(args.model)
    windows, labels = card_test_windows(model, limit=args.limit, subjects=args.subjects)
    card_acc = ((model.card.get("metrics") or {}).get("test") or {}).get("accuracy")
    print(f"{model.model_id}: {len(windows)} test windows of {model.steps_per_window} steps x {args.encodings} codings; "
          f"accuracy (card seed) {(model.infer(windows).output_counts.argmax(1) == labels).mean():.3f}, the card's "
          f"{'-' if card_acc is None else format(card_acc, '.3f')}; {_versions()}")
    with tempfile.TemporaryDirectory() as tmp:
        paths = export_all(model, Path(tmp))
        results = consumers(model, windows, args.encodings, paths)
        print(f"\n{'tool chain':<13} {'file':<13} {'windows':>7} {'hidden spk':>10} {'out spk':>8} {'hid diff':>9} {'out diff':>9} "
              f"{'identical windows':>17} {'same class':>10}")
        for (tool, name), c in results.items():
            if isinstance(c, str):
                print(f"{tool:<13} {name:<13} {c}")
                continue
            print(f"{tool:<13} {name:<13} {c.windows:>7} {c.hidden_spikes:>10} {c.output_spikes:>8} "
                  f"{100 * c.hidden_differ / c.hidden_spikes:>8.3f}% {100 * c.output_differ / c.output_spikes:>8.3f}% "
                  f"{100 * c.windows_identical / c.windows:>16.1f}% {100 * c.decisions_identical / c.windows:>9.1f}%")
        diffs, cells, spikes, on_threshold = stress(model, paths, args.stress_steps)
        print(f"\nstress: {cells} neuron-steps, {spikes} spikes; membranes exactly on the threshold: {on_threshold[0]}, "
              f"exactly one float32 above it: {on_threshold[1]}; differing spikes:")
        print(f"{'tool chain':<13} " + " ".join(f"{name:>13}" for name in paths))
        for tool in dict.fromkeys(t for t, _ in diffs):
            print(f"{tool:<13} " + " ".join(f"{diffs[tool, name]:>13}" for name in paths))
        print(f"\nrockpool (default file): {rockpool(paths['default'])}")
    print(f"\n{'layer':<6} {'fan-in':>6} {'neurons':>7} {'synapses':>8} {'nonzero':>8} {'weight bits (2^-12 grid)':>24} {'max |w|':>8}")
    for r in footprint(model):
        print(f"{r['layer']:<6} {r['fan_in']:>6} {r['neurons']:>7} {r['synapses']:>8} {r['nonzero_synapses']:>8} "
              f"{r['weight_bits']:>24} {r['max_abs_weight']:>8.4f}")
    print(f"\n{'per window (card-seed coding, mean over test windows)':<52} {'value':>12}")
    for k, v in costs(model, windows).items():
        print(f"{k:<52} {v:>12.3f}" if v < 1000 else f"{k:<52} {v:>12.0f}")


if __name__ == "__main__":
    main()
