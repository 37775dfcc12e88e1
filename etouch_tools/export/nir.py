"""Export the SNN as a NIR graph (Neuromorphic Intermediate Representation, `nir` 1.x).

The graph is input -> Affine(fc1) -> LIF -> Affine(fc2) -> LIF -> output, feed-forward. NIR's LIF is
continuous-time,

    tau dv/dt = (v_leak - v) + r I,   spike iff v > v_threshold,   then v = v_reset,

and a consumer integrates it with its own step dt. With forward Euler (the importers of snnTorch,
SpikingJelly and Norse) one step is

    v <- v + (dt / tau) (v_leak - v + r I) = (1 - dt/tau) v + (dt/tau) v_leak + (r dt / tau) I,

so tau = dt / (1 - beta), v_leak = 0, v_reset = 0 give this project's decay (`lif.SEMANTICS`:
h = beta v + I, the bias inside the Affine's current). The input gain r dt / tau can be put in
two places, and the tool chains disagree on which they honour:

* unit gain, r = tau / dt: the membrane is this project's, the threshold is theta. snnTorch and
  SpikingJelly read it; Norse ignores r (a warning) and so sees a gain of dt / tau.
* r = 1: the membrane is this project's times dt / tau, and so is the threshold. Every Euler
  consumer reads it alike, Norse included (its own convention).

SpikingJelly fires on v >= threshold, the others (and NIR, and this project) on v > threshold:
writing the next float32 above the threshold makes `>=` fire exactly where `>` fires on theta.
The `Target`s below pick one combination per tool chain; `generic`, the default, is the file all
three run (r = 1, the threshold one float32 above, dt = 1e-4 s: snnTorch's fixed step and
SpikingJelly's default).

tau and r are float32 in the file; `lif_parameters` picks, among the float32 neighbours of
dt / (1 - beta), one for which a consumer's `1 - dt / tau` (in float32 or in float64 then rounded)
is float32(beta) exactly, so the consumer's decay is the same float32 multiplier.

The encoder and the preprocessing are not part of the graph: they stay in the model card, which
the graph's metadata names (model id, weights and card sha256).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import __version__
from etouch_tools.config import option
from etouch_tools.errors import EtouchError, InvalidDataError, ModelError
from etouch_tools.session.atomic import atomic_path
from etouch_tools.snn import lif
from etouch_tools.snn.model import CARD_FILE, SNNModel

NODE_NAMES = ("input", "fc1", "lif1", "fc2", "lif2", "output")
DISCRETISATION = "forward Euler: v[t] = (1 - dt/tau) v[t-1] + (dt/tau) (v_leak + r I[t]); tau = dt/(1 - beta)"


@dataclass(frozen=True)
class Target:
    """How one tool chain's NIR importer reads a LIF: the file written for it (`--for NAME`)."""

    name: str
    dt_s: float  # the step its importer simulates with, unless told otherwise
    unit_gain: bool  # r = tau/dt (gain 1, threshold theta); False: r = 1 (membrane and threshold x dt/tau)
    threshold_above: bool  # the next float32 above theta: a `v >= threshold` consumer then fires as `v > theta`
    load: str  # how its importer is called on the file (docs, metadata)


TARGETS: dict[str, Target] = {t.name: t for t in (
    Target("generic", 1e-4, unit_gain=False, threshold_above=True,
           load="snntorch.import_nir.import_from_nir(g); spikingjelly...nir_exchange.import_from_nir(g, dt=1e-4); "
                "norse.torch.from_nir(g, dt=1e-4)"),
    Target("snntorch", 1e-4, unit_gain=True, threshold_above=False,
           load="snntorch.import_nir.import_from_nir(g) (its step is fixed at 1e-4 s)"),
    Target("spikingjelly", 1e-4, unit_gain=True, threshold_above=True,
           load="spikingjelly.activation_based.nir_exchange.import_from_nir(g, dt=1e-4)"),
    Target("norse", 1e-3, unit_gain=False, threshold_above=True,
           load="norse.torch.from_nir(g) (its default dt, 1e-3 s)"),
)}
DEFAULT_TARGET = "generic"


@dataclass(frozen=True)
class NirExportConfig:
    """Which tool chain a NIR file is for: `export_nir`'s defaults (and `export-model`'s options)."""

    target: str = option(DEFAULT_TARGET, "The tool chain the file is for: generic (snnTorch, SpikingJelly and Norse all run it), "
                                         "snntorch, spikingjelly or norse (each one's own convention).")
    dt_s: float | None = option(None, "Step the consumer simulates with, in seconds; sets tau = dt/(1 - beta). Default: the "
                                      "--for tool chain's (1e-4; norse: 1e-3).")


@dataclass(frozen=True)
class LIFParameters:
    """One layer's NIR LIF fields (float32 scalars, broadcast per neuron in the graph)."""

    tau_s: np.float32
    r: np.float32
    v_threshold: np.float32
    dt_s: float
    membrane_scale: np.float32  # the file's membrane / this project's (1, or dt/tau when r = 1)
    beta_exact: bool = True  # a float32 Euler consumer's 1 - dt/tau is float32(beta) exactly


@dataclass(frozen=True)
class ExportSummary:
    path: Path
    model_id: str
    target: str
    dt_s: float
    layers: tuple[tuple[int, int], ...]  # (inputs, neurons) per LIF layer
    size_bytes: int
    beta_exact: bool


def _euler_beta_exact(tau: np.float32, dt_s: float, beta32: np.float32) -> bool:
    """Does a consumer's 1 - dt/tau give float32(beta) whether it computes in float32 or float64?"""
    in_32 = np.float32(1.0) - np.float32(dt_s) / tau
    in_64 = np.float32(1.0 - float(dt_s) / float(tau))
    return bool(in_32 == beta32 and in_64 == beta32)


def euler_gain(tau: np.float32, dt_s: float) -> np.float32:
    """dt / tau as a float32 consumer multiplies by it: dt * (1 / tau) in float32 (Norse's
    `dt * tau_mem_inv`; torch casts the Python dt to float32 first)."""
    return np.float32(np.float32(dt_s) * (np.float32(1.0) / tau))


def _gain_forms_agree(tau: np.float32, dt_s: float) -> bool:
    """dt * (1/tau) and dt / tau round to the same float32: consumers scale the membrane alike."""
    return bool(euler_gain(tau, dt_s) == np.float32(dt_s) / tau)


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


def lif_parameters(*, beta: float, threshold: float, dt_s: float, unit_gain: bool = True,
                   threshold_above: bool = False) -> LIFParameters:
    """The NIR LIF fields for which forward Euler with step dt_s decays by float32(beta) exactly,
    with the input gain in r (`unit_gain`) or in the membrane's scale (r = 1)."""
    if not 0.0 < beta < 1.0:
        raise ModelError(f"beta {beta} is outside (0, 1): no finite NIR time constant")
    if not dt_s > 0.0 or not np.isfinite(dt_s):
        raise InvalidDataError(f"the step dt must be a positive number of seconds, not {dt_s}")
    beta32 = np.float32(beta)
    candidates = _float32_neighbours(dt_s / (1.0 - float(beta32)), 64)
    exact = [t for t in candidates if _euler_beta_exact(t, dt_s, beta32)]
    if not unit_gain:  # prefer a tau whose gain every consumer rounds alike: the threshold scales with it
        exact = [t for t in exact if _gain_forms_agree(t, dt_s)] or exact
    # a small beta: 1 - dt/tau (near 1) may have too coarse a float32 grid to land on it
    tau = exact[0] if exact else candidates[0]
    theta = np.float32(threshold)
    if threshold_above:
        theta = np.nextafter(theta, np.float32(np.inf))
    if unit_gain:
        # snnTorch only checks allclose(r dt / tau, 1); where a float32 r exists that makes the gain
        # exactly 1 in float32 (at 1e-4 s and 0.125 s it does), a consumer scaling its input by it sees 1.
        r = min(_float32_neighbours(float(tau) / dt_s, 8), key=lambda c: _gain_error(c, tau, dt_s))
        scale = np.float32(1.0)
    else:
        r, scale = np.float32(1.0), euler_gain(tau, dt_s)
        theta = np.float32(scale * theta)
    return LIFParameters(tau_s=tau, r=r, v_threshold=theta, dt_s=float(dt_s), membrane_scale=scale, beta_exact=bool(exact))


def _nir() -> Any:
    try:
        import nir
    except ImportError:
        raise EtouchError("NIR export needs the nir package: pip install 'etouch-tools[nir]'") from None
    return nir


def _lif_node(p: LIFParameters, n: int) -> Any:
    nir = _nir()

    def full(v: float | np.floating) -> np.ndarray:
        return np.full(n, v, np.float32)

    return nir.LIF(tau=full(p.tau_s), r=full(p.r), v_leak=full(0.0), v_threshold=full(p.v_threshold), v_reset=full(0.0))


def card_sha256(model: SNNModel) -> str:
    return hashlib.sha256(model.card_bytes).hexdigest()


def metadata(model: SNNModel, p: LIFParameters, target: Target) -> dict[str, Any]:
    """Flat (str / number) graph metadata: NIR's HDF5 reader does not read nested groups back."""
    return {
        "producer": f"etouch-tools {__version__} export-model",
        "model_id": model.model_id,
        "weights_sha256": model.weights_sha256,
        "card_file": CARD_FILE,
        "card_sha256": card_sha256(model),
        "target": target.name,
        "load": target.load,
        "dt_s": p.dt_s,
        "beta": float(np.float32(model.beta)),
        "threshold": float(np.float32(model.threshold)),
        "beta_exact_in_float32_euler": int(p.beta_exact),
        "membrane_scale": float(p.membrane_scale),
        "model_step_ns": model.step_ns,
        "steps_per_window": model.steps_per_window,
        "class_names": json.dumps(list(model.class_names)),
        "readout": "class = argmax of the output spike counts over steps_per_window steps (ties: the lower index)",
        "encoder": json.dumps(model.card.get("encoder", {}), sort_keys=True),
        "input_encoding": "binary spikes, one time bin per dt; the input encoder and preprocessing: see the model card",
        "discretisation": DISCRETISATION,
        "lif_semantics": json.dumps(lif.SEMANTICS, sort_keys=True),
        # a calibrated model's class is argmax(counts / T + shift), not of the counts: say so (identity: no key)
        **({} if model.decision.is_identity else {
            "readout": "probabilities = softmax(counts / temperature + log_prior_shift) (the card's decision); "
                       "class = their argmax; unsure when top-1 - top-2 < unsure_margin",
            "decision": json.dumps(model.decision.to_json(), sort_keys=True)}),
    }


def target_named(name: str) -> Target:
    try:
        return TARGETS[name]
    except KeyError:
        raise InvalidDataError(f"--for {name!r}: expected one of {', '.join(TARGETS)}") from None


def to_nir(model: SNNModel, *, target: str = DEFAULT_TARGET, dt_s: float | None = None) -> Any:
    """The model as a `nir.NIRGraph` for `target`; dt_s (the consumer's step) defaults to the target's."""
    nir = _nir()

    t = target_named(target)
    p = lif_parameters(beta=model.beta, threshold=model.threshold, dt_s=t.dt_s if dt_s is None else float(dt_s),
                       unit_gain=t.unit_gain, threshold_above=t.threshold_above)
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
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=metadata(model, p, t))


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


def export_nir(model: SNNModel, out_path: Path | str, *, target: str = NirExportConfig.target,
               dt_s: float | None = NirExportConfig.dt_s,
               overwrite: bool = False) -> ExportSummary:
    """Write the model's NIR graph to out_path (temp file, then rename) and check it reads back."""
    nir = _nir()

    graph = to_nir(model, target=target, dt_s=dt_s)
    with atomic_path(out_path, overwrite=overwrite) as tmp:
        nir.write(str(tmp), graph)
        _check_written(tmp, graph)
        tmp.chmod(0o644)
    out = Path(out_path)
    layers = tuple((int(graph.nodes[fc].weight.shape[1]), int(graph.nodes[fc].weight.shape[0])) for fc in ("fc1", "fc2"))
    return ExportSummary(out, model.model_id, target, float(graph.metadata["dt_s"]), layers, out.stat().st_size,
                         bool(graph.metadata["beta_exact_in_float32_euler"]))


def _check_written(path: Path, graph: Any) -> None:
    """The file must read back with `nir.read` to the same arrays (what a consumer will see)."""
    nir = _nir()

    back = nir.read(str(path))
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
