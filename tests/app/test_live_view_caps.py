"""The live Rerun view caps its lanes with the file view's rule (view/entities.py `cap_states`,
MAX_LANE_STATES): a stream of decisions naming very many distinct classes or responses shows at most
MAX_LANE_STATES states per lane plus OTHER_STATE, with a note in the summary (issue 25 item 3).
The live Foxglove view forwards the session's own messages and keeps no per-class state: no cap needed."""

from __future__ import annotations

import pytest
from types import SimpleNamespace

import numpy as np

from etouch_tools.app.fanout import LiveFrames
from etouch_tools.app.rerun_live import RerunLive
from etouch_tools.session.model import SkinLayout
from etouch_tools.view import entities as ent
from etouch_tools.view.targets import RerunTarget
from conftest import make_block
from tests.view_sessions import rrd_column


def _decision(k: int, t_ns: int, n_classes: int) -> SimpleNamespace:
    behaviour = SimpleNamespace(class_name=f"c{k}", confidence=0.5, grip_force_n=1.0, response_delay_s=0.2,
                                interaction_intensity=0.3, response=f"g{k}")
    estimate = SimpleNamespace(class_name=f"c{k}", probabilities=np.full(n_classes, 1.0 / n_classes))
    return SimpleNamespace(log_time_ns=t_ns, frame_index=k, estimate=estimate, behaviour=behaviour)


@pytest.mark.slow
def test_live_rerun_lanes_are_capped_like_the_file_view(tmp_path) -> None:
    n_classes, n_decisions = 100, 300
    rrd = tmp_path / "live.rrd"
    sink = RerunLive(RerunTarget.parse(str(rrd)), class_names=[f"c{i}" for i in range(n_classes)],
                     responses=[f"g{i}" for i in range(n_classes)])
    layout = SkinLayout.canonical()
    block = make_block(n_decisions, layout=layout)
    sink.start(layout)
    sink.frames(LiveFrames(block, None, 0))
    for k in range(n_decisions):
        sink.decision(_decision(k, int(block.log_time_ns[k]), n_classes))
    sink.finish()
    sink.close()
    _t, _f, states = rrd_column(rrd, ent.ESTIMATE, "StateChange:state")
    shown = {s for row in states.to_pylist() for s in (row if isinstance(row, list) else [row])}
    assert len(shown) == ent.MAX_LANE_STATES + 1 and ent.OTHER_STATE in shown
    _t, _f, gestures = rrd_column(rrd, ent.RESPONSE, "StateChange:state")
    assert len({s for row in gestures.to_pylist() for s in row}) == ent.MAX_LANE_STATES + 1
    _t, _f, probs = rrd_column(rrd, ent.PROBABILITIES, "Scalars:scalars")
    assert max(len(p) for p in probs.to_pylist()) == ent.MAX_LANE_STATES  # the first 64 classes plotted
    caps = sink.summary()["view_caps"]
    assert len(caps) == 3 and any("100 classes" in c for c in caps), caps


def test_live_rerun_lanes_under_the_cap_are_unchanged(tmp_path) -> None:
    rrd = tmp_path / "live.rrd"
    sink = RerunLive(RerunTarget.parse(str(rrd)), class_names=["c0", "c1", "c2"], responses=["g0", "g1", "g2"])
    layout = SkinLayout.canonical()
    block = make_block(30, layout=layout)
    sink.start(layout)
    sink.frames(LiveFrames(block, None, 0))
    for k in range(30):
        sink.decision(_decision(k % 3, int(block.log_time_ns[k]), 3))
    sink.close()
    _t, _f, states = rrd_column(rrd, ent.ESTIMATE, "StateChange:state")
    assert {s for row in states.to_pylist() for s in row} == {"c0", "c1", "c2"}
    assert "view_caps" not in sink.summary()
