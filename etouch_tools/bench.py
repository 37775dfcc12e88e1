"""`etouch-tools bench`: the SNN (compiled, numpy and torch paths) beside a CNN-1D on the same windows.

Above `snn/` (the model) in the layers: it draws its sample windows from the simulator (`synth`).
One process, one thread, medians; every figure is measured in the same run as its comparison.
Energy is an estimate from operation counts (Horowitz 2014, 45 nm, 32-bit float), not a measurement.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from etouch_tools.config import option
from etouch_tools.snn import lif_numba
from etouch_tools.snn.features import N_FEATURES
from etouch_tools.threads import one_thread
from etouch_tools.snn.model import SNNModel

MAC_PJ = 4.6  # 32-bit float multiply-accumulate, 45 nm (Horowitz, ISSCC 2014)
ADD_PJ = 0.9  # 32-bit float add, 45 nm


@dataclass(frozen=True)
class BenchConfig:
    """How long and with what the implementations are timed: `run`'s defaults (and `bench`'s options)."""

    calls: int = option(2000, "Timed batch-1 calls of each SNN path and the CNN (the torch SNN gets a quarter).", min=10)
    rounds: int = option(5, "Rounds; the implementations take turns in each.", min=1)
    seed: int = option(0, "Seed of the sample windows and the rate coding.")


def sample_windows(model: SNNModel, *, seed: int = 0) -> np.ndarray:
    """One real 5-s window per class from the simulator, preprocessed by the model: (4, T, 192)."""
    from etouch_tools import wellknown as wk
    from etouch_tools.session.model import SkinLayout
    from etouch_tools.snn.features import windows_from_steps
    from etouch_tools.synth import synthesize_session

    out = []
    for k, name in enumerate(wk.EMOTIONS):
        block, _ = synthesize_session([(name, model.window_s)], seed=seed + k, layout=SkinLayout.canonical())
        prep = model.preprocessor(SkinLayout.canonical())
        feats, _ = prep.features(block)
        last, _ = prep.flush()
        feats = np.concatenate([feats, last]) if len(last) else feats
        out.append(windows_from_steps(feats, model.steps_per_window)[0])
    return np.stack(out).astype(np.float32)


def _timed(fn: Callable[[], Any], *, calls: int, warmup: int = 20) -> np.ndarray:
    for _ in range(warmup):
        fn()
    times = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        times[i] = time.perf_counter_ns() - t0
    return times / 1e6  # ms


def run(model: SNNModel, *, calls: int = BenchConfig.calls, rounds: int = BenchConfig.rounds, batch: int = 256,
        train_windows: int = 840, seed: int = BenchConfig.seed, baselines: dict[str, Callable[[np.ndarray, np.random.Generator], Any]] | None = None) -> dict[str, Any]:
    """The measurements (module docstring). `baselines`: more batch-1 paths, name -> f(window, rng),
    timed in the same rounds as the others (e.g. a previous implementation, for a ratio)."""
    import torch

    from etouch_tools.snn.network import CNN1D, SpikingNet

    torch.set_num_threads(1)
    blas = one_thread()
    windows = sample_windows(model, seed=seed)
    T = model.steps_per_window
    one = windows[:1]
    cnn = CNN1D().eval()
    rng = np.random.default_rng(seed)

    fast = "numba" if lif_numba.available() else "numpy"
    one_t = torch.from_numpy(one)

    def cnn_fn() -> Any:
        with torch.no_grad():
            return torch.softmax(cnn(one_t), dim=1)

    impls: dict[str, Callable[[], Any]] = {
        "snn": lambda: model.infer(one, rng=rng, backend=fast),
        "snn_numpy": lambda: model.infer(one, rng=rng, backend="numpy"),
        "snn_torch": lambda: model.infer(one, rng=rng, backend="torch"),
        "cnn": cnn_fn,
    }
    for name, f in (baselines or {}).items():
        impls[f"baseline_{name}"] = partial(f, one, rng)
    # Latency: the implementations take turns in every round, so load on the shared box hits them alike.
    lat: dict[str, list[np.ndarray]] = {k: [] for k in impls}
    per_round = max(1, calls // rounds)
    for _ in range(rounds):
        for name, fn in impls.items():
            lat[name].append(_timed(fn, calls=per_round if name != "snn_torch" else max(1, per_round // 4)))
    lat_all = {k: np.concatenate(v) for k, v in lat.items()}

    # Throughput at batch 256 (windows per second, median of rounds).
    big = windows[rng.integers(0, len(windows), batch)]
    big_t = torch.from_numpy(big)
    batch_impls: dict[str, Callable[[], Any]] = {
        "snn": lambda: model.infer(big, rng=rng, backend=fast),
        "snn_numpy": lambda: model.infer(big, rng=rng, backend="numpy"),
        "snn_torch": lambda: model.infer(big, rng=rng, backend="torch"),
        "cnn": lambda: _no_grad(cnn, big_t),
    }
    thr: dict[str, list[float]] = {k: [] for k in batch_impls}
    for _ in range(rounds):
        for name, fn in batch_impls.items():
            thr[name].append(batch / (float(np.median(_timed(fn, calls=3, warmup=1))) / 1e3))

    # Training time per epoch of `train_windows` windows at batch 32 (real windows, tiled).
    train_x = windows[rng.integers(0, len(windows), train_windows)]
    train_y = rng.integers(0, 4, train_windows)
    epoch_s: dict[str, list[float]] = {"snn": [], "cnn": []}
    for _ in range(max(1, rounds // 2)):
        epoch_s["snn"].append(_train_epoch_snn(SpikingNet(n_in=model.n_inputs), train_x, train_y, rng, model=model))
        epoch_s["cnn"].append(_train_epoch_cnn(CNN1D(), train_x, train_y))

    # Energy proxy from spike counts on the real windows (mean over the classes' windows).
    out = model.infer(windows, rng=np.random.default_rng(seed))
    in_spikes = out.input_spikes.sum(axis=(1, 2)).mean()
    hid_spikes = out.hidden_spikes.sum(axis=(1, 2)).mean()
    sops = float(in_spikes * 128 + hid_spikes * 4)
    neuron_updates = T * (128 + 4)
    cnn_macs = cnn.macs(T)
    n_in = model.n_inputs
    snn_dense_macs = T * (n_in * 128 + 128 * 4)
    snn_pj = sops * ADD_PJ + neuron_updates * MAC_PJ
    cnn_pj = cnn_macs * MAC_PJ

    def q(name: str, p: float) -> float:
        return float(np.percentile(lat_all[name], p))

    return {
        "threads": {"torch": torch.get_num_threads(), "blas": blas},
        "window": {"steps": T, "step_ms": model.step_ns / 1e6, "window_s": model.window_s, "features": N_FEATURES,
                   "inputs": n_in, "encoder": model.encoder_kind},
        "snn_backend": fast,
        "snn_window_latency_ms_p50": q("snn", 50),
        "snn_window_latency_ms_p99": q("snn", 99),
        "snn_numpy_window_latency_ms_p50": q("snn_numpy", 50),
        "snn_numpy_window_latency_ms_p99": q("snn_numpy", 99),
        "snn_torch_window_latency_ms_p50": q("snn_torch", 50),
        "snn_torch_window_latency_ms_p99": q("snn_torch", 99),
        "cnn_window_latency_ms_p50": q("cnn", 50),
        "cnn_window_latency_ms_p99": q("cnn", 99),
        "latency_calls": {k: int(len(v)) for k, v in lat_all.items()},
        "baselines": {name: {"window_latency_ms_p50": q(f"baseline_{name}", 50), "window_latency_ms_p99": q(f"baseline_{name}", 99)}
                      for name in (baselines or {})},
        "snn_throughput_windows_per_s": float(np.median(thr["snn"])),
        "snn_numpy_throughput_windows_per_s": float(np.median(thr["snn_numpy"])),
        "snn_torch_throughput_windows_per_s": float(np.median(thr["snn_torch"])),
        "cnn_throughput_windows_per_s": float(np.median(thr["cnn"])),
        "throughput_batch": batch,
        "snn_train_epoch_s": float(np.median(epoch_s["snn"])),
        "cnn_train_epoch_s": float(np.median(epoch_s["cnn"])),
        "train_epoch_windows": train_windows,
        "snn_input_spikes_per_window": float(in_spikes),
        "snn_hidden_spikes_per_window": float(hid_spikes),
        "snn_sops_per_window": sops,
        "snn_neuron_updates_per_window": neuron_updates,
        "snn_dense_macs_per_window": snn_dense_macs,
        "cnn_macs_per_window": cnn_macs,
        "cnn_params": sum(p.numel() for p in cnn.parameters()),
        "snn_params": n_in * 128 + 128 + 128 * 4 + 4,
        "snn_energy_uj_per_window_estimate": snn_pj / 1e6,
        "cnn_energy_uj_per_window_estimate": cnn_pj / 1e6,
        "energy_model": f"Horowitz 2014, 45 nm fp32: {MAC_PJ} pJ/MAC, {ADD_PJ} pJ/add; SNN = SOPs x add + "
                        "neuron updates x MAC; CNN = MACs x MAC; compute only (no memory traffic): an estimate",
    }


def _no_grad(net: Any, x: Any) -> Any:
    import torch

    with torch.no_grad():
        return net(x)


def _train_epoch_snn(net: Any, x: np.ndarray, y: np.ndarray, rng: np.random.Generator, *, model: Any, batch: int = 32) -> float:
    """One training epoch of a network with `model`'s input encoding (seconds)."""
    import torch
    import torch.nn.functional as F

    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    t0 = time.perf_counter()
    for s in range(0, len(x), batch):
        spikes = np.ascontiguousarray(model.encode(x[s:s + batch], rng).transpose(1, 0, 2), dtype=np.float32)
        counts, _ = net(torch.from_numpy(spikes))
        loss = F.cross_entropy(counts, torch.from_numpy(y[s:s + batch]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def _train_epoch_cnn(net: Any, x: np.ndarray, y: np.ndarray, batch: int = 32) -> float:
    import torch
    import torch.nn.functional as F

    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    t0 = time.perf_counter()
    for s in range(0, len(x), batch):
        loss = F.cross_entropy(net(torch.from_numpy(x[s:s + batch])), torch.from_numpy(y[s:s + batch]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def table_rows(r: dict[str, Any]) -> list[tuple[str, ...]]:
    """(measure, SNN fast, SNN numpy, SNN torch, CNN-1D, CNN / SNN fast) rows; ratios > 1 favour the SNN."""
    def ratio(a: float, b: float) -> str:
        return f"{a / b:.2f}x" if b else "-"

    def lat(p: int) -> tuple[str, ...]:
        k = f"window_latency_ms_p{p}"
        return (f"window latency p{p}, batch 1, ms", f"{r['snn_' + k]:.3f}", f"{r['snn_numpy_' + k]:.3f}",
                f"{r['snn_torch_' + k]:.3f}", f"{r['cnn_' + k]:.3f}", ratio(r["cnn_" + k], r["snn_" + k]))

    return [
        lat(50),
        lat(99),
        (f"throughput, batch {r['throughput_batch']}, windows/s", f"{r['snn_throughput_windows_per_s']:.0f}",
         f"{r['snn_numpy_throughput_windows_per_s']:.0f}", f"{r['snn_torch_throughput_windows_per_s']:.0f}",
         f"{r['cnn_throughput_windows_per_s']:.0f}", ratio(r["snn_throughput_windows_per_s"], r["cnn_throughput_windows_per_s"])),
        (f"training epoch ({r['train_epoch_windows']} windows, batch 32), s", "", "", f"{r['snn_train_epoch_s']:.2f}",
         f"{r['cnn_train_epoch_s']:.2f}", ratio(r["cnn_train_epoch_s"], r["snn_train_epoch_s"])),
        ("ops per window", f"{r['snn_sops_per_window']:.0f} SOPs", "", f"{r['snn_dense_macs_per_window']} dense MACs",
         f"{r['cnn_macs_per_window']} MACs", ratio(r["cnn_macs_per_window"], r["snn_sops_per_window"])),
        ("compute energy per window (estimate), uJ", f"{r['snn_energy_uj_per_window_estimate']:.3f}", "", "",
         f"{r['cnn_energy_uj_per_window_estimate']:.3f}",
         ratio(r["cnn_energy_uj_per_window_estimate"], r["snn_energy_uj_per_window_estimate"])),
        ("parameters", str(r["snn_params"]), "", "", str(r["cnn_params"]), ratio(r["cnn_params"], r["snn_params"])),
        *((f"window latency p50, batch 1, ms: {name}", f"{b['window_latency_ms_p50']:.3f}", "", "", "",
           ratio(b["window_latency_ms_p50"], r["snn_window_latency_ms_p50"]) + " (it / SNN)")
          for name, b in r.get("baselines", {}).items()),
    ]


TABLE_HEADER = ("measure", "SNN {backend}", "SNN numpy", "SNN torch", "CNN-1D", "SNN advantage")
