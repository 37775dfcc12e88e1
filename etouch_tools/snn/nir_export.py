"""Export the SNN as a NIR graph (Neuromorphic Intermediate Representation, `nir` 1.x).

The graph is input -> Affine(fc1) -> LIF -> Affine(fc2) -> LIF -> output, feed-forward. NIR's LIF is
continuous-time,

    tau dv/dt = (v_leak - v) + r I,   spike iff v > v_threshold,   then v = v_reset,

and a consumer integrates it with its own step dt. With forward Euler (snnTorch's and
spikingjelly's importers, and Norse's LIFBox integrator) one step is

    v <- v + (dt / tau) (v_leak - v + r I) = (1 - dt/tau) v + (dt/tau) v_leak + (r dt / tau) I,

so tau = dt / (1 - beta), r = tau / dt, v_leak = 0, v_reset = 0 give this project's
h = beta v + I (see `lif.SEMANTICS`), with the bias inside the Affine's current. tau and r are
float32 in the file; `lif_parameters` picks, among the float32 neighbours of dt / (1 - beta), one
for which a consumer's `1 - dt / tau` (in float32 or in float64 then rounded) is float32(beta)
exactly and `r dt / tau` is 1 in float32 where such an r exists (else closest to 1), so the
consumer's arithmetic is the same float32 operations.

The encoder (rate coding) and the preprocessing are not part of the graph: they stay in the model
card, which the graph's metadata names (model id, weights and card sha256).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import __version__
from etouch_tools.errors import EtouchError, InvalidDataError, ModelError
from etouch_tools.snn import lif
from etouch_tools.snn.model import CARD_FILE, SNNModel

NODE_NAMES = ("input", "fc1", "lif1", "fc2", "lif2", "output")
DISCRETISATION = "forward Euler: v[t] = (1 - dt/tau) v[t-1] + (dt/tau) (v_leak + r I[t]); tau = dt/(1 - beta), r = tau/dt"


@dataclass(frozen=True)
class LIFParameters:
    """One layer's NIR LIF fields (float32 scalars, broadcast per neuron in the graph)."""

    tau_s: np.float32
    r: np.float32
    v_threshold: np.float32
    dt_s: float
    beta_exact: bool = True  # a float32 Euler consumer's 1 - dt/tau is float32(beta) exactly


@dataclass(frozen=True)
class ExportSummary:
    path: Path
    model_id: str
    dt_s: float
    layers: tuple[tuple[int, int], ...]  # (inputs, neurons) per LIF layer
    size_bytes: int
    beta_exact: bool


def _euler_beta_exact(tau: np.float32, dt_s: float, beta32: np.float32) -> bool:
    """Does a consumer's 1 - dt/tau give float32(beta) whether it computes in float32 or float64?"""
    in_32 = np.float32(1.0) - np.float32(dt_s) / tau
    in_64 = np.float32(1.0 - float(dt_s) / float(tau))
    return bool(in_32 == beta32 and in_64 == beta32)


def _gain_error(r: np.float32, tau: np.float32, dt_s: float) -> tuple[bool, float]:
    """Sort key for r: first an input gain r dt / tau of exactly 1 in float32, then closest to 1 in float64."""
    exact_32 = bool(r * np.float32(dt_s) / tau == np.float32(1.0))
    return not exact_32, abs(float(r) * dt_s / float(tau) - 1.0)


def _float32_neighbours(x: float, count: int) -> list[np.float32]:
    """x rounded to float32, then its neighbours outward: the closest candidates first."""
    centre = np.float32(x)
    out, up, down = [centre], centre, centre
    for _ in range(count):
        up, down = np.nextafter(up, np.float32(np.inf)), np.nextafter(down, np.float32(0))
        out += [up, down]
    return out


def lif_parameters(*, beta: float, threshold: float, dt_s: float) -> LIFParameters:
    """The NIR LIF fields for which forward Euler with step dt_s is h = beta v + I, bit for bit."""
    if not 0.0 < beta < 1.0:
        raise ModelError(f"beta {beta} is outside (0, 1): no finite NIR time constant")
    if not dt_s > 0.0 or not np.isfinite(dt_s):
        raise InvalidDataError(f"the step dt must be a positive number of seconds, not {dt_s}")
    beta32 = np.float32(beta)
    candidates = _float32_neighbours(dt_s / (1.0 - float(beta32)), 64)
    tau = next((t for t in candidates if _euler_beta_exact(t, dt_s, beta32)), None)
    exact = tau is not None
    if tau is None:  # a small beta: 1 - dt/tau (near 1) has too coarse a float32 grid to land on it
        tau = candidates[0]
    # snnTorch only checks allclose(r dt / tau, 1); where a float32 r exists that makes the gain exactly 1
    # in float32 (at 1e-4 s and 0.125 s it does), a consumer that scales its input by it sees 1.
    r = min(_float32_neighbours(float(tau) / dt_s, 8), key=lambda c: _gain_error(c, tau, dt_s))
    return LIFParameters(tau_s=tau, r=r, v_threshold=np.float32(threshold), dt_s=float(dt_s), beta_exact=exact)


def _nir() -> Any:
    try:
        import nir
    except ImportError:
        raise EtouchError("NIR export needs the nir package: pip install 'etouch-tools[nir]'") from None
    return nir


def _lif_node(p: LIFParameters, n: int) -> Any:
    nir = _nir()

    def full(v: float) -> np.ndarray:
        return np.full(n, v, np.float32)

    return nir.LIF(tau=full(p.tau_s), r=full(p.r), v_leak=full(0.0), v_threshold=full(p.v_threshold), v_reset=full(0.0))


def card_sha256(model: SNNModel) -> str:
    return hashlib.sha256(model.card_bytes).hexdigest()


def metadata(model: SNNModel, p: LIFParameters) -> dict[str, Any]:
    """Flat (str / number) graph metadata: NIR's HDF5 reader does not read nested groups back."""
    return {
        "producer": f"etouch-tools {__version__} export-model",
        "model_id": model.model_id,
        "weights_sha256": model.weights_sha256,
        "card_file": CARD_FILE,
        "card_sha256": card_sha256(model),
        "dt_s": p.dt_s,
        "beta": float(np.float32(model.beta)),
        "beta_exact_in_float32_euler": int(p.beta_exact),
        "model_step_ns": model.step_ns,
        "steps_per_window": model.steps_per_window,
        "class_names": json.dumps(list(model.class_names)),
        "readout": "class = argmax of the output spike counts over steps_per_window steps (ties: the lower index)",
        "encoder": json.dumps(model.card.get("encoder", {}), sort_keys=True),
        "input_encoding": "binary spikes, one time bin per dt; the input encoder and preprocessing: see the model card",
        "discretisation": DISCRETISATION,
        "lif_semantics": json.dumps(lif.SEMANTICS, sort_keys=True),
    }


def to_nir(model: SNNModel, *, dt_s: float | None = None) -> Any:
    """The model as a `nir.NIRGraph`; dt_s (the consumer's step) defaults to the model's step."""
    nir = _nir()

    dt = model.step_ns / 1e9 if dt_s is None else float(dt_s)
    p = lif_parameters(beta=model.beta, threshold=model.threshold, dt_s=dt)
    a = model.arrays
    n_in, n_hid, n_out = a["fc1.weight"].shape[1], a["fc1.weight"].shape[0], a["fc2.weight"].shape[0]
    nodes = {
        "input": nir.Input(input_type={"input": np.array([n_in])}),
        "fc1": nir.Affine(weight=a["fc1.weight"].copy(), bias=a["fc1.bias"].copy()),
        "lif1": _lif_node(p, n_hid),
        "fc2": nir.Affine(weight=a["fc2.weight"].copy(), bias=a["fc2.bias"].copy()),
        "lif2": _lif_node(p, n_out),
        "output": nir.Output(output_type={"output": np.array([n_out])}),
    }
    edges = list(zip(NODE_NAMES[:-1], NODE_NAMES[1:]))
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=metadata(model, p))


def read_metadata(graph: Any) -> dict[str, Any]:
    """A read graph's metadata with HDF5's byte strings decoded and numpy scalars made Python."""
    out = {}
    for k, v in dict(graph.metadata or {}).items():
        if isinstance(v, bytes):
            v = v.decode("utf8")
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    return out


def export_nir(model: SNNModel, out_path: Path | str, *, dt_s: float | None = None, overwrite: bool = False) -> ExportSummary:
    """Write the model's NIR graph to out_path (temp file, then rename) and check it reads back."""
    nir = _nir()

    out = Path(out_path)
    if out.exists() and not overwrite:
        raise InvalidDataError(f"{out}: exists; pass --overwrite to replace it")
    if out.is_dir():
        raise InvalidDataError(f"{out}: is a directory")
    if not out.parent.is_dir():
        raise InvalidDataError(f"{out.parent}: no such directory")
    graph = to_nir(model, dt_s=dt_s)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        nir.write(tmp, graph)
        _check_written(tmp, graph)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    layers = tuple((int(graph.nodes[fc].weight.shape[1]), int(graph.nodes[fc].weight.shape[0])) for fc in ("fc1", "fc2"))
    return ExportSummary(out, model.model_id, float(graph.metadata["dt_s"]), layers, out.stat().st_size,
                         bool(graph.metadata["beta_exact_in_float32_euler"]))


def _check_written(path: str, graph: Any) -> None:
    """The file must read back with `nir.read` to the same arrays (what a consumer will see)."""
    nir = _nir()

    back = nir.read(path)
    for name in NODE_NAMES[1:-1]:
        want, got = graph.nodes[name].to_dict(), back.nodes[name].to_dict()
        for key, value in want.items():
            if isinstance(value, np.ndarray) and not np.array_equal(value, got.get(key)):
                raise ModelError(f"{path}: node {name}.{key} did not read back unchanged")


def footprint(model: SNNModel) -> list[dict[str, Any]]:
    """Per layer: fan-in, neurons, synapses (weights), nonzero weights, and the signed integer width
    its weights and biases need on the 2^-12 grid they are quantised to (a fixed-point target)."""
    rows = []
    for fc in ("fc1", "fc2"):
        w, b = model.arrays[f"{fc}.weight"], model.arrays[f"{fc}.bias"]
        steps = np.abs(np.concatenate([w.ravel(), b]).astype(np.float64) * 2**lif.QUANT_BITS).astype(np.int64)
        rows.append({"layer": fc, "fan_in": int(w.shape[1]), "neurons": int(w.shape[0]), "synapses": int(w.size),
                     "nonzero_synapses": int(np.count_nonzero(w)), "weight_bits": int(steps.max()).bit_length() + 1,
                     "max_abs_weight": float(np.abs(w).max())})
    return rows
