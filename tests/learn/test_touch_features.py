"""The touch features: finite on degenerate captures, right on signals whose answer is known,
scale-aware as documented, the summary baseline's 12 a named subset, the docs' table complete."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.learn import metrics, touch_features as tf

REPO = Path(__file__).resolve().parents[2]
SCALE_FREE = [n for n in tf.NAMES if not n.startswith(("load_", "peak_taxel", "pressure_at_peak", "dload_", "rise_rate",
                                                        "fall_rate", "area_"))] + ["load_skew", "load_kurtosis",
                                                                                    "load_peaks_per_s"]


def steps_of(load: np.ndarray, *, taxels: tuple[int, ...] = (50, 51, 62)) -> np.ndarray:
    """(n, 192) step features: `load` spread over a few taxels of the 12 x 12 image."""
    steps = np.zeros((len(load), 192))
    for t in taxels:
        steps[:, t] = load / len(taxels)
    return steps


def named(x: np.ndarray) -> dict[str, float]:
    return dict(zip(tf.NAMES, x, strict=True))


@pytest.mark.parametrize("steps", [np.zeros((0, 192)), np.zeros((1, 192)), np.zeros((40, 192)), np.full((6, 192), 7.0),
                                   np.random.default_rng(1).random((1, 192)) * 30, np.random.default_rng(2).random((3, 192)) * 30,
                                   steps_of(np.r_[0.0, 40.0])],
                         ids=["empty", "one zero step", "flat zero", "flat pressed", "one step", "three steps", "two steps"])
def test_finite_on_empty_flat_and_short_captures(steps: np.ndarray) -> None:
    x = tf.touch_features(steps, step_s=0.125)
    assert x.shape == (len(tf.NAMES),) and np.isfinite(x).all(), [n for n, v in named(x).items() if not np.isfinite(v)]
    if not np.any(steps):
        assert not np.any(x[1:]) and x[0] == len(steps) * 0.125  # nothing pressed: only the duration is not 0


def test_a_regular_rhythm_is_measured_at_any_step() -> None:
    """Ten presses at 1 Hz: the same frequency, peaks and rhythm at 125-ms and 25-ms steps."""
    for step_s in (0.125, 0.025):
        t = np.arange(int(round(10.0 / step_s))) * step_s
        f = named(tf.touch_features(steps_of(np.maximum(np.sin(2 * np.pi * t), 0.0) * 30.0), step_s=step_s))
        assert f["dominant_hz"] == pytest.approx(1.0, abs=0.11)
        assert f["peaks"] == 10 and f["touches"] == 10 and f["peaks_per_s"] == pytest.approx(1.0, rel=0.05)
        assert f["peak_interval_mean_s"] == pytest.approx(1.0, abs=step_s) and f["peak_interval_cv"] < 0.05
        assert f["autocorr_lag_s"] == pytest.approx(1.0, abs=step_s) and f["autocorr_peak"] > 0.8
        assert f["band_1_2hz"] + f["band_0.5_1hz"] > 0.5 and f["duration_s"] == pytest.approx(10.0)


def test_one_press_has_its_shape() -> None:
    """Rest 1 s, a linear rise over 1 s, 2 s held, a fall over 0.5 s, rest: times as built."""
    step_s = 0.05
    load = np.r_[np.zeros(20), np.linspace(0, 60, 21)[1:], np.full(40, 60.0), np.linspace(60, 0, 11)[1:], np.zeros(20)]
    f = named(tf.touch_features(steps_of(load), step_s=step_s))
    assert f["peaks"] == 1 and f["touches"] == 1 and f["peak_interval_mean_s"] == 0
    assert f["time_to_peak_s"] == pytest.approx(2.0, abs=2 * step_s)
    assert f["rise_time_s"] == pytest.approx(0.8, abs=2 * step_s)  # 10 % -> 90 % of a 1-s ramp
    assert f["above_90_s"] == pytest.approx(2.0 + 0.15, abs=3 * step_s)
    assert f["load_max"] == pytest.approx(60.0) and f["rise_rate_max"] == pytest.approx(3.0 / step_s)


def test_spread_elongation_and_centroid_path() -> None:
    """A bar is elongated, a square is not; a point moved 6 taxels has a 6-taxel path."""
    bar, square = np.zeros((4, 12, 12)), np.zeros((4, 12, 12))
    bar[:, 5, 2:10] = 20.0
    square[:, 4:7, 4:7] = 20.0
    fb, fs = (named(tf.touch_features(g.reshape(4, -1), step_s=0.125)) for g in (bar, square))
    assert fb["eccentricity_mean"] > 0.95 and fs["eccentricity_mean"] < 0.05
    assert fb["spread_mean"] > fs["spread_mean"] > 0
    moving = np.zeros((7, 12, 12))
    for k in range(7):
        moving[k, 3, 2 + k] = 20.0
    fm = named(tf.touch_features(moving.reshape(7, -1), step_s=0.5))
    assert fm["centroid_path"] == pytest.approx(6.0) and fm["centroid_speed"] == pytest.approx(2.0)
    assert fm["centroid_extent"] == pytest.approx(6.0) and fm["centroid_row"] == pytest.approx(3.0)


def test_levels_scale_with_the_units_and_shapes_do_not() -> None:
    rng = np.random.default_rng(4)
    steps = steps_of(np.abs(rng.normal(20, 10, 60)).cumsum() % 90 + 10.0)
    a, b = named(tf.touch_features(steps, step_s=0.125)), named(tf.touch_features(3.0 * steps, step_s=0.125))
    for name in ("load_mean", "load_max", "load_p90", "peak_taxel", "dload_abs_mean", "load_impulse"):
        assert b[name] == pytest.approx(3.0 * a[name])
    for name in SCALE_FREE:
        assert b[name] == pytest.approx(a[name], abs=1e-9), name


def test_the_summary_baseline_reads_its_12_named_features() -> None:
    assert len(tf.SUMMARY_FEATURES) == 12 and set(tf.SUMMARY_FEATURES) <= set(tf.NAMES)
    steps = np.random.default_rng(5).random((30, 192)) * 20
    x = tf.touch_features(steps, step_s=0.125)
    assert np.array_equal(tf.summary_features(steps, step_s=0.125), x[tf.SUMMARY_INDEX])
    # the baseline fitted on full feature rows learns what its subset separates (peak load here)
    rng = np.random.default_rng(6)
    y = np.repeat(np.arange(3), 20)
    rows = tf.feature_matrix([steps_of(np.full(10, 10.0 + 40.0 * c) + rng.random(10)) for c in y], step_s=0.125)
    assert rows.shape == (60, len(tf.NAMES))
    assert metrics.balanced_accuracy(y, metrics.baseline_predict(rows, y, rows, n_classes=3)) > 0.95


def test_metrics_keeps_no_feature_code_of_its_own() -> None:
    for name in ("summaries", "summary_features", "SUMMARY_FEATURES"):
        assert not hasattr(metrics, name), name


def test_docs_table_names_every_feature() -> None:
    text = (REPO / "docs" / "study.md").read_text()
    section = text.split("\n## Touch features\n", 1)[1].split("\n## ", 1)[0]
    documented = re.findall(r"^\| `([A-Za-z0-9_.]+)` \| (.+) \|$", section, re.M)
    assert [n for n, _ in documented] == list(tf.NAMES)
