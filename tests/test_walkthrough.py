"""docs/walkthrough.md end to end: every `run` block of the page, in order, in one directory, then
the block the page leaves to this test (`view --screenshot`, which needs the Vulkan renderer).

`tests/test_docs.py` runs the same `run` blocks; this test adds the screenshot on what they made,
and checks that what they made is what the page says: bags that `import` reads, a gesture model,
decisions with the behaviour map's responses and Tuesday's truth, and a PNG of the whole view.
"""

from __future__ import annotations

import csv
import io
import subprocess
import sys
from pathlib import Path

import pytest
from test_docs import COVERED, RUN, _env, parse_blocks

from etouch_tools.snn import load_model
from etouch_tools.view.screenshot import image_stats

PAGE = Path(__file__).resolve().parents[1] / "docs" / "walkthrough.md"
RESPONSES = {"look_at_touch", "lean_in", "pat_back", "hold_still"}


def _run(block, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    argv = ["bash", "-c", "set -euo pipefail\n" + block.body] if block.lang == "bash" else [sys.executable, "-c", block.body]
    done = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert "Traceback" not in done.stderr, f"{block.where}\n{done.stderr[-3000:]}"
    return done


@pytest.mark.slow
def test_the_walkthrough_ends_in_a_screenshot(tmp_path):
    blocks = parse_blocks(PAGE)
    env = _env()
    outputs = {}
    for block in (b for b in blocks if b.marker == RUN):
        done = _run(block, tmp_path, env)
        assert done.returncode == 0, f"{block.where} exited {done.returncode}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
        outputs[block.line] = done

    # What the steps made is what the page says they make.
    log = "".join(d.stdout + d.stderr for d in outputs.values())
    assert "ros2 bag, not an etouch session: 1 topic, 19200 messages" in log
    assert "etouch-tools import monday -o OUT_DIR --topic /forearm/pressure" in log  # info prints the command
    assert "labelled 48 segment(s)" in log and "48 segment(s) (pat 16, stroke 16, tap 16) -> gestures" in log
    assert "uncalibrated" not in log  # imported in kPa: dataset has nothing to warn about
    assert "sessions: train 33, val 6, test 9" in log and "equal class probabilities" not in log  # it learnt
    model = load_model(tmp_path / "gesture-model")
    assert model.class_names == ("pat", "stroke", "tap") and model.modalities == (False, False)
    with open(tmp_path / "tuesday-decisions.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {"p_pat", "p_stroke", "p_tap", "estimate", "response", "truth"} <= set(rows[0])
    labelled = [r for r in rows if r["truth"]]
    assert {r["truth"] for r in labelled} == {"pat", "stroke", "tap"}
    assert {r["response"] for r in rows} <= RESPONSES and len({r["response"] for r in rows} - {"hold_still"}) >= 2
    agreement = sum(r["estimate"] == r["truth"] for r in labelled) / len(labelled)
    assert agreement > 1 / 3, f"the toy model is no better than chance on Tuesday ({agreement:.2f})"

    # The screenshot block, exactly as the page shows it, on what the steps above wrote.
    (shot,) = [b for b in blocks if COVERED.fullmatch(b.marker)]
    assert shot.body.strip() == "etouch-tools view tuesday.etouch.mcap --screenshot tuesday.png --at-s 30"
    done = _run(shot, tmp_path, env)
    if done.returncode == 1 and "no renderer" in done.stderr:
        pytest.skip(f"no headless renderer here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    assert "19200 frames (192.0 s)" in done.stdout and "48 truth labels" in done.stdout
    png = (tmp_path / "tuesday.png").read_bytes()
    Image = pytest.importorskip("PIL.Image", reason="Pillow decodes the screenshot")
    assert Image.open(io.BytesIO(png)).size == (1920, 1080)
    assert image_stats(png)["coloured_fraction"] > 0.02
