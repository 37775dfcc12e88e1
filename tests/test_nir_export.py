"""`export-model --nir`: the graph equals the card, snnTorch (an independent simulator) reading the
file gives the same hidden and output spikes as `model.infer`'s path, and bad input is one line."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.snn import load_model
from etouch_tools.snn.model import default_model_dir
from etouch_tools.snn.nir_check import SNNTORCH_DT_S, card_test_windows, compare, load_snntorch, session_windows, snntorch_leaky
from etouch_tools.snn.nir_export import NODE_NAMES, read_metadata

nir = pytest.importorskip("nir")
pytest.importorskip("snntorch")

REPO = Path(__file__).resolve().parents[1]
RECORDINGS = sorted((REPO / "recordings").glob("*.mcap"))
CLI = [sys.executable, "-m", "etouch_tools"]


def export(model_dir: Path | None, out: Path, *extra: str) -> subprocess.CompletedProcess:
    args = [*CLI, "export-model", *([str(model_dir)] if model_dir else []), "--nir", str(out), *extra]
    return subprocess.run(args, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def shipped_nir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("nir") / "model.nir"
    r = export(None, out, "--dt-s", str(SNNTORCH_DT_S))
    assert r.returncode == 0, r.stderr
    return out


def test_graph_shapes_and_parameters_equal_the_card(tmp_path: Path) -> None:
    out = tmp_path / "model.nir"
    r = export(None, out)
    assert r.returncode == 0, r.stderr
    model = load_model(None)
    g = nir.read(str(out))
    assert set(g.nodes) == set(NODE_NAMES)
    assert g.edges == list(zip(NODE_NAMES[:-1], NODE_NAMES[1:]))
    assert list(g.nodes["input"].input_type["input"]) == [model.n_inputs] == [480]  # rate + ON/OFF events
    assert list(g.nodes["output"].output_type["output"]) == [4]
    for fc in ("fc1", "fc2"):
        assert isinstance(g.nodes[fc], nir.Affine)
        assert np.array_equal(g.nodes[fc].weight, model.arrays[f"{fc}.weight"])
        assert np.array_equal(g.nodes[fc].bias, model.arrays[f"{fc}.bias"])
    meta = read_metadata(g)
    dt = np.float32(model.step_ns / 1e9)
    assert meta["dt_s"] == model.step_ns / 1e9
    for name, n in (("lif1", 128), ("lif2", 4)):
        node = g.nodes[name]
        assert isinstance(node, nir.LIF) and node.tau.shape == (n,)
        assert np.all(node.v_leak == 0) and np.all(node.v_reset == 0)
        assert np.all(node.v_threshold == np.float32(model.threshold))
        # A float32 forward-Euler step at dt: 1 - dt/tau is beta and r dt / tau is 1, exactly.
        assert np.all(np.float32(1) - dt / node.tau == np.float32(model.beta))
        assert np.all(node.r * dt / node.tau == np.float32(1))
    assert meta["model_id"] == model.model_id
    assert meta["weights_sha256"] == model.card["weights_sha256"]
    card_bytes = (default_model_dir() / "model.json").read_bytes()
    assert meta["card_sha256"] == hashlib.sha256(card_bytes).hexdigest()
    assert meta["steps_per_window"] == model.steps_per_window and meta["model_step_ns"] == model.step_ns
    assert json.loads(meta["class_names"]) == list(model.class_names)


def test_snntorch_builds_the_same_neuron(shipped_nir: Path) -> None:
    net = load_snntorch(shipped_nir)
    leaky = snntorch_leaky(net)
    assert len(leaky) == 2
    for m in leaky:
        assert m.reset_mechanism == "zero" and m.reset_delay is False
        assert m.beta.dtype.is_floating_point and bool((m.beta == np.float32(0.9)).all())
        assert float(m.threshold) == 1.0


def test_snntorch_spikes_equal_infer_on_recordings_and_test_windows(shipped_nir: Path) -> None:
    model = load_model(None)
    net = load_snntorch(shipped_nir)
    windows = np.concatenate([session_windows(model, RECORDINGS, hop_steps=4), card_test_windows(model, limit=48)[0]])
    # Several encodings of each window: the spikes `model.infer` itself draws from the card's seed, then others.
    for seed in (None, 1, 2):
        rng = None if seed is None else np.random.default_rng(seed)
        spikes = model.infer(windows, rng=rng).input_spikes
        for backend in ("auto", "numpy"):
            c = compare(model, net, spikes, backend=backend)
            assert c.output_spikes > 0 and c.hidden_spikes > 0
            assert (c.hidden_differ, c.output_differ) == (0, 0), c
            assert c.windows_identical == c.windows == len(windows)


def test_default_step_does_not_suit_snntorch_import(tmp_path: Path) -> None:
    """snnTorch's importer assumes dt = 1e-4 s: the model-step graph is wrong there (hence --dt-s)."""
    out = tmp_path / "model.nir"
    assert export(None, out).returncode == 0
    leaky = snntorch_leaky(load_snntorch(out))
    assert not bool((leaky[0].beta == np.float32(0.9)).all())


def test_model_trained_with_other_step_and_window(tmp_path: Path) -> None:
    from etouch_tools.synth.dataset import write_dataset
    from etouch_tools.snn.training import TrainConfig, train

    data = tmp_path / "data"
    write_dataset(data, seed=9, per_class=6, subjects=4)
    cfg = TrainConfig(step_ms=100.0, sub_steps=20, steps_per_window=24, epochs=2, seed=1, encoder_seed=5)
    model, _ = train(data, cfg, out_dir=tmp_path / "model")
    out = tmp_path / "small.nir"
    r = export(tmp_path / "model", out, "--dt-s", str(SNNTORCH_DT_S))
    assert r.returncode == 0, r.stderr
    meta = read_metadata(nir.read(str(out)))
    assert (meta["model_step_ns"], meta["steps_per_window"], meta["model_id"]) == (100_000_000, 24, model.model_id)
    assert json.loads(meta["encoder"])["seed"] == 5
    windows = session_windows(model, RECORDINGS, hop_steps=6)
    c = compare(model, load_snntorch(out), model.infer(windows).input_spikes)
    assert c.steps == 24 and c.identical, c


def test_model_with_another_class_count(tmp_path: Path) -> None:
    """Three gesture classes: the output layer has three neurons, and snnTorch still agrees."""
    from etouch_tools.synth.dataset import parse_classes, write_dataset
    from etouch_tools.snn.training import TrainConfig, train

    data = tmp_path / "gestures"
    write_dataset(data, seed=4, per_class=6, subjects=4, classes=parse_classes("tap=neutral,stroke=comfort,pat=affection"))
    model, _ = train(data, TrainConfig(steps_per_window=8, epochs=2, seed=2), out_dir=tmp_path / "model")
    assert list(model.class_names) == ["tap", "stroke", "pat"]
    out = tmp_path / "gestures.nir"
    r = export(tmp_path / "model", out, "--dt-s", str(SNNTORCH_DT_S))
    assert r.returncode == 0, r.stderr
    graph = nir.read(str(out))
    assert graph.nodes["fc2"].weight.shape == (3, 128) and graph.nodes["lif2"].tau.shape == (3,)
    assert json.loads(read_metadata(graph)["class_names"]) == ["tap", "stroke", "pat"]
    c = compare(model, load_snntorch(out), model.infer(session_windows(model, RECORDINGS, hop_steps=4)).input_spikes)
    assert c.identical, c


def one_error_line(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1 and len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_directory_without_card(tmp_path: Path) -> None:
    d = tmp_path / "nocard"
    d.mkdir()
    shutil.copy(default_model_dir() / "model.safetensors", d)
    assert "no model.json" in one_error_line(export(d, tmp_path / "x.nir"))
    assert not (tmp_path / "x.nir").exists()


def test_card_whose_sha256_does_not_match(tmp_path: Path) -> None:
    d = tmp_path / "bad"
    shutil.copytree(default_model_dir(), d)
    card = json.loads((d / "model.json").read_text())
    card["weights_sha256"] = "0" * 64
    (d / "model.json").write_text(json.dumps(card))
    assert "does not match" in one_error_line(export(d, tmp_path / "x.nir"))
    assert not (tmp_path / "x.nir").exists()


def test_existing_output_is_refused_without_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "x.nir"
    out.write_bytes(b"keep me")
    assert "--overwrite" in one_error_line(export(None, out))
    assert out.read_bytes() == b"keep me"
    r = export(None, out, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert read_metadata(nir.read(str(out)))["model_id"] == load_model(None).model_id
    assert [p.name for p in tmp_path.iterdir()] == ["x.nir"]  # no temp file left behind


def nir_to_model_dir(nir_path: Path, card_path: Path, out_dir: Path):
    """The steps docs/neuromorphic.md gives for bringing a NIR graph back (kept in step with it)."""
    from etouch_tools.snn.lif import quantise
    from etouch_tools.snn.model import save_model

    g = nir.read(str(nir_path))
    dt = np.float32(read_metadata(g)["dt_s"])  # the step the graph was made for
    lif1, lif2 = g.nodes["lif1"], g.nodes["lif2"]
    for node in (lif1, lif2):
        assert np.all(node.v_leak == 0) and np.all(node.v_reset == 0)
        assert np.allclose(node.r * dt / node.tau, 1.0)  # else fold r dt / tau into the Affine weights
    beta = np.float32(1) - dt / lif1.tau
    assert np.all(beta == beta[0]) and np.all(np.float32(1) - dt / lif2.tau == beta[0])
    arrays = {f"{fc}.{p}": quantise(getattr(g.nodes[fc], p)) for fc in ("fc1", "fc2") for p in ("weight", "bias")}
    card = json.loads(card_path.read_text())  # preprocessing, normalisation, encoder, step: not in the graph
    card["model_id"] = ""
    card["architecture"] = dict(card["architecture"], beta=float(beta[0]), threshold=float(lif1.v_threshold[0]))
    return save_model(out_dir, arrays, card)


def test_a_nir_graph_comes_back_as_a_model(shipped_nir: Path, tmp_path: Path) -> None:
    back = nir_to_model_dir(shipped_nir, default_model_dir() / "model.json", tmp_path / "back")
    model = load_model(None)
    windows = session_windows(model, RECORDINGS[:2])
    spikes = model.infer(windows).input_spikes
    for a, b in zip(back.run_spikes(spikes), model.run_spikes(spikes)):
        assert np.array_equal(a, b)
    assert back.weights_sha256 == model.weights_sha256  # the same weights, bit for bit


def test_benchmark_scripts_run(tmp_path: Path) -> None:
    """The two scripts docs/neuromorphic.md quotes, at small sizes (their figures are not asserted)."""
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "nir_roundtrip.py"), "--limit", "4", "--encodings", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "synaptic ops (SOPs) / window" in r.stdout and "100.0%" in r.stdout
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_export.py"), "--runs", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "export-model --nir" in r.stdout


@pytest.mark.parametrize("dt_s", [1e-4, 1e-3, 5e-3, 0.05, 0.1, 0.125, 1.0])
def test_euler_beta_is_exact_at_any_step(dt_s: float) -> None:
    from etouch_tools.snn.nir_export import lif_parameters

    p = lif_parameters(beta=0.9, threshold=1.0, dt_s=dt_s)
    assert p.beta_exact
    assert np.float32(1) - np.float32(dt_s) / p.tau_s == np.float32(0.9)
    assert np.float32(1.0 - dt_s / float(p.tau_s)) == np.float32(0.9)
    assert np.isclose(float(p.r) * dt_s / float(p.tau_s), 1.0, rtol=1e-6)


def test_small_beta_is_flagged_not_exact() -> None:
    from etouch_tools.snn.nir_export import lif_parameters

    assert not lif_parameters(beta=0.01, threshold=1.0, dt_s=0.125).beta_exact
