"""The helpers of scripts/real_touch_report.py (the generator of docs/real-touch.md) and the package metrics it uses."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.learn import metrics

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def _load(name: str):
    sys.path.insert(0, str(SCRIPTS))
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def report():
    return _load("real_touch_report")


@pytest.fixture(scope="module")
def zero_shot():
    return _load("real_touch_zero_shot")


@pytest.fixture(scope="module")
def page():
    return _load("real_touch_page")


def test_balanced_accuracy_is_mean_recall() -> None:
    y = np.array([0, 0, 0, 0, 1, 1, 2, 3])
    pred = np.array([0, 0, 0, 1, 1, 0, 2, 0])
    # recalls 3/4, 1/2, 1, 0
    assert metrics.balanced_accuracy(y, pred) == pytest.approx((0.75 + 0.5 + 1.0 + 0.0) / 4)
    assert metrics.balanced_accuracy(y, np.zeros_like(y)) == pytest.approx(0.25)
    m = metrics.confusion(y, pred)
    assert m.sum() == len(y) and m[0, 0] == 3 and m[3, 0] == 1


def test_bootstrap_interval_brackets_the_score() -> None:
    rng = np.random.default_rng(0)
    y = rng.integers(0, 4, 200)
    pred = np.where(rng.random(200) < 0.6, y, rng.integers(0, 4, 200))
    lo, hi = metrics.bootstrap_interval(y, pred, seed=1, draws=300)
    assert lo < metrics.balanced_accuracy(y, pred) < hi


def test_replace_section_touches_only_its_section(page, tmp_path: Path) -> None:
    doc = tmp_path / "real-touch.md"
    doc.write_text("# t\n<!-- section: a -->\nA\n<!-- /section: a -->\n"
                   "<!-- section: realtouch -->\nold\n<!-- /section: realtouch -->\ntail\n")
    page.replace_section(doc, "realtouch", "new 1\nnew 2\n")
    assert doc.read_text() == ("# t\n<!-- section: a -->\nA\n<!-- /section: a -->\n"
                               "<!-- section: realtouch -->\nnew 1\nnew 2\n<!-- /section: realtouch -->\ntail\n")


def test_replace_section_creates_the_page_and_refuses_one_without_markers(page, tmp_path: Path) -> None:
    doc = tmp_path / "docs" / "real-touch.md"
    page.replace_section(doc, "realtouch", "body")
    assert doc.read_text() == "# Real touch\n\n<!-- section: realtouch -->\nbody\n<!-- /section: realtouch -->\n"
    doc.write_text("hand-written\n")
    with pytest.raises(SystemExit):
        page.replace_section(doc, "realtouch", "body")
    assert doc.read_text() == "hand-written\n"


def test_skips_without_data_and_changes_nothing(report, tmp_path: Path) -> None:
    doc = tmp_path / "real-touch.md"
    doc.write_text("<!-- section: realtouch -->\nold\n<!-- /section: realtouch -->\n")
    assert report.main(["--data", str(tmp_path / "absent"), "--page", str(doc)]) == 2
    assert doc.read_text() == "<!-- section: realtouch -->\nold\n<!-- /section: realtouch -->\n"


def test_summary_features_finite_for_short_and_empty_touch() -> None:
    from etouch_tools.learn import touch_features

    for steps in (np.zeros((1, 192)), np.zeros((40, 192)), np.random.default_rng(2).random((7, 192))):
        x = touch_features.summary_features(steps, step_s=0.125)
        assert x.shape == (len(touch_features.SUMMARY_FEATURES),) and np.isfinite(x).all()


def test_logistic_baseline_learns_separable_classes() -> None:
    rng = np.random.default_rng(3)
    y = np.repeat(np.arange(4), 30)
    x = rng.gamma(2.0, 1.0, (120, 3)) + np.eye(4)[y][:, :3] * 20.0
    assert metrics.balanced_accuracy(y, metrics.LogisticBaseline().fit(x, y).predict(x)) > 0.95


def test_the_scripts_keep_no_metric_or_baseline_of_their_own() -> None:
    for path in SCRIPTS.glob("real_touch_*.py"):
        text = path.read_text()
        for name in ("def balanced_accuracy", "def bootstrap_interval", "def confusion(", "class LogisticBaseline",
                     "def summary_features"):
            assert name not in text, f"{path.name} defines {name}"


def _touch_block(load_per_frame: np.ndarray, *, rate_hz: float = 10.0):
    """Frames of a 4x5 skin at rest (1.0) with one taxel carrying `load_per_frame` above rest."""
    from etouch_tools.session.model import FrameBlock

    n = len(load_per_frame)
    pressure = np.ones((n, 4, 5), np.float32)
    pressure[:, 2, 3] += load_per_frame
    return FrameBlock(np.arange(n, dtype=np.int64) * int(1e9 / rate_hz), np.arange(n, dtype=np.uint64), pressure,
                      np.zeros((n, 0), np.float32), np.zeros((n, 0), np.float32))


def test_span_from_onset_starts_in_the_touch_and_keeps_frames_exactly(zero_shot) -> None:
    load = np.array([0, 0, 0, 0.5, 3, 10, 8, 6, 0, 0, 0, 0, 0, 0, 0], np.float32)  # onset: first frame over 10 % of 10
    block = _touch_block(load)
    span = zero_shot.span_from_onset(block, 0.45)  # 10 Hz: frames at 0.4, 0.5, 0.6, 0.7, 0.8 s
    assert span.log_time_ns.tolist() == block.log_time_ns[4:9].tolist()
    np.testing.assert_array_equal(span.pressure_kpa, block.pressure_kpa[4:9])
    assert zero_shot.first_frame_load_share(span) == pytest.approx(0.3)
    assert zero_shot.first_frame_load_share(block) == 0.0


def test_span_from_onset_of_a_touchless_block_is_its_start(zero_shot) -> None:
    block = _touch_block(np.zeros(20, np.float32))
    assert zero_shot.span_from_onset(block, 0.5).log_time_ns.tolist() == block.log_time_ns[:5].tolist()
