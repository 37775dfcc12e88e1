"""The compiled sparse path (snn/lif_numba.py) against the numpy path, bit for bit: the same input
spikes, hidden and output spikes, counts, probabilities, unsure flags and generator state, on the
shipped model, on random models of other sizes and input counts, and on odd inputs."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from etouch_tools.snn import lif, lif_numba
from etouch_tools.snn.decision import Decision
from etouch_tools.snn.model import SNNModel, load_model
from etouch_tools.snn.network import SpikingNet
from tests.snn.test_snn_encode import DELTA, delta_model
from tests.snn.test_snn_lif import test_card

pytestmark = pytest.mark.skipif(not lif_numba.available(), reason="numba is not installed")
FIELDS = ("input_spikes", "hidden_spikes", "output_spikes", "output_counts", "probabilities", "unsure")


def assert_same(a, b) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def state(rng: np.random.Generator) -> tuple:
    s = rng.bit_generator.state
    return s["state"], s.get("has_uint32"), s.get("uinteger") if s.get("has_uint32") else None


def windows_for(model: SNNModel, n: int, seed: int) -> np.ndarray:
    # sparse like real touch: mostly rest, a few taxels pressed, the other modalities low
    rng = np.random.default_rng(seed)
    x = rng.random((n, model.steps_per_window, 192), dtype=np.float32) * rng.choice([0.0, 0.1, 0.9], (n, 1, 192)).astype(np.float32)
    return x


def random_model(seed: int, *, classes: int, encoder: dict | None = None, gain: float = 3.0) -> SNNModel:
    torch.manual_seed(seed)
    kind = (encoder or {}).get("kind", "rate")
    net = SpikingNet(n_in=480 if kind == "rate+delta" else 192, n_out=classes)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    names = ["stress", "neutral", "comfort", "affection"][:classes] if classes <= 4 else [f"c{k}" for k in range(classes)]
    return SNNModel(net.arrays(), test_card(class_names=names, encoder=encoder or {"seed": 7}))


def test_shipped_model_batch_one_equals_the_numpy_path() -> None:
    from etouch_tools.bench import sample_windows

    model = load_model(None)
    assert model.n_inputs == 480
    windows = np.concatenate([sample_windows(model), windows_for(model, 6, 1)])
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    fired = 0
    for k in range(len(windows)):  # one generator across calls, as classify uses it
        one = windows[k:k + 1]
        ref = model.infer(one, rng=a, backend="numpy")
        assert_same(ref, model.infer(one, rng=b, backend="numba"))
        assert state(a) == state(b)
        fired += int(ref.output_counts.sum())
    assert fired > 0


def test_shipped_model_batches_equal_the_numpy_path() -> None:
    model = load_model(None)
    windows = windows_for(model, 9, 2)
    ref = model.infer(windows, rng=np.random.default_rng(3), backend="numpy")
    got = model.infer(windows, rng=np.random.default_rng(3), backend="auto")
    assert ref.hidden_spikes.any() and ref.input_spikes[..., 192:].any()
    assert_same(ref, got)
    # and every row of a batch is what that window gives alone (the batch-1 lookup of the decision)
    rng = np.random.default_rng(3)
    alone = [model.infer(windows[k:k + 1], rng=rng) for k in range(len(windows))]
    np.testing.assert_array_equal(np.concatenate([r.probabilities for r in alone]), got.probabilities)


@pytest.mark.parametrize("classes, encoder, gain", [(2, None, 3.0), (4, DELTA, 8.0), (7, DELTA, 1.0), (16, None, 5.0)])
def test_random_models_equal_the_numpy_path(classes: int, encoder: dict | None, gain: float) -> None:
    model = random_model(classes, classes=classes, encoder=encoder, gain=gain)
    windows = np.random.default_rng(classes).random((5, 40, 192), dtype=np.float32)
    ref = model.infer(windows, rng=np.random.default_rng(4), backend="numpy")
    assert ref.hidden_spikes.any() and not ref.hidden_spikes.all() and ref.output_spikes.any()
    assert_same(ref, model.infer(windows, rng=np.random.default_rng(4), backend="numba"))
    for k in range(2):
        assert_same(model.infer(windows[k:k + 1], rng=np.random.default_rng(k), backend="numpy"),
                    model.infer(windows[k:k + 1], rng=np.random.default_rng(k), backend="numba"))


@pytest.mark.parametrize("n_in, n_hid, n_out", [(1, 1, 1), (7, 5, 3), (13, 33, 2), (192, 128, 4), (481, 128, 9), (1000, 64, 4)])
def test_network_of_any_size_equals_the_numpy_scan(n_in: int, n_hid: int, n_out: int) -> None:
    rng = np.random.default_rng(n_in + n_hid)
    w1 = lif.quantise(rng.normal(0, 1.5 / np.sqrt(n_in * 0.2), (n_in, n_hid)))
    b1 = lif.quantise(rng.normal(0.1, 0.3, n_hid))
    w2 = lif.quantise(rng.normal(0, 1.0, (n_hid, n_out)))
    b2 = lif.quantise(rng.normal(0.2, 0.3, n_out))
    spikes = rng.random((3, 17, n_in)) < rng.choice([0.02, 0.2, 0.6], (3, 1, n_in))
    hidden, out, counts = lif_numba.network(spikes, lif_numba.units(w1), lif_numba.units(b1), w2, b2, beta=lif.BETA,
                                            threshold=lif.THRESHOLD)
    ref_h, ref_o = lif.network_numpy(spikes.transpose(1, 0, 2), w1, b1, w2, b2)
    assert ref_h.any() and (n_hid < 8 or not ref_h.all())
    np.testing.assert_array_equal(hidden, ref_h.transpose(1, 0, 2))
    np.testing.assert_array_equal(out, ref_o.transpose(1, 0, 2))
    np.testing.assert_array_equal(counts, ref_o.sum(axis=0, dtype=np.int32))


def test_odd_input_arrays_read_as_the_numpy_path_reads_them() -> None:
    model = random_model(5, classes=4, encoder=DELTA)
    spikes = model.infer(np.random.default_rng(6).random((4, 40, 192), dtype=np.float32), backend="numpy").input_spikes
    ref = model.run_spikes(spikes, backend="numpy")
    big = np.zeros((5, 40, 480), bool)
    big[1:] = spikes
    cases = {
        "offset by one window": big[1:],  # a view not aligned to 8 bytes of the buffer... of its own start
        "not contiguous": np.asfortranarray(spikes),
        "odd byte offset": np.frombuffer(b"\0" + spikes.tobytes(), np.bool_, offset=1).reshape(spikes.shape),
        "bytes other than 0/1": (spikes.view(np.uint8) * np.uint8(2)).view(np.bool_),
    }
    for name, x in cases.items():
        for a, b in zip(ref, model.run_spikes(x, backend="numba")):
            np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("make", [lambda: np.random.Generator(np.random.MT19937(5)),
                                  lambda: np.random.Generator(np.random.Philox(5)),
                                  lambda: np.random.default_rng(5)])
def test_any_generator_and_a_buffered_half_word_give_the_same_draws(make) -> None:
    model = load_model(None)
    windows = windows_for(model, 1, 7)
    a, b = make(), make()
    a.random(1, dtype=np.float32)  # PCG64 now holds half a word for the next float32 draw
    b.random(1, dtype=np.float32)
    for _ in range(3):
        assert_same(model.infer(windows, rng=a, backend="numpy"), model.infer(windows, rng=b, backend="numba"))
        # the generators stand at the same point: their next draws agree (5: odd, so PCG64 is left holding half a word)
        np.testing.assert_array_equal(a.random(5, dtype=np.float32), b.random(5, dtype=np.float32))


def test_weight_units_are_exact_and_refuse_unquantised_weights() -> None:
    w = lif.quantise(np.random.default_rng(14).normal(0, 3, (20, 6)))
    u = lif_numba.units(w)
    assert u.dtype == np.int16 and lif_numba.units(w[0]).dtype == np.int32
    np.testing.assert_array_equal(u.astype(np.float64) / 4096, w.astype(np.float64))
    with pytest.raises(ValueError, match="not quantised"):
        lif_numba.units(w + np.float32(1e-4))


def test_raw_word_draws_are_checked_and_used() -> None:
    assert lif_numba._raw_draws_ok()
    rng = np.random.default_rng(8)
    words = lif_numba._raw_words(rng, 6)
    assert words is not None and words.dtype == np.uint64 and len(words) == 3
    u = np.empty(6, np.float32)
    lif_numba._kernels()["uniforms_from_raw"](words, u)
    np.testing.assert_array_equal(u, np.random.default_rng(8).random(6, dtype=np.float32))
    assert lif_numba._raw_words(rng, 5) is None  # an odd count would leave half a word behind


def test_calibrated_decisions_are_looked_up_exactly() -> None:
    base = random_model(9, classes=4, encoder=DELTA)
    windows = windows_for(base, 12, 9)
    for decision in (Decision(), Decision(0.37, (0.5, -1.25, 0.5, 0.25), 0.2), Decision(4.0, None, 0.05)):
        model = base.with_decision(decision)
        rng = np.random.default_rng(10)
        ones = [model.infer(windows[k:k + 1], rng=rng) for k in range(len(windows))]
        batch = model.infer(windows, rng=np.random.default_rng(10), backend="numpy")
        np.testing.assert_array_equal(np.concatenate([r.probabilities for r in ones]), batch.probabilities)
        np.testing.assert_array_equal(np.concatenate([r.unsure for r in ones]), batch.unsure)
    again = model.infer(windows[:1], rng=np.random.default_rng(10))
    again.probabilities[:] = -1  # a caller's edit must not reach the next answer
    assert (model.infer(windows[:1], rng=np.random.default_rng(10)).probabilities >= 0).all()


def test_an_encoder_the_compiled_path_lacks_is_encoded_by_numpy(monkeypatch) -> None:
    model = delta_model()
    windows = windows_for(model, 2, 12)
    ref = model.infer(windows, rng=np.random.default_rng(13), backend="numpy")
    monkeypatch.setattr(lif_numba, "ENCODERS", ("rate",))
    assert lif_numba.encode_network(windows, np.random.default_rng(0), kind="rate+delta", n_delta=144, delta_threshold=0.05,
                                    w1_units=model._units["fc1.weight"], b1_units=model._units["fc1.bias"], w2_t=model._wt["fc2.weight"],
                                    b2=model._wt["fc2.bias"], beta=0.9, threshold=1.0) is None
    assert_same(ref, model.infer(windows, rng=np.random.default_rng(13), backend="numba"))


def test_without_numba_the_numpy_path_answers() -> None:
    code = ("import sys; sys.modules['numba'] = None\n"
            "import numpy as np\n"
            "from etouch_tools.snn import lif_numba, load_model\n"
            "m = load_model(None)\n"
            "out = m.infer(np.full((1, 40, 192), 0.3, np.float32))\n"
            "assert not lif_numba.available() and out.probabilities.shape == (1, 4)\n"
            "print(out.output_counts.tolist())\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    model = load_model(None)
    want = model.infer(np.full((1, 40, 192), 0.3, np.float32)).output_counts.tolist()
    assert done.stdout.strip() == str(want)


def test_empty_batches_and_features_outside_zero_one_read_alike() -> None:
    model = load_model(None)
    wild = np.random.default_rng(15).normal(0.5, 1.0, (2, 40, 192)).astype(np.float32)
    wild[0, 3:9] = np.nan
    for windows in (np.zeros((0, 40, 192), np.float32), wild):
        ref = model.infer(windows, rng=np.random.default_rng(16), backend="numpy")
        got = model.infer(windows, rng=np.random.default_rng(16), backend="numba")
        assert_same(ref, got)
