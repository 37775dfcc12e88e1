"""The exported NIR file in other tool chains, each loaded with its own NIR importer (snnTorch 1.0,
SpikingJelly 2.0, Norse 1.1): the same hidden and output spikes as `model.infer`'s path, and as
the rasters and classes `classify` wrote, from the default export and from each `--for` file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.export.nir import TARGETS
from etouch_tools.snn import load_model

pytest.importorskip("nir")
for _module in ("snntorch", "spikingjelly", "norse"):
    pytest.importorskip(_module)

from nir_consumers import (  # noqa: E402
    TOOL_CHAINS, card_test_windows, compare, compare_rasters, load, read_classified, session_windows, snntorch_leaky,
)

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = sorted((REPO / "recordings").glob("*.mcap"))
CLI = [sys.executable, "-m", "etouch_tools"]
FILES = ("default", *TARGETS)


def export(out: Path, *extra: str, model_dir: Path | None = None) -> Path:
    r = subprocess.run([*CLI, "export-model", *([str(model_dir)] if model_dir else []), "--nir", str(out), *extra],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """The default export and one file per --for target of the shipped model."""
    d = tmp_path_factory.mktemp("nir")
    return {name: export(d / f"{name}.nir", *([] if name == "default" else ["--for", name])) for name in FILES}


@pytest.fixture(scope="module")
def model():
    return load_model(None)


@pytest.fixture(scope="module")
def windows(model) -> np.ndarray:
    return np.concatenate([session_windows(model, RECORDINGS, hop_steps=4), card_test_windows(model, limit=48)[0]])


# The file each tool chain is meant to run exactly: the default export, and its own --for file.
EXACT = [(tool, f) for tool in TOOL_CHAINS for f in ("default", tool)]


@pytest.mark.parametrize(("tool", "file"), EXACT)
@pytest.mark.slow
def test_spikes_equal_infer_on_recordings_and_test_windows(tool: str, file: str, files, model, windows) -> None:
    runner = load(tool, files[file])
    # Several encodings of each window: the spikes `model.infer` itself draws from the card's seed, then others.
    for seed in (None, 1, 2):
        spikes = model.infer(windows, rng=None if seed is None else np.random.default_rng(seed)).input_spikes
        c = compare(model, runner, spikes)
        assert c.output_spikes > 0 and c.hidden_spikes > 0
        assert (c.hidden_differ, c.output_differ) == (0, 0), c
        assert c.windows_identical == c.decisions_identical == c.windows == len(windows)


@pytest.mark.slow
def test_the_default_file_gives_classifys_rasters_and_classes(files, model, tmp_path: Path) -> None:
    """`classify` on a recording, then its input rasters into each tool chain: the hidden rasters
    `classify` wrote, and its class for every window (and the probabilities, softmax of the counts)."""
    out = tmp_path / "out.etouch.mcap"
    r = subprocess.run([*CLI, "classify", str(REPO / "recordings" / "mixed.mcap"), "-o", str(out), "--hop-s", "0.25"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    written = read_classified(out)
    assert len(written.class_ids) > 50 and len(set(written.class_ids)) > 1
    for tool in TOOL_CHAINS:
        hidden, output = load(tool, files["default"])(written.input_spikes)
        assert np.array_equal(hidden, written.hidden_spikes), tool
        counts = output.sum(1).astype(np.float64)
        assert np.array_equal(counts.argmax(1), written.class_ids), tool
        probs = np.exp(counts - counts.max(1, keepdims=True))
        np.testing.assert_allclose(probs / probs.sum(1, keepdims=True), written.probabilities, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_the_norse_file_runs_with_norses_default_step(files, model, windows) -> None:
    """`--for norse` is made for `norse.torch.from_nir(graph)` as it is called by default (dt = 1e-3 s)."""
    c = compare(model, load("norse", files["norse"], importer_default=True), model.infer(windows).input_spikes)
    assert c.identical and c.output_spikes > 0, c


def test_each_tool_chain_builds_this_projects_neuron(files, model) -> None:
    beta = np.float32(model.beta)
    for m in snntorch_leaky(files["snntorch"]):  # same float32 decay, gain 1, strict threshold theta
        assert m.reset_mechanism == "zero" and m.reset_delay is False
        assert bool((m.beta == beta).all()) and float(m.threshold) == model.threshold
    import nir
    from spikingjelly.activation_based import neuron
    from spikingjelly.activation_based.nir_exchange import import_from_nir

    sj = [m for m in import_from_nir(nir.read(str(files["spikingjelly"])), dt=1e-4).modules() if isinstance(m, neuron.LIFNode)]
    assert len(sj) == 2
    for m in sj:  # h = v - v/tau + x, fire on h >= the float32 above theta, reset to 0
        assert m.decay_input is False and m.v_reset == 0.0 and m.tau == pytest.approx(1 / (1 - float(beta)), rel=1e-6)
        assert m.v_threshold == float(np.nextafter(np.float32(model.threshold), np.float32(2)))


def test_a_unit_gain_file_is_not_for_norse(files, model, windows) -> None:
    """Why the default file has r = 1: Norse ignores r (a warning), so a file carrying the gain in r
    (snnTorch's convention) loses its input there - a small fraction of the spikes, no output."""
    spikes = model.infer(windows).input_spikes
    c = compare(model, load("norse", files["snntorch"]), spikes)
    assert c.output_differ == c.output_spikes > 0 and c.hidden_differ > c.hidden_spikes // 2


@pytest.mark.slow
def test_model_trained_with_other_step_and_window(tmp_path: Path) -> None:
    from etouch_tools.synth.dataset import write_dataset
    from etouch_tools.learn.training import TrainConfig, train

    data = tmp_path / "data"
    write_dataset(data, seed=9, per_class=6, subjects=4)
    cfg = TrainConfig(step_ms=100.0, sub_steps=20, steps_per_window=24, epochs=2, seed=1, encoder_seed=5)
    model, _ = train(data, cfg, out_dir=tmp_path / "model")
    spikes = model.infer(session_windows(model, RECORDINGS, hop_steps=6)).input_spikes
    path = export(tmp_path / "small.nir", model_dir=tmp_path / "model")
    for tool in TOOL_CHAINS:
        c = compare(model, load(tool, path), spikes)
        assert c.steps == 24 and c.identical and c.hidden_spikes > 0, (tool, c)


@pytest.mark.slow
def test_model_with_another_class_count(tmp_path: Path) -> None:
    """Three gesture classes: the output layer has three neurons, and every tool chain still agrees."""
    from etouch_tools.synth.dataset import parse_classes, write_dataset
    from etouch_tools.learn.training import TrainConfig, train

    data = tmp_path / "gestures"
    write_dataset(data, seed=4, per_class=6, subjects=4, classes=parse_classes("tap=neutral,stroke=comfort,pat=affection"))
    model, _ = train(data, TrainConfig(steps_per_window=8, epochs=2, seed=2), out_dir=tmp_path / "model")
    assert list(model.class_names) == ["tap", "stroke", "pat"]
    path = export(tmp_path / "gestures.nir", model_dir=tmp_path / "model")
    spikes = model.infer(session_windows(model, RECORDINGS, hop_steps=4)).input_spikes
    for tool in TOOL_CHAINS:
        hidden, output = load(tool, path)(spikes)
        assert output.shape[-1] == 3
        c = compare_rasters(*model.run_spikes(spikes), hidden, output)
        assert c.identical, (tool, c)
