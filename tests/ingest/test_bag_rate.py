"""`info` on a foreign bag gives each topic's rate by the one frame-rate rule (session/timing.py:
the median interval), named "(median)" as for sessions: a recording with a pause keeps its true
rate, where a mean over the whole span would be less than half of it (issue 21 item 8)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.ingest.bags import ForeignSource
from foreign_bags import T0_NS, write_multiarray_bag

runner = CliRunner()


def _paused_times(n: int = 400, *, period_ns: int = 10_000_000, pause_ns: int = 5_000_000_000) -> np.ndarray:
    """n messages at 100 Hz with one 5 s pause in the middle (a mean rate would say ~44 Hz)."""
    times = T0_NS + np.arange(n, dtype=np.int64) * period_ns
    times[n // 2:] += pause_ns
    return times


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.slow
def test_info_on_a_bag_shows_the_median_rate(tmp_path, storage) -> None:
    bag = tmp_path / "b"
    write_multiarray_bag(bag, n=400, rows=2, cols=2, storage=storage, times_ns=_paused_times())
    with ForeignSource(bag) as src:
        src.scan_times()
        info = src.topics["/skin/pressure"]
    assert info.rate_hz == pytest.approx(100.0, rel=1e-6)
    mean_hz = (info.count - 1) / ((info.end_ns - info.start_ns) / 1e9)
    assert mean_hz < 50  # what the mean would have said
    result = runner.invoke(app, ["info", str(bag)], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "median Hz" in result.output
    row = next(ln for ln in result.output.splitlines() if ln.startswith("/skin/pressure"))
    assert " 100.0 " in f" {row} ", row
    (desc,) = json.loads(runner.invoke(app, ["info", "--json", str(bag)]).output)
    rates = [t.get("rate_hz") for t in desc.get("topics", [])]
    assert rates and rates[0] == pytest.approx(100.0, rel=1e-6), desc.get("topics")


def test_a_topic_longer_than_one_sample_block_keeps_its_median(tmp_path) -> None:
    """More messages than one block handed to the interval sample (65,536): still the median."""
    import etouch_tools.ingest.bags as bags

    bag = tmp_path / "long"
    write_multiarray_bag(bag, n=300, rows=1, cols=1, times_ns=_paused_times(300, pause_ns=2_000_000_000))
    old = bags._TIMES_PER_SAMPLE
    bags._TIMES_PER_SAMPLE = 7  # many blocks, each joined to the last
    try:
        with ForeignSource(bag) as src:
            src.scan_times()
            assert src.topics["/skin/pressure"].rate_hz == pytest.approx(100.0, rel=1e-6)
    finally:
        bags._TIMES_PER_SAMPLE = old
