"""Test oracle: an exported NIR file run by other tool chains, each through its own NIR importer,
compared spike for spike with this project's inference on the same input spikes.

    runner = load("snntorch", "model.nir")          # or "spikingjelly", "norse"
    c = compare(model, runner, input_spikes)        # a Comparison: differing spikes, same classes

The importers, as their users call them (docs/neuromorphic.md):

* snnTorch 1.0: `snntorch.import_nir.import_from_nir(graph)`, a step of 1e-4 s fixed inside it;
  Leaky modules keep their state (init_hidden), so each batch starts from fresh modules' state.
* SpikingJelly 2.0: `spikingjelly.activation_based.nir_exchange.import_from_nir(graph, dt=...)`;
  the returned module takes and returns its state explicitly.
* Norse 1.1: `norse.torch.from_nir(graph, dt=...)` (default dt 1e-3 s); explicit state too.

`dt_s=None` passes the file's own step (its `dt_s` metadata) to the importers that take one;
`importer_default=True` calls them without it, to check a file made for their default.
Needs the `[dev]` extra. Also used by `benchmarks/nir_roundtrip.py`.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Callable, Iterable
from dataclasses import astuple, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.session.model import SkinLayout
from etouch_tools.snn.features import windows_from_steps
from etouch_tools.snn.model import SNNModel

TOOL_CHAINS = ("snntorch", "spikingjelly", "norse")
Runner = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # (B, T, n_in) bool -> hidden, output bool


@dataclass(frozen=True)
class Comparison:
    windows: int
    steps: int
    hidden_spikes: int  # this project's counts
    output_spikes: int
    hidden_differ: int  # (window, step, neuron) entries where the two disagree
    output_differ: int
    windows_identical: int  # windows whose hidden and output rasters are identical
    counts_identical: int  # windows whose output spike counts per class are identical
    decisions_identical: int  # windows with the same argmax class

    @property
    def identical(self) -> bool:
        return self.hidden_differ == 0 and self.output_differ == 0


def combined(parts: list[Comparison]) -> Comparison:
    """The sum of comparisons over batches (or encodings) of windows of one length."""
    counts = np.sum([astuple(p) for p in parts], axis=0)
    return replace(Comparison(*(int(c) for c in counts)), steps=parts[0].steps)


def file_dt_s(graph: Any) -> float:
    from etouch_tools.export.nir import read_metadata

    return float(read_metadata(graph)["dt_s"])


def load(tool: str, path: Path | str, *, importer_default: bool = False) -> Runner:
    """The NIR file through `tool`'s own importer, as a function of input spikes."""
    import nir

    graph = nir.read(str(path))
    dt = {} if importer_default else {"dt": file_dt_s(graph)}
    if tool == "snntorch":
        from snntorch.import_nir import import_from_nir

        with contextlib.redirect_stdout(io.StringIO()):  # it prints progress (and a gain warning)
            net = import_from_nir(graph)
        return lambda x: _run_snntorch(net, x)
    if tool == "spikingjelly":
        from spikingjelly.activation_based.nir_exchange import import_from_nir

        net = import_from_nir(graph, **dt)
        return lambda x: _run_stateful(net, x)
    if tool == "norse":
        import norse.torch

        root = logging.getLogger()
        level, _ = root.level, root.setLevel(logging.ERROR)  # its importer warns per LIF when r != 1
        try:
            with warnings.catch_warnings():  # nirtorch.load's deprecation, not ours to fix
                warnings.simplefilter("ignore", DeprecationWarning)
                net = norse.torch.from_nir(graph, **dt)
        finally:
            root.setLevel(level)
        return lambda x: _run_stateful(net, x)
    raise ValueError(f"unknown tool chain {tool!r}")


def snntorch_leaky(path: Path | str) -> list[Any]:
    """The Leaky modules snnTorch's importer builds from the file."""
    import nir
    import snntorch as snn
    from snntorch.import_nir import import_from_nir

    with contextlib.redirect_stdout(io.StringIO()):
        net = import_from_nir(nir.read(str(path)))
    return [m for m in net.modules() if isinstance(m, snn.Leaky)]


def _steps(spikes_btn: np.ndarray) -> Any:
    import torch

    return torch.from_numpy(np.ascontiguousarray(spikes_btn, dtype=np.float32))


def _hidden_hook(net: Any, recorded: list[Any]) -> Any:
    def keep(_module: Any, _inputs: Any, out: Any) -> None:
        recorded.append(out[0] if isinstance(out, tuple) else out)

    return net.lif1.register_forward_hook(keep)


def _run_snntorch(net: Any, spikes_btn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import snntorch as snn
    import torch

    for leaky in (m for m in net.modules() if isinstance(m, snn.Leaky)):
        leaky.mem = torch.zeros(0)  # init_hidden keeps state in the module: a fresh start per batch
    recorded: list[Any] = []
    hook = _hidden_hook(net, recorded)
    x, outs = _steps(spikes_btn), []
    try:
        with torch.no_grad():
            for t in range(x.shape[1]):
                out, _state = net(x[:, t])
                outs.append(out)
    finally:
        hook.remove()
    return torch.stack(recorded, 1).numpy() != 0, torch.stack(outs, 1).numpy() != 0


def _run_stateful(net: Any, spikes_btn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SpikingJelly and Norse: the state goes in and comes out of every step (None: the start)."""
    import torch

    recorded: list[Any] = []
    hook = _hidden_hook(net, recorded)
    x, outs, state = _steps(spikes_btn), [], None
    try:
        with torch.no_grad():
            for t in range(x.shape[1]):
                out, state = net(x[:, t], state)
                outs.append(out)
    finally:
        hook.remove()
    return torch.stack(recorded, 1).numpy() != 0, torch.stack(outs, 1).numpy() != 0


def compare(model: SNNModel, runner: Runner, spikes_btn: np.ndarray, *, backend: str = "auto",
            batch: int = 256) -> Comparison:
    """The project's `run_spikes` (the path `model.infer` takes) against `runner` on the same input spikes."""
    parts = []
    for s in range(0, len(spikes_btn), batch):
        x = spikes_btn[s:s + batch]
        h_ref, o_ref = model.run_spikes(x, backend=backend)
        parts.append(compare_rasters(h_ref, o_ref, *runner(x)))
    return combined(parts)


def compare_rasters(h_ref: np.ndarray, o_ref: np.ndarray, h: np.ndarray, o: np.ndarray) -> Comparison:
    same = (h == h_ref).all(axis=(1, 2)) & (o == o_ref).all(axis=(1, 2))
    c_ref, c = o_ref.sum(1), o.sum(1)
    return Comparison(len(h_ref), int(h_ref.shape[1]), int(h_ref.sum()), int(o_ref.sum()), int((h != h_ref).sum()),
                      int((o != o_ref).sum()), int(same.sum()), int((c == c_ref).all(1).sum()),
                      int((c.argmax(1) == c_ref.argmax(1)).sum()))


@dataclass(frozen=True)
class Classified:
    """What `classify` wrote into a file, window by window."""

    input_spikes: np.ndarray  # (W, T, n_in) bool
    hidden_spikes: np.ndarray  # (W, T, hidden) bool
    class_ids: np.ndarray  # (W,) the estimate of each window
    probabilities: np.ndarray  # (W, classes) float32


def read_classified(path: Path | str) -> Classified:
    from etouch_tools import wellknown as wk
    from etouch_tools.session.codec import unpack_spikes
    from etouch_tools.session.reader import SessionReader

    def rasters(reader: Any, topic: str) -> np.ndarray:
        return np.stack([unpack_spikes(m.spikes_packed, step_count=m.step_count, neuron_count=m.neuron_count)
                         for _, m in reader.decoded(topic)]).astype(bool)

    with SessionReader(path) as reader:
        estimates = [m for _, m in reader.decoded(wk.TOPIC_CLASS)]
        return Classified(rasters(reader, wk.TOPIC_INPUT_SPIKES), rasters(reader, wk.TOPIC_HIDDEN_SPIKES),
                          np.array([e.class_id for e in estimates]),
                          np.stack([np.asarray(e.probabilities, np.float32) for e in estimates]))


def session_windows(model: SNNModel, paths: Iterable[Path | str], *, hop_steps: int | None = None) -> np.ndarray:
    """(W, steps_per_window, 192) preprocessed windows of session files, as `classify` cuts them."""
    from etouch_tools.session.reader import SessionReader

    out = []
    for path in paths:
        with SessionReader(path) as reader:
            layout, block = reader.layout(), reader.read_frames()
        out.append(_windows(model, layout, block, hop_steps))
    return np.concatenate(out)


def card_test_windows(model: SNNModel, *, limit: int | None = None, subjects: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """The model's own test windows: its card's synthetic dataset, test split, regenerated in memory.

    The card does not record the dataset's subject count: `subjects` is `synth dataset`'s default.
    Returns (windows, class ids). Raises ModelError when the card names no synthetic dataset, or
    when the regenerated split's size differs from the card's (another subject count, say)."""
    from etouch_tools import wellknown as wk
    from etouch_tools.errors import ModelError
    from etouch_tools.synth import synthesize_session
    from etouch_tools.synth.dataset import plan_dataset

    info = (model.card.get("data") or {}).get("dataset") or {}
    if info.get("generator") != "etouch-synth":
        raise ModelError(f"{model.path}: the card names no synthetic dataset to regenerate the test split from")
    items = [it for it in plan_dataset(seed=int(info["seed"]), per_class=int(info["per_class"]), subjects=subjects)
             if it.split == "test"]
    expected = ((model.card.get("data") or {}).get("split_counts") or {}).get("test")
    if expected is not None and expected != len(items):
        raise ModelError(f"{model.path}: regenerated {len(items)} test sessions, the card says {expected}")
    items = items[:limit]
    layout = SkinLayout.canonical()
    xs, ys = [], []
    for it in items:
        block, _ = synthesize_session([(it.label, float(info["duration_s"]))], seed=it.seed, layout=layout, subject=it.subject)
        w = _windows(model, layout, block, None)
        xs.append(w)
        ys += [wk.EMOTIONS.index(it.label)] * len(w)
    return np.concatenate(xs), np.array(ys)


def _windows(model: SNNModel, layout: SkinLayout, block: Any, hop_steps: int | None) -> np.ndarray:
    prep = model.preprocessor(layout)
    feats, _ = prep.features(block)
    last, _ = prep.flush()
    feats = np.concatenate([feats, last]) if len(last) else feats
    return windows_from_steps(feats, model.steps_per_window, hop_steps=hop_steps)
