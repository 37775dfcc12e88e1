"""SNN (compiled, numpy and torch paths) vs CNN-1D: latency, throughput, training time, energy proxy.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_snn.py [--model DIR] [--global-model DIR] [--calls N] [--json]

Same measurement as `etouch-tools bench`, plus the previous batch-1 path as a baseline timed in
the same rounds: numpy's encoder, a compiled loop that tests every input of every step, numpy's
decision (the path before the sparse one, kept here only for the ratio). This script sets the BLAS
thread count through the environment before numpy loads, prints the table and the issue's
latency targets (SNN batch-1 p50 <= 0.05 ms and below the CNN's, same run).

`--global-model DIR` adds a row for a model trained with `--preset global` (`rate+delta+global`,
600 inputs): its compiled path and its numpy path, batch 1 on its own preprocessing of the same
sessions, timed in the same rounds as the others, with the same targets.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from etouch_tools.snn import load_model  # noqa: E402
from etouch_tools.bench import TABLE_HEADER, run, table_rows  # noqa: E402

TARGET_MS = 0.05


def previous_path(model: Any) -> Any:
    """The batch-1 path before the sparse one: (window, rng) -> (probabilities, counts)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def dense_scan(spikes, w1_t, b1, w2_t, b2, beta, threshold, hidden, out):  # (T, B, n) layout, as it was
        steps, batch, n_in = spikes.shape
        n_hid, n_out = w1_t.shape[1], w2_t.shape[1]
        zero = np.float32(0.0)
        v1, v2 = np.empty(n_hid, np.float32), np.empty(n_out, np.float32)
        c1, c2 = np.empty(n_hid, np.float32), np.empty(n_out, np.float32)
        for b in range(batch):
            v1[:] = zero
            v2[:] = zero
            for t in range(steps):
                c1[:] = b1
                for i in range(n_in):
                    if spikes[t, b, i]:
                        for h in range(n_hid):
                            c1[h] += w1_t[i, h]
                c2[:] = b2
                for h in range(n_hid):
                    x = v1[h] * beta + c1[h]
                    fired = x > threshold
                    hidden[t, b, h] = fired
                    v1[h] = zero if fired else x
                    if fired:
                        for o in range(n_out):
                            c2[o] += w2_t[h, o]
                for o in range(n_out):
                    x = v2[o] * beta + c2[o]
                    fired = x > threshold
                    out[t, b, o] = fired
                    v2[o] = zero if fired else x

    w = model._wt
    beta, threshold = np.float32(model.beta), np.float32(model.threshold)

    def infer(window: np.ndarray, rng: np.random.Generator) -> Any:
        spikes = model.encode(window, rng).transpose(1, 0, 2)
        steps, batch, _ = spikes.shape
        hidden = np.empty((steps, batch, w["fc1.weight"].shape[1]), np.bool_)
        out = np.empty((steps, batch, w["fc2.weight"].shape[1]), np.bool_)
        dense_scan(np.ascontiguousarray(spikes), w["fc1.weight"], w["fc1.bias"], w["fc2.weight"], w["fc2.bias"],
                   beta, threshold, hidden, out)
        counts = out.sum(axis=0, dtype=np.int32)
        probs = model.decision.probabilities(counts)
        return probs, counts, model.decision.unsure(probs)

    return infer


def model_path(model: Any, backend: str) -> Any:
    """Another model's batch-1 path on its own sample window: (window, rng) -> result (the window is ignored)."""
    from etouch_tools.bench import sample_windows

    own = sample_windows(model)[:1]
    return lambda _window, rng: model.infer(own, rng=rng, backend=backend)


GLOBAL_ROWS = {"global model": "snn", "global model numpy": "numpy"}  # baseline name -> backend


def global_rows(r: dict[str, Any]) -> list[tuple[str, ...]]:
    """The global model's rows (taken out of the baselines), in the table's columns."""
    g = {name: r["baselines"].pop(name) for name in GLOBAL_ROWS if name in r["baselines"]}
    if not g:
        return []
    rows = []
    for p in (50, 99):
        k = f"window_latency_ms_p{p}"
        fast, slow, cnn = g["global model"][k], g["global model numpy"][k], r[f"cnn_{k}"]
        rows.append((f"window latency p{p}, batch 1, ms: `global` model ({r['global_inputs']} inputs)", f"{fast:.3f}",
                     f"{slow:.3f}", "", f"{cnn:.3f}", f"{cnn / fast:.2f}x (numpy / compiled {slow / fast:.2f}x)"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    ap.add_argument("--global-model", default=None, help="also time a model trained with --preset global (600 inputs)")
    ap.add_argument("--calls", type=int, default=2000, help="timed batch-1 calls per implementation")
    ap.add_argument("--rounds", type=int, default=5, help="rounds; implementations take turns in each")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = ap.parse_args()
    model = load_model(args.model)
    baselines = {"previous path": previous_path(model)}
    if args.global_model:
        gmodel = load_model(args.global_model)
        baselines.update({name: model_path(gmodel, "numba" if kind == "snn" else kind) for name, kind in GLOBAL_ROWS.items()})
    r = run(model, calls=args.calls, rounds=args.rounds, baselines=baselines)
    r["model_id"] = model.model_id
    p50, cnn = r["snn_window_latency_ms_p50"], r["cnn_window_latency_ms_p50"]
    r["targets"] = {"snn_p50_ms_at_most": TARGET_MS, "met_latency": p50 <= TARGET_MS, "met_below_cnn": p50 < cnn}
    if args.global_model:
        g50 = r["baselines"]["global model"]["window_latency_ms_p50"]
        r.update(global_model_id=gmodel.model_id, global_inputs=gmodel.n_inputs, global_encoder=gmodel.encoder_kind,
                 global_window_latency_ms_p50=g50)
        r["targets"].update(global_met_latency=g50 <= TARGET_MS, global_met_below_cnn=g50 < cnn)
    if args.json:
        print(json.dumps(r, indent=2))
        return
    extra = global_rows(r)
    w = r["window"]
    print(f"{model.model_id}: one {w['window_s']:g}-s window = {w['steps']} steps x {w['step_ms']:g} ms x {w['inputs']} inputs "
          f"({w['encoder']}); threads torch {r['threads']['torch']}, blas {r['threads']['blas']}; medians; "
          "'SNN advantage' > 1 favours the SNN")
    rows = [tuple(c.format(backend=r["snn_backend"]) for c in TABLE_HEADER), *table_rows(r), *extra]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("| " + " | ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(row)) + " |")
        if k == 0:
            print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    print(f"energy: {r['energy_model']}")
    print(f"targets: SNN batch-1 p50 {p50:.4f} ms <= {TARGET_MS} ms: {'met' if p50 <= TARGET_MS else 'NOT met'}; "
          f"below the CNN's {cnn:.4f} ms: {'met' if p50 < cnn else 'NOT met'}")
    if extra:
        g50 = r["global_window_latency_ms_p50"]
        print(f"targets, `global` model {r['global_model_id']} ({r['global_encoder']}): batch-1 p50 {g50:.4f} ms <= {TARGET_MS} ms: "
              f"{'met' if r['targets']['global_met_latency'] else 'NOT met'}; below the CNN's: "
              f"{'met' if r['targets']['global_met_below_cnn'] else 'NOT met'}")


if __name__ == "__main__":
    main()
