"""Shared fixtures: small session files made with the real writer, and the shared data.

`tests/` mirrors the package: the tests of `etouch_tools/PKG/` are in `tests/PKG/`; tests of the
whole (docs, layers, packaging, hostile input across commands) sit here. Helpers several folders
use (`foreign_bags.py`, `view_sessions.py`, `nir_consumers.py`, `peak_rss.py`) sit beside this file,
which pytest puts on `sys.path`. The fast lane: `python -m pytest -m "not slow"`.

Tests that read `../shared/data` (real touch, foreign files) say so with
`@pytest.mark.shared_data("real-dev/mdethmers")` (or call `shared_data_path(...)` in a fixture):
in a clone without it they skip, naming what is missing; with `ETOUCH_REQUIRE_SHARED_DATA=1`
(as `.ci/run` sets) they fail instead, so CI always runs them.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.session.writer import SessionWriter, session_metadata

START_NS = 1_765_000_000_000_000_000

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("ETOUCH_SHARED_DATA") or REPO.parent / "shared" / "data").resolve()
REQUIRE_SHARED_DATA = os.environ.get("ETOUCH_REQUIRE_SHARED_DATA", "") not in ("", "0")


def shared_data_path(*parts: str) -> Path:
    """A path under the shared data; skips the calling test when it is absent (fails when required)."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        why = f"needs {path} (the shared data beside the checkout), which is not here"
        if REQUIRE_SHARED_DATA:
            pytest.fail(f"{why}; ETOUCH_REQUIRE_SHARED_DATA is set")
        pytest.skip(why)
    return path


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "shared_data(*subpaths): needs these paths under ../shared/data")
    config.addinivalue_line("markers", "after_others: runs after every other collected test")


@pytest.hookimpl(tryfirst=True)  # before skip marks: an empty parameter set fails too when required
def pytest_runtest_setup(item: pytest.Item) -> None:
    for marker in item.iter_markers("shared_data"):
        for sub in marker.args:
            shared_data_path(*Path(sub).parts)


# -- which tests ran in this session, and how (the docs' `covered-by` checks read it) -----------------

_OUTCOMES: dict[str, str] = {}   # test node id without parameters -> "passed" | "failed" | "skipped"
_COLLECTED: set[str] = set()


def _base_id(nodeid: str) -> str:
    return nodeid.split("[", 1)[0]


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked `after_others` run last, so they can see how the others went."""
    _COLLECTED.update(_base_id(item.nodeid) for item in items)
    late = [item for item in items if item.get_closest_marker("after_others")]
    items[:] = [item for item in items if not item.get_closest_marker("after_others")] + late


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    base, before = _base_id(report.nodeid), _OUTCOMES.get(_base_id(report.nodeid))
    if report.failed:
        _OUTCOMES[base] = "failed"
    elif report.skipped and before != "failed":
        _OUTCOMES[base] = "skipped"
    elif report.when == "call" and before is None:
        _OUTCOMES[base] = "passed"


def outcome_in_this_session(nodeid: str) -> str | None:
    """How a test (every parameter of it) went earlier in this run; None if it was not collected."""
    return _OUTCOMES.get(nodeid, "not run") if nodeid in _COLLECTED else None


def make_block(n: int, *, layout: SkinLayout | None = None, seed: int = 0, start_ns: int = START_NS) -> FrameBlock:
    """Quantised random frames (compress like ADC data) on a layout, 200 Hz."""
    layout = layout or SkinLayout.canonical()
    rng = np.random.default_rng(seed)
    period_ns = int(1e9 / layout.sample_rate_hz)
    return FrameBlock(
        start_ns + np.arange(n, dtype=np.int64) * period_ns,
        np.arange(n, dtype=np.uint64),
        np.round(rng.gamma(1.0, 4.0, (n, layout.rows, layout.cols)), 1).astype(np.float32),
        np.round(31 + rng.normal(0, 0.1, (n, layout.temperature_count)), 2).astype(np.float32),
        np.round(rng.random((n, layout.electrostatic_count)), 3).astype(np.float32),
    )


def write_session(path: Path, block: FrameBlock, *, layout: SkinLayout | None = None, labels=(), **writer_kw) -> Path:
    layout = layout or SkinLayout.canonical()
    with SessionWriter(path, **writer_kw) as w:
        w.write_metadata("session", session_metadata(session_id=path.stem, source="test", layout=layout, seed=0))
        w.write_metadata(wk.METADATA_LABEL_MAP, wk.LABEL_MAP)
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        for label in labels:
            w.write_label(label)
        w.write_frames(block)
    return path


@pytest.fixture
def session_file(tmp_path: Path) -> Path:
    block = make_block(2000)
    label = TouchLabel("comfort", int(block.log_time_ns[0]), int(block.log_time_ns[-1]) + 5_000_000, gesture="slow stroke")
    return write_session(tmp_path / "session.mcap", block, labels=[label])


def write_random_model(path: Path, *, steps_per_window: int = 40) -> Path:
    """A real model directory with seeded random weights: the mechanics do not need a trained net."""
    from etouch_tools.snn.features import Normalisation, Preprocessor
    from etouch_tools.snn.lif import BETA, THRESHOLD, quantise
    from etouch_tools.snn.model import save_model
    from etouch_tools.synth import synthesize_session

    rng = np.random.default_rng(11)
    block, _ = synthesize_session("neutral:5,stress:5", seed=1)
    raw, _ = Preprocessor(SkinLayout.canonical(), 125_000_000, 25, None).raw_features(block)
    card = {
        "model_id": "", "class_names": list(wk.EMOTIONS), "step_ns": 125_000_000, "sub_steps": 25,
        "steps_per_window": steps_per_window, "encoder": {"seed": 7}, "architecture": {"beta": BETA, "threshold": THRESHOLD},
        "normalisation": Normalisation.fit([raw]).to_json(),
    }
    arrays = {
        "fc1.weight": quantise(rng.normal(0, 0.4, (128, 192))), "fc1.bias": quantise(rng.normal(0.05, 0.05, 128)),
        "fc2.weight": quantise(rng.normal(0, 0.6, (4, 128))), "fc2.bias": quantise(np.full(4, 0.1)),
    }
    save_model(path, arrays, card)
    return path


def without_summary(data: bytes) -> bytes:
    """The same file as a writer that writes no summary section would leave it: everything up to
    DataEnd, then a footer pointing at no summary, then the magic."""
    footer = len(data) - 8 - 29
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    empty_footer = bytes([0x02]) + (20).to_bytes(8, "little") + bytes(20)
    return data[:summary_start] + empty_footer + data[-8:]


def interruptible() -> None:
    """`preexec_fn` for a child a test will Ctrl-C: a runner started in the background passes SIGINT on
    ignored, and Python keeps an ignored SIGINT ignored (nohup's rule), so restore the terminal's default."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def two_people_dataset(out: Path) -> Path:
    """Two people with 3 sessions of each class (the generator's subjects, regrouped by turn)."""
    from etouch_tools.dataset_dir import read_manifest, write_manifest
    from etouch_tools.synth.dataset import write_dataset

    write_dataset(out, seed=11, per_class=6, subjects=3, duration_s=2.0)
    manifest = out / "manifest.csv"
    columns, rows = read_manifest(manifest)
    turn: dict[str, int] = {}
    for row in rows:
        row["subject"] = f"p{turn.get(row['label'], 0) % 2}"
        turn[row["label"]] = turn.get(row["label"], 0) + 1
    write_manifest(manifest, rows, columns, overwrite=True)
    return out
