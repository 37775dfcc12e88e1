"""The `rate+delta+global` encoder: population-coded global channels beside the taxels (issue 23)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from etouch_tools.errors import ModelError
from etouch_tools.learn import touch_features as tf
from etouch_tools.snn import encode as enc
from etouch_tools.snn.model import SNNModel, load_model, save_model
from etouch_tools.snn.network import SpikingNet
from etouch_tools.snn.series import pressure_series
from tests.snn.test_snn_lif import test_card

torch.set_num_threads(1)
KIND = "rate+delta+global"
L = enc.GLOBAL_LEVELS
CHANNELS = [f"{s}-{part}" for part in ("level", "on", "off") for s in enc.GLOBAL_SCALARS]


def channels(spikes: np.ndarray, t: int) -> dict[str, list[int]]:
    """Step t of (1, T, N_GLOBAL) global spikes -> channel -> its 8 inputs (0/1)."""
    return {name: spikes[0, t, k * L:(k + 1) * L].astype(int).tolist() for k, name in enumerate(CHANNELS)}


def press(steps: list[tuple[int, int] | None], *, size: int = 2, value: float = 1.0) -> np.ndarray:
    """(1, T, 144) normalised pressure: per step a size x size press with its top-left taxel there (None: no touch)."""
    x = np.zeros((1, len(steps), 12, 12), np.float32)
    for t, at in enumerate(steps):
        if at is not None:
            x[0, t, at[0]:at[0] + size, at[1]:at[1] + size] = value
    return x.reshape(1, len(steps), 144)


def thermometer(n_on: int) -> list[int]:
    return [1] * n_on + [0] * (L - n_on)


def place(k: int) -> list[int]:
    return [int(i == k) for i in range(L)]


def test_a_centred_press_and_its_release() -> None:
    # rest, a 4 x 4 press at full scale in the middle (16 taxels, load 16, centroid 5.5), held, released
    x = press([None, (4, 4), (4, 4), None], size=4)
    g = enc.global_encode(x)
    assert g.shape == (1, 4, enc.N_GLOBAL) == (1, 4, 120)
    assert not g[0, 0].any()  # no touch: every global input silent
    on = channels(g, 1)
    assert on["load-level"] == thermometer(5) and on["area-level"] == thermometer(5)  # 16 >= 2^0..2^4
    assert on["row-level"] == place(3) == on["col-level"]  # floor(5.5 * 8 / 12) = 3
    assert on["speed-level"] == thermometer(0)  # first step in contact: it has not moved
    assert on["load-on"] == thermometer(5) and on["area-on"] == thermometer(5) and on["load-off"] == thermometer(0)
    assert on["row-on"] == thermometer(0) == on["col-on"]  # arriving somewhere is not moving
    held = channels(g, 2)
    assert held["load-level"] == thermometer(5) and held["load-on"] == thermometer(0) == held["load-off"]
    off = channels(g, 3)
    assert off["load-off"] == thermometer(5) and off["area-off"] == thermometer(5)
    assert off["load-level"] == thermometer(0) and off["row-level"] == thermometer(0)
    assert off["row-off"] == thermometer(0)  # leaving is not moving either


def test_a_moving_press_fires_speed_and_direction() -> None:
    # a 2 x 2 press sliding right by 2 taxels a step, then one step still
    x = press([(5, 0), (5, 2), (5, 4), (5, 4)])
    ch = [channels(enc.global_encode(x), t) for t in range(4)]
    assert ch[0]["col-level"] == place(0) and ch[1]["col-level"] == place(1) and ch[2]["col-level"] == place(3)
    assert ch[1]["speed-level"] == thermometer(6)  # 2 taxels a step >= 2^k / 16 for k <= 5
    assert ch[1]["col-on"] == thermometer(6) and ch[1]["col-off"] == thermometer(0)  # moved right: column rose
    assert ch[1]["row-on"] == thermometer(0) == ch[1]["row-off"]  # row unchanged
    assert ch[1]["speed-on"] == thermometer(6) and ch[2]["speed-on"] == thermometer(0)  # steady speed: no change
    assert ch[3]["speed-level"] == thermometer(0) and ch[3]["speed-off"] == thermometer(6)  # stopped
    assert all(c["load-level"] == thermometer(3) for c in ch)  # load 4 throughout


def test_load_is_the_sum_of_normalised_pressure_not_the_area() -> None:
    light, firm = enc.global_encode(press([(0, 0)], size=4, value=0.25)), enc.global_encode(press([(0, 0)], size=4))
    assert channels(light, 0)["area-level"] == channels(firm, 0)["area-level"] == thermometer(5)  # 16 taxels both
    assert channels(light, 0)["load-level"] == thermometer(3) and channels(firm, 0)["load-level"] == thermometer(5)
    below = enc.global_encode(press([(0, 0)], size=4, value=0.9 * enc.GLOBAL_CONTACT))  # under the floor: no contact
    assert channels(below, 0)["area-level"] == thermometer(0) and channels(below, 0)["row-level"] == thermometer(0)


def test_the_encoder_appends_deterministic_global_channels_to_rate_delta() -> None:
    windows = np.random.default_rng(0).random((3, 12, 192), dtype=np.float32)
    a = enc.encode(windows, np.random.default_rng(5), kind=KIND, delta_threshold=0.1)
    b = enc.encode(windows, np.random.default_rng(99), kind=KIND, delta_threshold=0.1)
    base = enc.encode(windows, np.random.default_rng(5), kind="rate+delta", delta_threshold=0.1)
    assert a.shape == (3, 12, 600) and enc.n_inputs(KIND) == 600
    np.testing.assert_array_equal(a[..., :480], base)  # the same draws: the global part takes none
    np.testing.assert_array_equal(a[..., 480:], b[..., 480:])  # deterministic: another rate seed, the same global spikes
    np.testing.assert_array_equal(a[..., 480:], enc.global_encode(windows[..., :144]))
    assert not np.array_equal(a[..., :192], b[..., :192])


def test_touch_features_read_the_same_series() -> None:
    rng = np.random.default_rng(3)
    steps = rng.random((30, 192)) * 20 * (rng.random((30, 1)) > 0.3)
    s = pressure_series(steps[:, :144], contact=tf.CONTACT_KPA)
    f = dict(zip(tf.NAMES, tf.touch_features(steps, step_s=0.125), strict=True))
    assert f["load_mean"] == pytest.approx(s.load.mean()) and f["area_max"] == pytest.approx(s.area.max())
    weight = s.load / s.load.sum()
    assert f["centroid_col"] == pytest.approx((weight * s.col).sum())


def global_model(seed: int = 1) -> SNNModel:
    torch.manual_seed(seed)
    net = SpikingNet(n_in=enc.n_inputs(KIND))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)
    return SNNModel(net.arrays(), test_card(encoder=enc.encoder_card(KIND, seed=7, delta_threshold=0.05)))


def test_a_global_model_round_trips_and_refuses_another_code(tmp_path: Path) -> None:
    model = global_model()
    assert model.n_inputs == 600 and model.arrays["fc1.weight"].shape == (128, 600)
    saved = save_model(tmp_path / "m", model.arrays, dict(model.card, format=None))
    loaded = load_model(saved.path)
    assert loaded.encoder_kind == KIND and loaded.delta_threshold == 0.05
    windows = np.random.default_rng(2).random((2, 40, 192), dtype=np.float32)
    a = loaded.infer(windows, rng=np.random.default_rng(3), backend="numpy")
    b = loaded.infer(windows, rng=np.random.default_rng(3), backend="torch")
    assert a.input_spikes.shape == (2, 40, 600) and a.input_spikes[..., 480:].any()
    np.testing.assert_array_equal(a.output_spikes, b.output_spikes)
    card = json.loads((saved.path / "model.json").read_text())
    card["encoder"]["global"]["contact"] = 0.1
    with pytest.raises(ModelError, match="global channels .* differ from this tool's"):
        SNNModel(model.arrays, card)
    with pytest.raises(ModelError, match=r"fc1.weight is \(128, 480\), expected \(128, 600\)"):
        SNNModel(SpikingNet(n_in=480).arrays(), model.card)


def test_weights_whose_currents_could_round_are_refused() -> None:
    # 600 inputs at |w| < 8 could sum past 2^12, where float32 stops being exact on the 2^-12 grid
    arrays = global_model().arrays
    big = dict(arrays, **{"fc1.weight": np.full_like(arrays["fc1.weight"], 7.0)})
    with pytest.raises(ModelError, match="fc1's weights sum to 4200 .* under 4096"):
        SNNModel(big, global_model().card)


def test_a_global_model_exports_to_nir_with_its_encoder_in_the_metadata(tmp_path: Path) -> None:
    pytest.importorskip("nir")
    from etouch_tools.export.nir import export_nir

    summary = export_nir(global_model(), tmp_path / "m.nir")
    assert summary.layers[0] == (600, 128)
    import nir

    meta = json.loads(nir.read(str(tmp_path / "m.nir")).metadata["encoder"])
    assert meta["kind"] == KIND and meta["global"]["levels"] == L


@pytest.mark.slow
def test_a_model_trained_with_it_loads_and_classifies_a_file(tmp_path: Path) -> None:
    from etouch_tools.api import classify_file
    from etouch_tools.learn.recipes import recipe_config
    from etouch_tools.learn.training import train
    from etouch_tools.synth.dataset import write_dataset

    data = tmp_path / "data"
    write_dataset(data, seed=5, per_class=4, subjects=3, duration_s=3.0)
    model, _ = train(data, recipe_config("global", epochs=1, seed=0), out_dir=tmp_path / "model")
    card = json.loads((tmp_path / "model" / "model.json").read_text())
    assert card["encoder"]["kind"] == KIND and card["architecture"]["inputs"] == 600 and "480-599" in card["inputs"]
    assert card["training"]["config"]["encoder"] == KIND
    loaded = load_model(tmp_path / "model")
    session = sorted((data / "sessions").glob("*.mcap"))[0]
    report = classify_file(session, tmp_path / "out.etouch.mcap", model=loaded)
    assert report.ok and report.windows > 0 and report.dominant_class in loaded.class_names



@pytest.mark.slow
def test_calibrate_and_adapt_keep_the_global_encoder(tmp_path: Path) -> None:
    from etouch_tools.learn.adapt import adapt
    from etouch_tools.learn.evaluation import calibrate
    from etouch_tools.learn.recipes import recipe_config
    from etouch_tools.learn.training import train
    from etouch_tools.synth.dataset import write_dataset

    data = tmp_path / "data"
    write_dataset(data, seed=6, per_class=4, subjects=3, duration_s=3.0)
    train(data, recipe_config("global", epochs=1, seed=0), out_dir=tmp_path / "model")
    base = load_model(tmp_path / "model")
    calibrated, _ = calibrate(base, data, split="val", seed=0)
    assert calibrated.encoder_kind == KIND and calibrated.card["encoder"] == base.card["encoder"]
    with (data / "manifest.csv").open(newline="") as fh:
        subject = sorted({row["subject"] for row in csv.DictReader(fh)})[0]
    new, _ = adapt(base, data, shots_per_class=1, seed=0, subject=subject, out_dir=tmp_path / "adapted", epochs=1)
    assert new.encoder_kind == KIND and new.n_inputs == 600
    np.testing.assert_array_equal(new.arrays["fc1.weight"], base.arrays["fc1.weight"])  # the hidden layer kept
