"""The compiled global channels (`lif_numba_kernels.global_step`, in `encode_network`) against
numpy's `encode.global_encode`, bit for bit: random pressure over many magnitudes, rest, saturated
and out-of-range frames, short windows, real captures; and a `rate+delta+global` model's compiled
inference against its numpy path (spikes, counts, probabilities, generator state)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from etouch_tools.snn import encode as enc
from etouch_tools.snn import lif_numba
from etouch_tools.snn.model import SNNModel
from etouch_tools.snn.network import SpikingNet
from tests.conftest import shared_data_path
from tests.snn.test_snn_lif import test_card
from tests.snn.test_snn_sparse_inference import assert_same, state

pytestmark = pytest.mark.skipif(not lif_numba.available(), reason="numba is not installed")
KIND = "rate+delta+global"


def same_channels(pressure: np.ndarray) -> np.ndarray:
    """Asserts the compiled channels are numpy's; returns them."""
    got = lif_numba.global_channels(pressure)
    with np.errstate(invalid="ignore"):  # NaN and infinite frames: numpy warns, both carry NaN through
        want = enc.global_encode(pressure)
    assert got.shape == want.shape == (*pressure.shape[:2], enc.N_GLOBAL)
    np.testing.assert_array_equal(got, want)
    return got


def global_model(seed: int = 1, *, gain: float = 3.0) -> SNNModel:
    torch.manual_seed(seed)
    net = SpikingNet(n_in=enc.n_inputs(KIND))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return SNNModel(net.arrays(), test_card(encoder=enc.encoder_card(KIND, seed=7, delta_threshold=0.05)))


def test_random_pressure_over_many_magnitudes() -> None:
    # sums of values 10^-9 .. 1 depend on the order of the additions: numpy's pairwise order is kept
    rng = np.random.default_rng(0)
    x = (rng.random((6, 40, 144)) * 10.0 ** rng.integers(-9, 1, (6, 40, 144))).astype(np.float32)
    x *= rng.random((6, 40, 1)) < 0.7  # some steps at rest
    g = same_channels(x)
    assert g.any(axis=(0, 1)).sum() > 80  # most of the 120 channels fire somewhere: the check has teeth


def test_sparse_presses_that_move() -> None:
    rng = np.random.default_rng(1)
    x = np.zeros((4, 40, 12, 12), np.float32)
    for b in range(4):
        r, c = rng.integers(0, 10, 2)
        for t in range(5, 35):
            r, c = np.clip([r + rng.integers(-1, 2), c + rng.integers(-1, 2)], 0, 9)
            x[b, t, r:r + 3, c:c + 3] = rng.random((3, 3), dtype=np.float32)
    g = same_channels(x.reshape(4, 40, 144))
    speed_levels = g[..., 4 * enc.GLOBAL_LEVELS:5 * enc.GLOBAL_LEVELS]
    assert speed_levels.any() and g[..., 40:80].any() and g[..., 80:].any()  # moving, ON and OFF channels fire


@pytest.mark.parametrize("case", ["zeros", "saturated", "one taxel", "at the contact floor", "out of range", "non-finite"])
def test_edge_frames(case: str) -> None:
    x = np.zeros((2, 12, 144), np.float32)
    if case == "saturated":
        x[:, 3:9] = 1.0
    elif case == "one taxel":
        x[:, ::2, 143] = 1.0
    elif case == "at the contact floor":
        x[:, :, :20] = np.float32(enc.GLOBAL_CONTACT)
        x[:, 1::2, 7] = np.nextafter(np.float32(enc.GLOBAL_CONTACT), np.float32(1))
    elif case == "out of range":  # what the clip and the ladders' tops see
        x[:] = np.random.default_rng(2).normal(0, 300, x.shape).astype(np.float32)
    elif case == "non-finite":
        x[:, 2:6] = 0.5
        x[0, 3, 5], x[1, 4, 9], x[1, 5, 10] = np.nan, np.inf, -np.inf
    g = same_channels(x)
    if case == "zeros":
        assert not g.any()
    if case == "saturated":
        assert g[0, 3, :16].all()  # load 144 and area 144: the whole thermometers


def tie_load(*, in_contact: bool) -> np.ndarray:
    """(1, 1, 144) pressure whose load is 1 - 2^-52 in float32 pieces (exact in any order) first, then
    2^-54s: left to right each of those is a tie that rounds back down (load < 1); numpy's pairwise
    order adds them up first (load >= 1). In contact: one piece above the contact floor; out of
    contact: every taxel under it."""
    x = np.full((1, 1, 144), 2.0**-54, np.float32)
    if in_contact:
        pieces = [1 - 2.0**-24, 2.0**-24 - 2.0**-48, 2.0**-48 - 2.0**-52]
    else:
        pieces = [3 / 64] * 21 + [2.0**-6 - 2.0**-30, 2.0**-30 - 2.0**-52]
    x[0, 0, :len(pieces)] = pieces
    return x


@pytest.mark.parametrize("in_contact", [True, False])
def test_a_load_on_a_level_in_one_order_of_summing_and_under_it_in_another(in_contact: bool) -> None:
    x = tie_load(in_contact=in_contact)
    naive = 0.0
    for v in x[0, 0].astype(np.float64):
        naive += v
    assert naive < 1.0 <= x.astype(np.float64).sum()
    assert (x > enc.GLOBAL_CONTACT).any() == in_contact
    g = same_channels(x)
    assert g[0, 0, 0]  # the load's first level (>= 2^0) fires, as in numpy


@pytest.mark.parametrize("steps", [1, 2, 3])
def test_short_windows(steps: int) -> None:
    x = np.random.default_rng(steps).random((3, steps, 144), dtype=np.float32)
    same_channels(x)


def test_probe_of_the_self_check_is_order_sensitive() -> None:
    # the first-use check compares on `global_probe`: its sums differ from a plain left-to-right sum
    probe = lif_numba.global_probe().astype(np.float64)
    naive = np.zeros(probe.shape[:2])
    for i in range(probe.shape[2]):
        naive += probe[..., i]
    assert (naive != probe.sum(axis=-1)).any()
    assert lif_numba._global_ok()


def test_a_global_model_is_compiled_and_equals_the_numpy_path() -> None:
    from etouch_tools.bench import sample_windows

    model = global_model()
    windows = sample_windows(model)
    rng = np.random.default_rng(3)
    windows = np.concatenate([windows, rng.random((4, 40, 192), dtype=np.float32) * rng.choice([0.0, 0.1, 0.9], (4, 1, 192))])
    u = model._units
    done = lif_numba.encode_network(windows[:1], np.random.default_rng(0), kind=KIND, n_delta=144, delta_threshold=0.05,
                                    w1_units=u["fc1.weight"], b1_units=u["fc1.bias"], w2_t=model._wt["fc2.weight"],
                                    b2=model._wt["fc2.bias"], beta=model.beta, threshold=model.threshold)
    assert done is not None and done[0].shape == (1, 40, 600)  # compiled, not left to numpy
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    fired = 0
    for k in range(len(windows)):  # batch 1, one generator across calls as classify uses it
        ref = model.infer(windows[k:k + 1], rng=a, backend="numpy")
        assert_same(ref, model.infer(windows[k:k + 1], rng=b, backend="numba"))
        assert state(a) == state(b)
        fired += int(ref.output_counts.sum()) + int(ref.input_spikes[..., 480:].sum())
    assert fired > 0
    ref = model.infer(windows, rng=np.random.default_rng(5), backend="numpy")
    assert ref.hidden_spikes.any() and ref.input_spikes[..., 480:].any()
    assert_same(ref, model.infer(windows, rng=np.random.default_rng(5), backend="auto"))


def test_a_failed_self_check_leaves_the_kind_to_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    model = global_model(2)
    windows = np.random.default_rng(4).random((2, 40, 192), dtype=np.float32)
    monkeypatch.setattr(lif_numba, "_GLOBAL_OK", False)
    u = model._units
    assert lif_numba.encode_network(windows, np.random.default_rng(0), kind=KIND, n_delta=144, delta_threshold=0.05,
                                    w1_units=u["fc1.weight"], b1_units=u["fc1.bias"], w2_t=model._wt["fc2.weight"],
                                    b2=model._wt["fc2.bias"], beta=model.beta, threshold=model.threshold) is None
    assert_same(model.infer(windows, rng=np.random.default_rng(1), backend="numpy"),
                model.infer(windows, rng=np.random.default_rng(1), backend="numba"))


@pytest.mark.shared_data("real-dev/mdethmers")
def test_real_captures() -> None:
    from etouch_tools.snn.resample import resample_grid

    root = shared_data_path("real-dev/mdethmers")
    with (root / "manifest.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    picked = rows[:: max(1, len(rows) // 12)][:12]
    windows = np.zeros((len(picked), 40, 192), np.float32)
    for k, row in enumerate(picked):
        with np.load(root / row["file"]) as npz:
            frames = np.asarray(npz["pressure"], np.float64)[:40]
        grid = resample_grid(frames).reshape(len(frames), -1)  # 19 x 27 counts -> the canonical 12 x 12
        windows[k, :len(frames), :144] = np.clip(grid / 255.0, 0.0, 1.0)  # full scale, as import --pressure-full-scale 255
    same_channels(windows[..., :144])
    model = global_model(3)
    assert_same(model.infer(windows, rng=np.random.default_rng(6), backend="numpy"),
                model.infer(windows, rng=np.random.default_rng(6), backend="numba"))


def test_the_exact_sums_are_the_pairwise_sums_where_they_apply() -> None:
    # normalised pressure (0, or 2^-19 .. 1): every order of adding gives numpy's bits, so the
    # kernel's reordered (vectorised) sums are used there; here against its numpy-order sums
    from etouch_tools.snn import lif_numba_kernels as k

    rng = np.random.default_rng(8)
    acc = np.empty((3, 8))
    x = rng.random((300, 192), dtype=np.float32) * (rng.random((300, 192)) < 0.6)
    x[:100] = np.maximum(x[:100], np.float32(k.EXACT_FLOOR)) * (x[:100] > 0)  # values at the floor
    x[100:110, :144] = 1.0
    for row in x:
        assert k.exact_sums(row, 144) == k.pressure_sums(row, 144, acc)
    assert k.EXACT_FLOOR == 2.0**-19  # 12 x 12: 144 * 11 < 2^11, so multiples of 2^-42 stay exact
