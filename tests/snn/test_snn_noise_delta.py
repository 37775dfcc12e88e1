"""ON/OFF thresholds fitted to a pad's noise (TrainConfig.delta_noise_z, the `noisy-pad` recipe):
a quiet pad keeps the configured threshold, a noisy one gets z x its step-change noise, and the
fitted threshold is what the written model encodes with."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.learn.recipes import recipe_config
from etouch_tools.learn.training import TrainConfig, train
from etouch_tools.snn import load_model
from etouch_tools.snn.encode import noise_delta_threshold, step_change_noise


def test_a_quiet_pad_keeps_the_configured_threshold() -> None:
    x = np.zeros((200, 144), np.float32)
    x[50:60, 10:14] = 0.6  # one touch: few taxels change, the median change stays 0
    assert step_change_noise([x]) == 0.0
    assert noise_delta_threshold([x], z=3.0, floor=0.05) == 0.05


def test_a_noisy_pad_gets_z_times_its_noise() -> None:
    rng = np.random.default_rng(0)
    x = np.clip(0.3 + rng.normal(0.0, 0.04, (400, 144)), 0, 1).astype(np.float32)
    x[100:140, :20] += 0.4  # touch on a few taxels does not move the robust estimate much
    noise = step_change_noise([x[:200], x[200:]])
    assert noise == pytest.approx(0.04 * np.sqrt(2), rel=0.08)  # the std of a difference of two noisy steps
    assert noise_delta_threshold([x], z=3.0, floor=0.05) == pytest.approx(3 * noise, rel=0.05)
    assert noise_delta_threshold([x], z=100.0, floor=0.05) == 0.95  # a change of the whole scale still fires


def test_the_recipe_and_the_default() -> None:
    assert TrainConfig().delta_noise_z == 0.0  # train's defaults unchanged
    cfg = recipe_config("noisy-pad")
    assert (cfg.delta_noise_z, cfg.flip_prob, cfg.max_shift_taxels, cfg.encoder) == (3.0, 0.0, 0, "rate+delta")
    assert recipe_config("noisy-pad-global").encoder == "rate+delta+global"


def _noisy_dataset(root: Path) -> Path:
    from etouch_tools import wellknown as wk
    from etouch_tools.session.model import SkinLayout
    from conftest import make_block, write_session

    layout = SkinLayout.canonical()
    rows = ["file,label,subject,split"]
    (root / "sessions").mkdir(parents=True)
    for k in range(12):
        block = make_block(1000, layout=layout, seed=k)  # iid gamma noise on every taxel, 5 s at 200 Hz
        write_session(root / "sessions" / f"s{k}.mcap", block, layout=layout)
        rows.append(f"sessions/s{k}.mcap,{wk.EMOTIONS[k % 4]},p{k % 2},{'val' if k >= 8 else 'train'}")
    (root / "manifest.csv").write_text("\n".join(rows) + "\n")
    return root


@pytest.mark.slow
def test_train_fits_the_threshold_and_the_model_encodes_with_it(tmp_path: Path) -> None:
    data = _noisy_dataset(tmp_path / "data")
    base = {"epochs": 1, "split": "manifest", "seed": 1}
    plain, _ = train(data, TrainConfig(**base), out_dir=tmp_path / "plain")
    fitted, _ = train(data, TrainConfig(**base, delta_noise_z=3.0), out_dir=tmp_path / "fitted")
    assert plain.delta_threshold == 0.05
    assert 0.1 < fitted.delta_threshold < 0.95  # the noise sets it, not the configured 0.05
    card = json.loads((tmp_path / "fitted" / "model.json").read_text())
    assert card["encoder"]["delta_threshold"] == fitted.delta_threshold
    assert card["encoder"]["delta_threshold_fit"]["z"] == 3.0
    assert card["training"]["config"]["delta_noise_z"] == 3.0
    assert load_model(tmp_path / "fitted").delta_threshold == fitted.delta_threshold  # classify reads the fitted one
    assert "delta_threshold_fit" not in json.loads((tmp_path / "plain" / "model.json").read_text())["encoder"]


@pytest.mark.slow
def test_on_the_quiet_synthetic_skin_the_fit_changes_nothing(tmp_path: Path) -> None:
    from etouch_tools.synth.dataset import write_dataset

    data = tmp_path / "data"
    write_dataset(data, seed=5, per_class=6, subjects=4)
    base = {"epochs": 1, "seed": 2}
    plain, _ = train(data, TrainConfig(**base), out_dir=tmp_path / "plain")
    fitted, _ = train(data, TrainConfig(**base, delta_noise_z=3.0), out_dir=tmp_path / "fitted")
    assert fitted.delta_threshold == plain.delta_threshold == 0.05  # the synthetic skin's noise is far below it
    assert fitted.weights_sha256 == plain.weights_sha256  # bit for bit the model train's defaults give
