"""Input encoders: rate coding, ON/OFF delta events, and models that carry either."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from etouch_tools.errors import ModelError
from etouch_tools.snn import lif_numba
from etouch_tools.snn.encode import delta_encode, encode, n_inputs
from etouch_tools.snn.model import SNNModel, load_model, save_model
from etouch_tools.snn.network import SpikingNet
from tests.snn.test_snn_lif import test_card

torch.set_num_threads(1)
DELTA = {"kind": "rate+delta", "seed": 7, "delta_threshold": 0.05}


def delta_model(seed: int = 1, *, gain: float = 3.0) -> SNNModel:
    torch.manual_seed(seed)
    net = SpikingNet(n_in=n_inputs("rate+delta"))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return SNNModel(net.arrays(), test_card(encoder=DELTA))


def test_delta_events_follow_their_rule() -> None:
    # one taxel: rest, a press, a hold, a small wobble below threshold, a release
    x = np.array([0.0, 0.5, 0.5, 0.53, 0.0], np.float32).reshape(1, 5, 1)
    events = delta_encode(x, 0.05)
    assert events.shape == (1, 5, 2)
    assert events[0, :, 0].tolist() == [False, True, False, False, False]  # ON: rose by more than 0.05
    assert events[0, :, 1].tolist() == [False, False, False, False, True]  # OFF: fell by more than 0.05
    # the window starts from no touch: pressure already on at its first step is an onset
    assert delta_encode(np.full((1, 3, 1), 0.4, np.float32), 0.05)[0, :, 0].tolist() == [True, False, False]


def test_rate_delta_keeps_the_rate_code_and_appends_events() -> None:
    windows = np.random.default_rng(0).random((3, 10, 192), dtype=np.float32)
    rate = encode(windows, np.random.default_rng(5), kind="rate")
    both = encode(windows, np.random.default_rng(5), kind="rate+delta", delta_threshold=0.1)
    assert rate.shape == (3, 10, 192) and both.shape == (3, 10, 480) == (3, 10, n_inputs("rate+delta"))
    np.testing.assert_array_equal(both[..., :192], rate)  # same draws: the delta part takes none
    np.testing.assert_array_equal(both[..., 192:], delta_encode(windows[..., :144], 0.1))
    with pytest.raises(ModelError, match="unknown input encoder"):
        encode(windows, np.random.default_rng(0), kind="latency")


def test_delta_model_paths_agree_bit_for_bit() -> None:
    model = delta_model()
    assert model.n_inputs == 480 and model.arrays["fc1.weight"].shape == (128, 480)
    windows = np.random.default_rng(2).random((8, 40, 192), dtype=np.float32)
    a = model.infer(windows, rng=np.random.default_rng(3), backend="numpy")
    assert a.input_spikes.shape == (8, 40, 480) and a.input_spikes[..., 192:].any()
    assert a.hidden_spikes.any() and not a.hidden_spikes.all() and a.output_spikes.any()
    for backend in ["torch"] + (["numba"] if lif_numba.available() else []):
        b = model.infer(windows, rng=np.random.default_rng(3), backend=backend)
        np.testing.assert_array_equal(a.hidden_spikes, b.hidden_spikes)
        np.testing.assert_array_equal(a.output_spikes, b.output_spikes)


def test_delta_model_round_trips_and_rejects_mismatched_weights(tmp_path) -> None:
    model = delta_model()
    saved = save_model(tmp_path / "m", model.arrays, dict(model.card, format=None))
    loaded = load_model(saved.path)
    assert loaded.encoder_kind == "rate+delta" and loaded.delta_threshold == 0.05
    rate_arrays = SpikingNet().arrays()  # 192 inputs under a card that says 480
    with pytest.raises(ModelError, match=r"fc1.weight is \(128, 192\), expected \(128, 480\)"):
        SNNModel(rate_arrays, test_card(encoder=DELTA))
    with pytest.raises(ModelError, match="unknown input encoder 'latency'"):
        SNNModel(rate_arrays, test_card(encoder={"kind": "latency", "seed": 0}))


def test_train_refuses_an_unknown_encoder_before_reading_data(tmp_path) -> None:
    from etouch_tools.learn.training import TrainConfig, train

    with pytest.raises(ModelError, match="unknown input encoder 'latency'"):
        train(tmp_path / "no-such-data", TrainConfig(encoder="latency"), out_dir=tmp_path / "m")
