"""A trained model: weights (safetensors) + card (model.json); inference in numpy or torch.

Loading runs no code: the weights are plain tensors, the card is JSON, and the sha256 of the
weights file must match the one the card records.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import jsonio
from etouch_tools.classes import check_class_names
from etouch_tools.errors import InvalidDataError, ModelError
from etouch_tools.session.model import SkinLayout
from etouch_tools.snn import lif, lif_numba
from etouch_tools.snn.card import check_card
from etouch_tools.snn.decision import Decision
from etouch_tools.snn.encode import check_encoder, encode, encoder_options, n_inputs
from etouch_tools.snn.features import N_FEATURES, N_PRESSURE, Normalisation, Preprocessor

WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "model.json"
CARD_FORMAT = "etouch-snn/1"
HIDDEN = 128
DECIDED_CACHE = 4096  # distinct output counts remembered per model (batch-1 decisions)


def weight_shapes(n_classes: int = 4, n_in: int = N_FEATURES) -> dict[str, tuple[int, ...]]:
    """Tensor name -> shape for a model telling apart `n_classes` classes (one output neuron each)
    from `n_in` input spikes per step (the encoder's count)."""
    return {"fc1.weight": (HIDDEN, n_in), "fc1.bias": (HIDDEN,), "fc2.weight": (n_classes, HIDDEN), "fc2.bias": (n_classes,)}


WEIGHT_SHAPES = weight_shapes(4)  # the four emotions


def default_model_dir() -> Path:
    return Path(str(resources.files("etouch_tools.snn") / "default_model"))


@dataclass
class InferenceResult:
    probabilities: np.ndarray  # (B, classes) float32: the card's decision applied to the output spike counts
    input_spikes: np.ndarray  # (B, T, n_inputs) bool (192; 480 with delta events; 600 with global channels)
    hidden_spikes: np.ndarray  # (B, T, 128) bool
    output_spikes: np.ndarray  # (B, T, classes) bool
    output_counts: np.ndarray  # (B, classes) int32
    unsure: np.ndarray | None = None  # (B,) bool: top-1 - top-2 probability below the decision's margin


class SNNModel:
    """The 192 features -> input spikes (192, or 480 with delta events) -> 128 LIF -> one LIF per
    class (the card's class names), with its preprocessing parameters."""

    def __init__(self, arrays: dict[str, np.ndarray], card: dict[str, Any], *, card_bytes: bytes = b"",
                 weights_sha256: str = "", path: Path | None = None) -> None:
        check_card(card, where=str(path or "model"))
        try:
            names = check_class_names(card["class_names"], where=f"{path or 'model'}: model card")
        except (KeyError, TypeError):
            raise ModelError(f"{path or 'model'}: model card lacks or mangles 'class_names'") from None
        except InvalidDataError as exc:
            raise ModelError(str(exc)) from None
        encoder: dict[str, Any] = card["encoder"] if isinstance(card.get("encoder"), dict) else {}
        self.encoder_kind = check_encoder(str(encoder.get("kind", "rate")), where=str(path or "model"))
        self.encoder_options = encoder_options(encoder, where=str(path or "model"))  # encode's keywords
        self.delta_threshold = float(self.encoder_options["delta_threshold"])
        self.n_inputs = n_inputs(self.encoder_kind)
        shapes = weight_shapes(len(names), self.n_inputs)
        for name, shape in shapes.items():
            if name not in arrays or tuple(arrays[name].shape) != shape:
                got = None if name not in arrays else tuple(arrays[name].shape)
                raise ModelError(f"{path or 'model'}: weight {name} is {got}, expected {shape}")
            if not np.isfinite(arrays[name]).all():
                raise ModelError(f"{path or 'model'}: weight {name} holds values that are not finite (NaN or infinity)")
            if not lif.is_quantised(arrays[name]):
                raise ModelError(f"{path or 'model'}: weight {name} is not quantised to 2^-{lif.QUANT_BITS}")
        for layer in ("fc1", "fc2"):  # every partial current sum below 2^12: exact in float32 (snn/lif.py), any input count
            reach = np.abs(arrays[f"{layer}.weight"]).astype(np.float64).sum(axis=1) + np.abs(arrays[f"{layer}.bias"])
            if reach.max() >= 2.0**(24 - lif.QUANT_BITS):
                raise ModelError(f"{path or 'model'}: {layer}'s weights sum to {reach.max():.0f} over a neuron's inputs; "
                                 f"currents must stay under {2**(24 - lif.QUANT_BITS)} to be exact in float32")
        self.arrays = {k: np.ascontiguousarray(arrays[k], np.float32) for k in shapes}
        self.card = card
        self.card_bytes = card_bytes or json.dumps(card, indent=2, sort_keys=True).encode()
        self.weights_sha256 = weights_sha256
        self.path = path
        try:
            self.model_id = str(card["model_id"])
            self.class_names = names
            self.step_ns = int(card["step_ns"])
            self.sub_steps = int(card["sub_steps"])
            self.steps_per_window = int(card["steps_per_window"])
            self.encoder_seed = int(card["encoder"]["seed"])
            arch = card["architecture"]
            self.beta, self.threshold = float(arch["beta"]), float(arch["threshold"])
            self.normalisation = Normalisation.from_json(card["normalisation"])
            self.decision = Decision.from_card(card, where=str(path or "model"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{path or 'model'}: model card lacks or mangles {exc}") from None
        self.window_s = self.step_ns * self.steps_per_window / 1e9
        # Transposed once: (n_in, n_out) for the row-major GEMMs of both paths.
        self._wt = {k: np.ascontiguousarray(v.T) if v.ndim == 2 else v for k, v in self.arrays.items()}
        self._units = {k: lif_numba.units(self._wt[k]) for k in ("fc1.weight", "fc1.bias")}  # the compiled path's first layer
        self._decided: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}  # counts -> (probabilities, unsure), see _decide
        self._decided_by: Decision | None = None

    def with_decision(self, decision: Decision, *, fit: dict[str, Any] | None = None) -> SNNModel:
        """The same network with another decision (snn/decision.py) in its card; `fit` says how it
        was fitted (kept in the card as decision.fit). Save it with save_model."""
        rule = json.dumps(decision.to_json(), sort_keys=True).encode()
        # another decision gives other probabilities from the same weights: another id (weights, then rule)
        base_id = str(self.card.get("model_id") or "etouch-snn").split("+")[0]
        model_id = base_id if decision.is_identity else f"{base_id}+d{hashlib.sha256(rule).hexdigest()[:6]}"
        card = dict(self.card, model_id=model_id, decision={**decision.to_json(), **({"fit": fit} if fit else {})})
        return SNNModel(self.arrays, card, weights_sha256=self.weights_sha256)

    def preprocessor(self, layout: SkinLayout) -> Preprocessor:
        """A fresh streaming preprocessor for one recording on `layout` (LayoutMismatchError if unmappable)."""
        return Preprocessor(layout, self.step_ns, self.sub_steps, self.normalisation,
                            model_modalities=self.modalities, absence_trained=self.absence_trained)

    @property
    def modalities(self) -> tuple[bool, bool]:
        """(temperature, electrostatic): whether the model was trained with them (older cards: both)."""
        m = self.card.get("modalities") or {}
        return bool(m.get("temperature", True)), bool(m.get("electrostatic", True))

    @property
    def absence_trained(self) -> bool:
        """Whether training showed the model skins without temperature / electrostatic channels."""
        m = self.card.get("modalities") or {}
        if "absence_trained" in m:
            return bool(m["absence_trained"])
        cfg = (self.card.get("training") or {}).get("config") or {}
        return float(self.card.get("modality_dropout", 0) or 0) > 0 or float(cfg.get("pressure_only_prob", 0) or 0) > 0

    def encode(self, windows: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """(B, T, 192) features -> (B, T, n_inputs) bool input spikes (the card's encoder)."""
        rng = rng if rng is not None else np.random.default_rng(self.encoder_seed)
        return encode(self._check(windows), rng, kind=self.encoder_kind, **self.encoder_options)

    def infer(self, windows: np.ndarray, rng: np.random.Generator | None = None, *, backend: str = "auto") -> InferenceResult:
        """(B, steps_per_window, 192) features in [0, 1] -> spikes and class probabilities.

        rng drives the rate coding (default: a generator seeded with the card's encoder seed).
        backend: "numpy", "torch", "numba" (compiled encoder and sparse network, `lif_numba`) or
        "auto" (numba when installed, else numpy); all give the same spikes and probabilities bit
        for bit (tests/snn/test_snn_sparse_inference.py)."""
        windows = self._check(windows)
        rng = rng if rng is not None else np.random.default_rng(self.encoder_seed)
        backend = self._backend(backend)
        done = None
        if backend == "numba":
            w, u = self._wt, self._units
            done = lif_numba.encode_network(windows, rng, kind=self.encoder_kind, n_delta=N_PRESSURE,
                                            delta_threshold=self.delta_threshold, w1_units=u["fc1.weight"], b1_units=u["fc1.bias"],
                                            w2_t=w["fc2.weight"], b2=w["fc2.bias"], beta=self.beta, threshold=self.threshold)
        if done is not None:
            spikes, hidden, out, counts = done
        else:  # numpy or torch; or an encoder the compiled path lacks: numpy encodes, the chosen network runs
            spikes = self.encode(windows, rng)
            hidden, out = self.run_spikes(spikes, backend=backend)
            counts = out.sum(axis=1, dtype=np.int32)
        probs, unsure = self._decide(counts)
        return InferenceResult(probs, spikes, hidden, out, counts, unsure)

    def _decide(self, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, classes) counts -> the decision's (probabilities, unsure). One window's answer is
        looked up by its counts (a window has few distinct ones): the decision's numpy calls were a
        tenth of the batch-1 latency."""
        if len(counts) != 1:
            probs = self.decision.probabilities(counts)
            return probs, self.decision.unsure(probs)
        if self._decided_by is not self.decision:
            self._decided, self._decided_by = {}, self.decision
        key = counts.tobytes()
        hit = self._decided.get(key)
        if hit is None:
            probs = self.decision.probabilities(counts)
            hit = (probs, self.decision.unsure(probs))
            if len(self._decided) >= DECIDED_CACHE:
                self._decided.clear()
            self._decided[key] = hit
        return hit[0].copy(), hit[1].copy()

    def _backend(self, backend: str) -> str:
        if backend == "auto":
            return "numba" if lif_numba.available() else "numpy"
        if backend not in ("numpy", "numba", "torch"):
            raise ModelError(f"unknown inference backend {backend!r} (auto, numba, numpy or torch)")
        return backend

    def run_spikes(self, spikes: np.ndarray, *, backend: str = "auto") -> tuple[np.ndarray, np.ndarray]:
        """(B, T, n_inputs) bool input spikes -> (hidden (B, T, 128), output (B, T, classes)) bool spikes."""
        backend = self._backend(backend)
        if backend == "numba":
            w, u = self._wt, self._units
            hidden, out, _ = lif_numba.network(spikes, u["fc1.weight"], u["fc1.bias"], w["fc2.weight"], w["fc2.bias"],
                                               beta=self.beta, threshold=self.threshold)
            return hidden, out
        if backend == "numpy":
            return self._run_numpy(spikes)
        return self._run_torch(spikes)

    def _check(self, windows: np.ndarray) -> np.ndarray:
        windows = np.asarray(windows, dtype=np.float32)
        if windows.ndim != 3 or windows.shape[2] != N_FEATURES:
            raise ModelError(f"windows must be (batch, steps, {N_FEATURES}); got {windows.shape}")
        return windows

    def _run_numpy(self, spikes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = self._wt
        x = spikes.transpose(1, 0, 2)  # (T, B, n_inputs): the scan runs over the leading axis
        hidden, out = lif.network_numpy(x, w["fc1.weight"], w["fc1.bias"], w["fc2.weight"], w["fc2.bias"],
                                        beta=self.beta, threshold=self.threshold)
        return hidden.transpose(1, 0, 2), out.transpose(1, 0, 2)

    def _run_torch(self, spikes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import torch

        t = {k: torch.from_numpy(v) for k, v in self._wt.items()}
        with torch.no_grad():
            x = torch.from_numpy(np.ascontiguousarray(spikes.transpose(1, 0, 2))).to(torch.float32)
            cur1 = x @ t["fc1.weight"] + t["fc1.bias"]
            hidden = lif.lif_scan_torch(cur1, beta=self.beta, threshold=self.threshold)
            cur2 = hidden.to(torch.float32) @ t["fc2.weight"] + t["fc2.bias"]
            out = lif.lif_scan_torch(cur2, beta=self.beta, threshold=self.threshold)
        return hidden.numpy().transpose(1, 0, 2), out.numpy().transpose(1, 0, 2)


def softmax(counts: np.ndarray) -> np.ndarray:
    """Uncalibrated probabilities: the identity decision (what a card without `decision` gets)."""
    return Decision().probabilities(counts)


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_model(model_dir: str | Path | None = None) -> SNNModel:
    """Load a model directory (model.safetensors + model.json); None -> the shipped default."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    path = default_model_dir() if model_dir is None else Path(model_dir)
    card_path, weights_path = path / CARD_FILE, path / WEIGHTS_FILE
    for p in (card_path, weights_path):
        if not p.is_file():
            raise ModelError(f"{path}: not a model directory (no {p.name})")
    card = jsonio.load_file(card_path, what="model card", error=ModelError)
    card_bytes = card_path.read_bytes()
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise ModelError(f"{card_path}: not an etouch SNN model card (format {CARD_FORMAT!r} expected)")
    digest = sha256_file(weights_path)
    if card.get("weights_sha256") != digest:
        raise ModelError(f"{weights_path}: sha256 {digest[:12]}... does not match the card's {str(card.get('weights_sha256'))[:12]}...")
    try:
        arrays = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelError(f"{weights_path}: unreadable weights ({exc})") from None
    return SNNModel(arrays, card, card_bytes=card_bytes, weights_sha256=digest, path=path)


def save_model(model_dir: str | Path, arrays: dict[str, np.ndarray], card: dict[str, Any]) -> SNNModel:
    """Write model.safetensors and model.json (card completed with the weights' sha256 and id)."""
    from safetensors.numpy import save_file

    from etouch_tools.session.atomic import atomic_path, write_text

    path = Path(model_dir)
    path.mkdir(parents=True, exist_ok=True)
    # each file whole or not at all (session/atomic); replacing a model is the caller's decision (train --overwrite)
    with atomic_path(path / WEIGHTS_FILE, overwrite=True) as tmp:
        save_file({k: np.ascontiguousarray(arrays[k], np.float32) for k in weight_shapes()}, str(tmp),
                  metadata={"format": CARD_FORMAT})
        tmp.chmod(0o644)  # safetensors writes 0600; a model is meant to be shared
        digest = sha256_file(tmp)
    card = dict(card, format=CARD_FORMAT, weights_sha256=digest, model_id=card.get("model_id") or f"etouch-snn-{digest[:12]}")
    write_text(path / CARD_FILE, json.dumps(card, indent=2, sort_keys=True) + "\n", overwrite=True)
    return load_model(path)
