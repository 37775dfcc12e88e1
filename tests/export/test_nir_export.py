"""`export-model --nir [--for T]`: the graph equals the card for every target, the fields make a
float32 Euler step this project's decay and threshold, and bad input is one line. (The tool
chains running the file: tests/export/test_nir_consumers.py.)"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.export.nir import NODE_NAMES, TARGETS, euler_gain, lif_parameters, read_metadata
from etouch_tools.snn import load_model
from etouch_tools.snn.model import default_model_dir

nir = pytest.importorskip("nir")

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = sorted((REPO / "recordings").glob("*.mcap"))
CLI = [sys.executable, "-m", "etouch_tools"]


def export(model_dir: Path | None, out: Path, *extra: str) -> subprocess.CompletedProcess:
    args = [*CLI, "export-model", *([str(model_dir)] if model_dir else []), "--nir", str(out), *extra]
    return subprocess.run(args, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("target", [None, *TARGETS])
@pytest.mark.slow
def test_graph_shapes_and_parameters_equal_the_card(tmp_path: Path, target: str | None) -> None:
    out = tmp_path / "model.nir"
    r = export(None, out, *(["--for", target] if target else []))
    assert r.returncode == 0, r.stderr
    t = TARGETS[target or "generic"]
    assert f"for {t.name}, dt {t.dt_s:g} s" in r.stdout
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
    assert (meta["target"], meta["dt_s"]) == (t.name, t.dt_s)
    dt = np.float32(t.dt_s)
    theta = np.float32(model.threshold)
    above = np.nextafter(theta, np.float32(2)) if t.threshold_above else theta
    for name, n in (("lif1", 128), ("lif2", 4)):
        node = g.nodes[name]
        assert isinstance(node, nir.LIF) and node.tau.shape == (n,)
        assert np.all(node.v_leak == 0) and np.all(node.v_reset == 0)
        # A float32 forward-Euler step at dt decays by beta exactly ...
        assert np.all(np.float32(1) - dt / node.tau == np.float32(model.beta))
        if t.unit_gain:  # ... and takes the current at gain 1, threshold theta (or the float32 above it)
            assert np.all(node.r * dt / node.tau == np.float32(1)) and np.all(node.v_threshold == above)
        else:  # ... or r = 1: membrane and threshold scaled by the gain dt / tau
            gain = euler_gain(node.tau[0], t.dt_s)
            assert np.all(node.r == 1) and meta["membrane_scale"] == float(gain) == pytest.approx(1 - model.beta, rel=1e-6)
            assert np.all(node.v_threshold == np.float32(gain * above))
    assert meta["model_id"] == model.model_id
    assert meta["weights_sha256"] == model.card["weights_sha256"]
    card_bytes = (default_model_dir() / "model.json").read_bytes()
    assert meta["card_sha256"] == hashlib.sha256(card_bytes).hexdigest()
    assert meta["steps_per_window"] == model.steps_per_window and meta["model_step_ns"] == model.step_ns
    assert json.loads(meta["class_names"]) == list(model.class_names)
    assert (meta["beta"], meta["threshold"]) == (float(np.float32(model.beta)), float(theta))


def one_error_line(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1 and len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.mark.slow
def test_directory_without_card(tmp_path: Path) -> None:
    d = tmp_path / "nocard"
    d.mkdir()
    shutil.copy(default_model_dir() / "model.safetensors", d)
    assert "no model.json" in one_error_line(export(d, tmp_path / "x.nir"))
    assert not (tmp_path / "x.nir").exists()


@pytest.mark.slow
def test_card_whose_sha256_does_not_match(tmp_path: Path) -> None:
    d = tmp_path / "bad"
    shutil.copytree(default_model_dir(), d)
    card = json.loads((d / "model.json").read_text())
    card["weights_sha256"] = "0" * 64
    (d / "model.json").write_text(json.dumps(card))
    assert "does not match" in one_error_line(export(d, tmp_path / "x.nir"))
    assert not (tmp_path / "x.nir").exists()


@pytest.mark.slow
def test_unknown_target_and_missing_directory(tmp_path: Path) -> None:
    assert "expected one of generic, snntorch, spikingjelly, norse" in one_error_line(export(None, tmp_path / "x.nir", "--for", "lava"))
    assert "output directory does not exist" in one_error_line(export(None, tmp_path / "no" / "x.nir"))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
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
        assert np.allclose(node.r * dt / node.tau, 1.0)  # else divide v_threshold by r dt / tau
    beta = np.float32(1) - dt / lif1.tau
    assert np.all(beta == beta[0]) and np.all(np.float32(1) - dt / lif2.tau == beta[0])
    arrays = {f"{fc}.{p}": quantise(getattr(g.nodes[fc], p)) for fc in ("fc1", "fc2") for p in ("weight", "bias")}
    card = json.loads(card_path.read_text())  # preprocessing, normalisation, encoder, step: not in the graph
    card["model_id"] = ""
    card["architecture"] = dict(card["architecture"], beta=float(beta[0]), threshold=float(lif1.v_threshold[0]))
    return save_model(out_dir, arrays, card)


@pytest.mark.slow
def test_a_nir_graph_comes_back_as_a_model(tmp_path: Path) -> None:
    from nir_consumers import session_windows

    out = tmp_path / "model.nir"
    assert export(None, out, "--for", "snntorch").returncode == 0
    back = nir_to_model_dir(out, default_model_dir() / "model.json", tmp_path / "back")
    model = load_model(None)
    windows = session_windows(model, RECORDINGS[:2])
    spikes = model.infer(windows).input_spikes
    for a, b in zip(back.run_spikes(spikes), model.run_spikes(spikes)):
        assert np.array_equal(a, b)
    assert back.weights_sha256 == model.weights_sha256  # the same weights, bit for bit
    assert np.float32(back.beta) == np.float32(model.beta) and back.threshold == model.threshold


@pytest.mark.slow
def test_benchmark_scripts_run(tmp_path: Path) -> None:
    """The two scripts docs/neuromorphic.md quotes, at small sizes (their figures are not asserted)."""
    pytest.importorskip("snntorch")
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "nir_roundtrip.py"), "--limit", "4", "--encodings", "1",
                        "--stress-steps", "20"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "synaptic ops (SOPs) / window" in r.stdout and "100.0%" in r.stdout
    for tool in ("snntorch", "spikingjelly", "norse", "rockpool"):
        assert tool in r.stdout
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_export.py"), "--runs", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "export-model --nir" in r.stdout


@pytest.mark.parametrize("unit_gain", [True, False])
@pytest.mark.parametrize("dt_s", [1e-4, 1e-3, 5e-3, 0.05, 0.1, 0.125, 1.0])
def test_euler_beta_is_exact_at_any_step(dt_s: float, unit_gain: bool) -> None:
    p = lif_parameters(beta=0.9, threshold=1.0, dt_s=dt_s, unit_gain=unit_gain, threshold_above=True)
    assert p.beta_exact
    assert np.float32(1) - np.float32(dt_s) / p.tau_s == np.float32(0.9)
    assert np.float32(1.0 - dt_s / float(p.tau_s)) == np.float32(0.9)
    gain = float(p.r) * dt_s / float(p.tau_s)
    assert np.isclose(gain, 1.0 if unit_gain else 0.1, rtol=1e-6)
    assert np.isclose(float(p.v_threshold) / gain, 1.0, rtol=1e-6) and float(p.v_threshold) / gain > 1.0


def test_small_beta_is_flagged_not_exact() -> None:
    assert not lif_parameters(beta=0.01, threshold=1.0, dt_s=0.125).beta_exact
