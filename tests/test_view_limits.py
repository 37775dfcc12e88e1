"""Views of hostile sessions stay bounded: 10^5 distinct truth labels or label-map classes are a
lane of 64 states and a note (was: killed at 120 s), a raster claiming 2^28 steps or 2^24 neurons
is skipped with a note before it is unpacked (was: 2-4.5 GB)."""

from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.session import codec
from etouch_tools.session.model import SkinLayout, TouchLabel
from etouch_tools.session.writer import SessionWriter, session_metadata
from etouch_tools.view import entities as ent
from tests.conftest import make_block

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
            "from etouch_tools.cli import main; sys.argv = ['etouch-tools', 'view', %r, '--save', %r]; main()") % (cap, cap, str(path), str(out))
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert time.monotonic() - started < 120
    peak_mib = max(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, before) / 1024
    return proc, peak_mib


def test_cap_states_folds_the_rest_into_one() -> None:
    values = [f"c{i}" for i in range(200)] * 2
    capped, shown, folded = ent.cap_states(values, values)
    assert folded == 136 and len(shown) == ent.MAX_LANE_STATES + 1 and shown[-1] == ent.OTHER_STATE
    assert capped[:64] == values[:64] and set(capped[64:200]) == {ent.OTHER_STATE}
    assert ent.cap_states(["a", "b"], ["a", "b"]) == (["a", "b"], ["a", "b"], 0)


def test_class_colors_are_linear_in_the_names() -> None:
    names = [f"c{i}" for i in range(200_000)]
    started = time.monotonic()
    colors = ent.ClassColors(names)
    order = colors.order(set(names[::-1]))
    assert order == names and time.monotonic() - started < 5  # was quadratic: hours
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
    assert peak_mib < 1024


@pytest.mark.parametrize(("steps", "neurons"), [(1 << 28, 1), (1, 1 << 24), (1 << 23, 1)])
def test_an_oversized_raster_is_skipped_with_a_note(tmp_path: Path, steps: int, neurons: int) -> None:
    path = _session(tmp_path / "raster.mcap", rasters=[(steps, neurons), (40, 192)])
    proc, peak_mib = _view(path, tmp_path / "raster.rrd")
    assert proc.returncode == 0, proc.stderr
    assert "1 input raster(s) larger than the view shows" in proc.stdout + proc.stderr
    assert peak_mib < 1024  # the 32 MiB packed message is read; nothing the size it claims is made
