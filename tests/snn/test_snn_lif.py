"""The LIF core: numpy and torch paths agree bit for bit; snnTorch as an oracle; BPTT gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from etouch_tools.errors import ModelError
from etouch_tools.snn import lif, lif_numba
from etouch_tools.snn.model import SNNModel, load_model, save_model
from etouch_tools.snn.network import SpikingNet

torch.set_num_threads(1)


def random_arrays(seed: int, *, gain: float = 1.0) -> dict[str, np.ndarray]:
    torch.manual_seed(seed)
    net = SpikingNet()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return net.arrays()


def test_card(**over) -> dict:
    card = {
        "model_id": "test", "class_names": ["stress", "neutral", "comfort", "affection"],
        "step_ns": 125_000_000, "sub_steps": 25, "steps_per_window": 40, "encoder": {"seed": 7},
        "architecture": {"beta": lif.BETA, "threshold": lif.THRESHOLD},
        "normalisation": {"pressure_floor_kpa": 0.0, "pressure_scale_kpa": 50.0, "pressure_knee_kpa": 2.0, "temperature_lo_c": 25.0,
                          "temperature_hi_c": 36.0, "electrostatic_lo": 0.0, "electrostatic_hi": 1.0,
                          "present_floor": 0.05},
    }
    card.update(over)
    return card


test_card.__test__ = False  # a helper, not a test


@pytest.mark.parametrize("gain", [1.0, 3.0, 8.0])
def test_numpy_and_torch_paths_give_identical_spikes(gain: float) -> None:
    model = SNNModel(random_arrays(1, gain=gain), test_card())
    windows = np.random.default_rng(2).random((16, 40, 192), dtype=np.float32)
    a = model.infer(windows, rng=np.random.default_rng(3), backend="numpy")
    assert a.hidden_spikes.any() and not a.hidden_spikes.all()  # the test would see a difference
    assert a.output_spikes.any()
    backends = ["torch"] + (["numba"] if lif_numba.available() else [])
    for backend in backends:
        b = model.infer(windows, rng=np.random.default_rng(3), backend=backend)
        np.testing.assert_array_equal(a.input_spikes, b.input_spikes)
        np.testing.assert_array_equal(a.hidden_spikes, b.hidden_spikes)
        np.testing.assert_array_equal(a.output_spikes, b.output_spikes)
        np.testing.assert_array_equal(a.probabilities, b.probabilities)


def test_currents_are_exact_whatever_the_summation_order() -> None:
    w = random_arrays(4, gain=5.0)["fc1.weight"]
    x = (np.random.default_rng(5).random((64, 192)) < 0.5).astype(np.float32)
    forward = x @ w.T
    perm = np.random.default_rng(6).permutation(192)
    permuted = x[:, perm] @ w[:, perm].T
    torch_sum = (torch.from_numpy(x) @ torch.from_numpy(w).T).numpy()
    exact = x.astype(np.float64) @ w.astype(np.float64).T  # float64 of these values is exact too
    np.testing.assert_array_equal(forward, permuted)
    np.testing.assert_array_equal(forward, torch_sum)
    np.testing.assert_array_equal(forward.astype(np.float64), exact)


def test_quantise_is_idempotent_and_bounded() -> None:
    w = np.random.default_rng(0).normal(0, 3, 1000).astype(np.float32)
    q = lif.quantise(w)
    assert lif.is_quantised(q) and not lif.is_quantised(w)
    np.testing.assert_array_equal(lif.quantise(q), q)
    limit = 8 - 2.0**-12
    assert np.abs(q.astype(np.float64) - np.clip(w, -limit, limit)).max() <= 2.0**-13


def test_lif_scan_matches_its_definition() -> None:
    cur = np.array([[0.5], [0.6], [1.2], [0.95], [0.2]], np.float32)[:, :, None]  # (T, B=1, N=1)
    # h: 0.5, 0.45+0.6=1.05 fire -> 0, 1.2 fire -> 0, 0.95, 0.855+0.2=1.055 fire
    assert lif.lif_scan_numpy(cur)[:, 0, 0].tolist() == [False, True, True, False, True]


def test_lif_matches_snntorch_oracle() -> None:
    snn = pytest.importorskip("snntorch")
    from snntorch import surrogate

    rng = np.random.default_rng(8)
    cur = torch.from_numpy((rng.normal(0.3, 0.8, (60, 8, 32))).astype(np.float32))
    ours = lif.lif_scan_numpy(cur.numpy())
    for delay in (True, False):
        leaky = snn.Leaky(beta=lif.BETA, threshold=lif.THRESHOLD, reset_mechanism="zero", reset_delay=delay,
                          spike_grad=surrogate.atan(alpha=2.0))
        mem = leaky.reset_mem()
        spikes = []
        for c in cur.unbind(0):
            s, mem = leaky(c, mem)
            spikes.append(s)
        theirs = torch.stack(spikes).detach().numpy() > 0
        np.testing.assert_array_equal(ours, theirs)


def test_bptt_gradients_match_snntorch() -> None:
    snn = pytest.importorskip("snntorch")
    from snntorch import surrogate

    rng = np.random.default_rng(9)
    base = torch.from_numpy(rng.normal(0.3, 0.8, (50, 4, 16)).astype(np.float32))
    weights = torch.from_numpy(rng.normal(0, 1, (50, 4, 16)).astype(np.float32))
    ours_in = base.clone().requires_grad_(True)
    (lif.lif_train(ours_in) * weights).sum().backward()
    ref_in = base.clone().requires_grad_(True)
    leaky = snn.Leaky(beta=lif.BETA, threshold=lif.THRESHOLD, reset_mechanism="zero", spike_grad=surrogate.atan(alpha=2.0))
    mem = leaky.reset_mem()
    out = []
    for c in ref_in.unbind(0):
        s, mem = leaky(c, mem)
        out.append(s)
    (torch.stack(out) * weights).sum().backward()
    assert ours_in.grad.abs().sum() > 0
    torch.testing.assert_close(ours_in.grad, ref_in.grad, rtol=1e-5, atol=1e-6)


def test_model_round_trips_through_safetensors(tmp_path) -> None:
    arrays = random_arrays(10)
    saved = save_model(tmp_path / "m", arrays, test_card(model_id=""))
    loaded = load_model(tmp_path / "m")
    assert loaded.weights_sha256 == saved.weights_sha256 and loaded.model_id.startswith("etouch-snn-")
    for k, v in arrays.items():
        np.testing.assert_array_equal(loaded.arrays[k], v)
    windows = np.random.default_rng(0).random((2, 40, 192), dtype=np.float32)
    np.testing.assert_array_equal(SNNModel(arrays, test_card()).infer(windows).output_spikes, loaded.infer(windows).output_spikes)


def test_tampered_weights_are_refused(tmp_path) -> None:
    save_model(tmp_path / "m", random_arrays(11), test_card())
    path = tmp_path / "m" / "model.safetensors"
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(ModelError, match="sha256"):
        load_model(tmp_path / "m")
    with pytest.raises(ModelError, match="not a model directory"):
        load_model(tmp_path / "nothing")


def test_fused_numpy_network_equals_layer_by_layer_scans() -> None:
    arrays = random_arrays(12, gain=3.0)
    x = np.random.default_rng(13).random((30, 5, 192)) < 0.3
    w1, b1, w2, b2 = (arrays[k] for k in ("fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias"))
    hidden = lif.lif_scan_numpy(lif.currents_numpy(x, np.ascontiguousarray(w1.T), b1))
    out = lif.lif_scan_numpy(lif.currents_numpy(hidden, np.ascontiguousarray(w2.T), b2))
    fused_hidden, fused_out = lif.network_numpy(x, np.ascontiguousarray(w1.T), b1, np.ascontiguousarray(w2.T), b2)
    assert out.any() and hidden.any()
    np.testing.assert_array_equal(fused_hidden, hidden)
    np.testing.assert_array_equal(fused_out, out)
