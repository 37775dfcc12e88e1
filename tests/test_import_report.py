"""The helpers of scripts/real_touch_report.py (the README's real-touch section generator)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.ingest import read_manifest
from etouch_tools.session.model import SkinLayout

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "real_touch_report.py"


@pytest.fixture(scope="module")
def report():
    spec = importlib.util.spec_from_file_location("real_touch_report", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["real_touch_report"] = module
    spec.loader.exec_module(module)
    return module


def test_balanced_accuracy_is_mean_recall(report) -> None:
    y = np.array([0, 0, 0, 0, 1, 1, 2, 3])
    pred = np.array([0, 0, 0, 1, 1, 0, 2, 0])
    # recalls 3/4, 1/2, 1, 0
    assert report.balanced_accuracy(y, pred) == pytest.approx((0.75 + 0.5 + 1.0 + 0.0) / 4)
    assert report.balanced_accuracy(y, np.zeros_like(y)) == pytest.approx(0.25)
    m = report.confusion(y, pred)
    assert m.sum() == len(y) and m[0, 0] == 3 and m[3, 0] == 1


def test_bootstrap_interval_brackets_the_score(report) -> None:
    rng = np.random.default_rng(0)
    y = rng.integers(0, 4, 200)
    pred = np.where(rng.random(200) < 0.6, y, rng.integers(0, 4, 200))
    lo, hi = report.bootstrap_interval(y, pred, seed=1, draws=300)
    assert lo < report.balanced_accuracy(y, pred) < hi


def test_replace_section_touches_only_its_section(report, tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# t\n<!-- section: a -->\nA\n<!-- /section: a -->\n"
                      "<!-- section: realtouch -->\nold\n<!-- /section: realtouch -->\ntail\n")
    report.replace_section(readme, "realtouch", "new 1\nnew 2\n")
    assert readme.read_text() == ("# t\n<!-- section: a -->\nA\n<!-- /section: a -->\n"
                                  "<!-- section: realtouch -->\nnew 1\nnew 2\n<!-- /section: realtouch -->\ntail\n")


def test_skips_without_data_and_changes_nothing(report, tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("<!-- section: realtouch -->\nold\n<!-- /section: realtouch -->\n")
    assert report.main(["--data", str(tmp_path / "absent"), "--readme", str(readme)]) == 2
    assert readme.read_text() == "<!-- section: realtouch -->\nold\n<!-- /section: realtouch -->\n"


def test_summary_features_finite_for_short_and_empty_touch(report) -> None:
    for steps in (np.zeros((1, 192)), np.zeros((40, 192)), np.random.default_rng(2).random((7, 192))):
        x = report.summary_features(steps, 0.125)
        assert x.shape == (len(report.SUMMARY_NAMES),) and np.isfinite(x).all()


def test_logistic_baseline_learns_separable_classes(report) -> None:
    rng = np.random.default_rng(3)
    y = np.repeat(np.arange(4), 30)
    x = rng.gamma(2.0, 1.0, (120, 3)) + np.eye(4)[y][:, :3] * 20.0
    assert report.balanced_accuracy(y, report.LogisticBaseline().fit(x, y).predict(x)) > 0.95


def test_fold_manifests_keep_each_date_on_one_side(report, tmp_path: Path) -> None:
    layout = SkinLayout(rows=2, cols=2, sample_rate_hz=10.0, sensor_model="x")
    dates = ["d1"] * 10 + ["d2"] * 12 + ["d3"] * 9
    sessions = [report.Session(f"s{i}.mcap", wk.EMOTIONS[i % 4], d, "g", layout, None, tmp_path / "imp" / f"s{i}.mcap")
                for i, d in enumerate(dates)]
    for held_out, train_idx, test_idx in report.grouped_folds(dates):
        fold = tmp_path / f"fold-{held_out}"
        report.fold_manifest(fold, sessions, train_idx, test_idx, seed=0)
        _, rows = read_manifest(fold / "manifest.csv")
        sides = {}
        for row in rows:
            sides.setdefault(row["subject"], set()).add("test" if row["split"] == "test" else "fit")
            assert (fold / row["file"]).resolve() == (tmp_path / "imp" / Path(row["file"]).name).resolve()
        assert all(len(s) == 1 for s in sides.values())
        assert sides[held_out] == {"test"}
        assert {r["split"] for r in rows if r["subject"] != held_out} == {"train", "val"}


def _touch_block(load_per_frame: np.ndarray, *, rate_hz: float = 10.0):
    """Frames of a 4x5 skin at rest (1.0) with one taxel carrying `load_per_frame` above rest."""
    from etouch_tools.session.model import FrameBlock

    n = len(load_per_frame)
    pressure = np.ones((n, 4, 5), np.float32)
    pressure[:, 2, 3] += load_per_frame
    return FrameBlock(np.arange(n, dtype=np.int64) * int(1e9 / rate_hz), np.arange(n, dtype=np.uint64), pressure,
                      np.zeros((n, 0), np.float32), np.zeros((n, 0), np.float32))


def test_span_from_onset_starts_in_the_touch_and_keeps_frames_exactly(report) -> None:
    load = np.array([0, 0, 0, 0.5, 3, 10, 8, 6, 0, 0, 0, 0, 0, 0, 0], np.float32)  # onset: first frame over 10 % of 10
    block = _touch_block(load)
    span = report.span_from_onset(block, 0.45)  # 10 Hz: frames at 0.4, 0.5, 0.6, 0.7, 0.8 s
    assert span.log_time_ns.tolist() == block.log_time_ns[4:9].tolist()
    np.testing.assert_array_equal(span.pressure_kpa, block.pressure_kpa[4:9])
    assert report.first_frame_load_share(span) == pytest.approx(0.3)
    assert report.first_frame_load_share(block) == 0.0


def test_span_from_onset_of_a_touchless_block_is_its_start(report) -> None:
    block = _touch_block(np.zeros(20, np.float32))
    assert report.span_from_onset(block, 0.5).log_time_ns.tolist() == block.log_time_ns[:5].tolist()
