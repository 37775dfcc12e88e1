"""Views of hostile sessions stay bounded: 10^5 distinct truth labels or label-map classes are a
lane of 64 states and a note (was: killed at 120 s), a raster claiming 2^28 steps or 2^24 neurons
is skipped with a note before it is unpacked (was: 2-4.5 GB)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from etouch_tools import wellknown as wk
from etouch_tools.session import codec
from etouch_tools.session.model import SkinLayout, TouchLabel
from etouch_tools.session.writer import SessionWriter, session_metadata
from etouch_tools.view import entities as ent
from tests.conftest import make_block
from tests.peak_rss import RUNNER, split_peak

N_LABELS = 100_000


def _session(path: Path, *, labels=(), label_map=None, rasters=()) -> Path:
    layout = SkinLayout.canonical()
    block = make_block(400)
    with SessionWriter(path) as w:
        w.write_metadata("session", session_metadata(session_id=path.stem, source="test", layout=layout, seed=0))
        w.write_metadata(wk.METADATA_LABEL_MAP, label_map or wk.LABEL_MAP)
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        for label in labels:
            w.write_label(label)
        for steps, neurons in rasters:
            start = int(block.log_time_ns[0])
            packed = bytes((steps * neurons + 7) // 8)
            w.write_raw(wk.TOPIC_INPUT_SPIKES, codec.encode_spike_raster(
                stamp_ns=start, frame_id="skin", layer="input", window_start_ns=start, window_end_ns=start + steps,
                step_ns=1, step_count=steps, neuron_count=neurons, spike_count=0, spikes_packed=packed), log_time_ns=start)
        w.write_frames(block)
    return path


def _view(path: Path, out: Path, *, address_space_gib: float = 8.0) -> tuple[subprocess.CompletedProcess, float]:
    """`view --save` in a child under an address-space cap; (result, peak RSS MiB of the child)."""
    cap = int(address_space_gib * (1 << 30))
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (%d, %d)); "
            "sys.argv = ['-c', 'view', %r, '--save', %r]; exec(%r)") % (cap, cap, str(path), str(out), RUNNER)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)  # a hang fails here
    proc.stderr, peak_mib = split_peak(proc.stderr)  # measured in the child (tests/peak_rss.py)
    return proc, peak_mib


def test_cap_states_folds_the_rest_into_one() -> None:
    values = [f"c{i}" for i in range(200)] * 2
    capped, shown, folded = ent.cap_states(values, values)
    assert folded == 136 and len(shown) == ent.MAX_LANE_STATES + 1 and shown[-1] == ent.OTHER_STATE
    assert capped[:64] == values[:64] and set(capped[64:200]) == {ent.OTHER_STATE}
    assert ent.cap_states(["a", "b"], ["a", "b"]) == (["a", "b"], ["a", "b"], 0)


def test_class_colors_are_linear_in_the_names() -> None:
    names = [f"c{i}" for i in range(200_000)]
    with _fails_after_s(120):  # a hang guard, not a speed claim: the quadratic version took hours here
        colors = ent.ClassColors(names)
        order = colors.order(set(names[::-1]))
    assert order == names
    assert colors.color("c16") == ent.CLASS_COLORS[0] and colors.color("stress") == ent.EMOTION_COLORS["stress"]


@pytest.mark.slow
def test_a_hundred_thousand_truth_labels_and_classes_view_in_bounded_time(tmp_path: Path) -> None:
    start = make_block(1).log_time_ns[0]
    labels = [TouchLabel(f"label-{i}", int(start) + i * 10_000, int(start) + i * 10_000 + 5_000) for i in range(N_LABELS)]
    path = _session(tmp_path / "many.mcap", labels=labels, label_map={str(i): f"class-{i}" for i in range(N_LABELS)})
    proc, peak_mib = _view(path, tmp_path / "many.rrd")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and (tmp_path / "many.rrd").stat().st_size > 0
    assert f"truth: {N_LABELS} distinct labels; the lane shows 64" in proc.stdout + proc.stderr
    assert f"label map: {N_LABELS} classes" in proc.stdout + proc.stderr
    assert f"metadata label_map: {N_LABELS} keys" in proc.stdout + proc.stderr
    assert peak_mib < 600  # measured 340 MiB (and 9 s; was: killed at 150 s)


@pytest.mark.parametrize(("steps", "neurons"), [(1 << 28, 1), (1, 1 << 24), (1 << 23, 1)])
@pytest.mark.slow
def test_an_oversized_raster_is_skipped_with_a_note(tmp_path: Path, steps: int, neurons: int) -> None:
    path = _session(tmp_path / "raster.mcap", rasters=[(steps, neurons), (40, 192)])
    proc, peak_mib = _view(path, tmp_path / "raster.rrd")
    assert proc.returncode == 0, proc.stderr
    assert "1 input raster(s) larger than the view shows" in proc.stdout + proc.stderr
    assert peak_mib < 1024  # the 32 MiB packed message is read; nothing the size it claims is made


def test_truth_labels_and_metadata_keys_are_capped_with_notes(tmp_path: Path, monkeypatch) -> None:
    from etouch_tools.view import export
    from etouch_tools.view.info import MAX_INFO_KEYS

    monkeypatch.setattr(export, "MAX_TRUTH_LABELS", 50)
    monkeypatch.setattr(export, "MAX_PROPERTY_KEYS", 20)
    start = int(make_block(1).log_time_ns[0])
    labels = [TouchLabel("comfort" if i % 2 else "stress", start + i * 10_000_000, start + i * 10_000_000 + 5_000_000)
              for i in range(80)]
    path = _session(tmp_path / "s.mcap", labels=labels, label_map={str(i): f"c{i}" for i in range(300)})
    report = export.export_rrd(path, tmp_path / "s.rrd")
    assert report.truth_labels == 50
    assert any("more than 50 labels" in n for n in report.capped)
    assert any("metadata label_map: 300 keys" in n for n in report.capped)
    assert any("label map: 300 classes" in n for n in report.capped)
    from etouch_tools.view.info import info_markdown
    from etouch_tools.view.plan import _plan
    from etouch_tools.session.reader import SessionReader

    with SessionReader(path) as reader:
        text = info_markdown(path, _plan(reader), report)
    assert f"... and {300 - MAX_INFO_KEYS} more" in text and text.count("\n- ") < MAX_INFO_KEYS + 40


def test_deep_json_in_metadata_does_not_break_the_info_panel() -> None:
    from etouch_tools.view.info import _short

    deep = "[" * 50_000 + "]" * 50_000
    assert _short(deep).endswith("…")  # shown cut, not parsed into a RecursionError
    assert _short("[" * 5000 + "]" * 5000).endswith("…")  # parsed within the bounds: too deep, shown as text
    assert _short('{"a": [1, 2]}') == '{"a":[1,2]}'


@contextlib.contextmanager
def _fails_after_s(seconds: int) -> Iterator[None]:
    """Fail the test (instead of hanging the suite) when the block runs longer than `seconds`."""
    def fail(signum: int, frame: object) -> None:
        pytest.fail(f"still running after {seconds} s")
    previous = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
