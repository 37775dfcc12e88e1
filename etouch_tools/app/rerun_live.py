"""The live Rerun view of a recording (`record --view`, `--view-to`): the file view's logging path
(`view.rerun_log`), fed item by item from the fan-out."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.app.fanout import LiveFrames, Sink
from etouch_tools.session.model import SkinLayout
from etouch_tools.view.rerun_log import SCALE_STEP
from etouch_tools.view.targets import RerunTarget


class RerunLive(Sink):
    name = "view"
    option = "--view"
    wants_decisions = True

    def __init__(self, target: RerunTarget, *, class_names: Sequence[str] = (), responses: Sequence[str] = ()) -> None:
        """`class_names` and `responses` (the behaviour map's, in class order): those of the live
        classifier, whose decisions then show too; empty without one."""
        from etouch_tools.view import entities as ent

        self.target = target
        # The file view's caps (view/entities.py): as many classes as it plots, lanes of at most
        # MAX_LANE_STATES states, the rest folded into OTHER_STATE (`cap_states`) with a note.
        self.class_names = [str(n) for n in class_names][: ent.MAX_LANE_STATES]
        self.responses = [str(g) for g in responses][: ent.MAX_LANE_STATES]
        self._lanes: dict[str, list[str]] = {ent.ESTIMATE: list(self.class_names), ent.RESPONSE: list(self.responses)}
        self.folded: dict[str, set[str]] = {ent.ESTIMATE: set(), ent.RESPONSE: set()}
        self.notes: list[str] = []
        if len(class_names) > ent.MAX_LANE_STATES:
            self.notes.append(f"view: {len(class_names)} classes; the view plots the first {ent.MAX_LANE_STATES}")
        self.rec: Any = None
        self.log: Any = None
        self.layout: SkinLayout | None = None
        self.scale: Any = None
        self._logged_top = 0.0
        self._last_frame: tuple[int, int] = (0, 0)  # (log time ns, index) of the newest frame
        self.items_sent = 0

    def start(self, layout: SkinLayout) -> None:
        import rerun as rr

        from etouch_tools.view import entities as ent
        from etouch_tools.view.blueprint import build_blueprint
        from etouch_tools.view.plan import views_for
        from etouch_tools.view.rerun_log import PressureScale

        self.layout = layout
        self.scale = PressureScale(layout)
        decided = {wk.TOPIC_CLASS, wk.TOPIC_BEHAVIOUR} if self.class_names else set()
        views = views_for(layout=layout, has=({wk.TOPIC_FRAME} | decided).__contains__, info=False)  # no session panel live
        self.rec = rr.RecordingStream(ent.APP_ID, recording_id=str(uuid.uuid4()))
        self.target(self.rec, build_blueprint(views))
        self.rec.send_recording_name("live recording")

    def frames(self, frames: LiveFrames) -> None:
        from etouch_tools.view.rerun_log import RerunLog

        block = frames.block
        if self.log is None:
            self.log = RerunLog(self.rec, start_ns=int(block.log_time_ns[0]), class_names=self.class_names)
            self.log.frame_statics(block, self.layout)
            if self.class_names:
                self.log.estimate_statics(self.class_names)
                self.log.behaviour_statics(self.responses)
        self.scale.update(block.pressure_kpa)
        if self.scale.top_kpa > self._logged_top * SCALE_STEP:  # the colour range follows the touch as it grows
            self._log_range(int(block.log_time_ns[0]), frames.first_index)
        self.log.frames(block, np.arange(frames.first_index, frames.first_index + len(block), dtype=np.int64))
        self._last_frame = (int(block.log_time_ns[-1]), frames.first_index + len(block) - 1)
        self.items_sent += 1

    def _log_range(self, at_ns: int, frame: int) -> None:
        self._logged_top = self.scale.top_kpa
        self.log.pressure_range(self._logged_top, at_ns=at_ns, frame=frame)

    def finish(self) -> None:
        """The last colour range is the whole session's, as the file's view has it."""
        if self.log is not None and self.scale.top_kpa != self._logged_top:
            self._log_range(*self._last_frame)

    def decision(self, decision: Any) -> None:
        if self.log is None:
            return
        t = np.array([decision.log_time_ns], np.int64)
        frame = np.array([decision.frame_index], np.int64)
        from etouch_tools.view import entities as ent

        est = decision.estimate
        probabilities = np.asarray(est.probabilities, np.float64)[None, : len(self.class_names)]
        self.log.estimates(t, [self._state(ent.ESTIMATE, str(est.class_name))], probabilities, frame)
        response = self._state(ent.RESPONSE, str(getattr(decision.behaviour, "response", "")))
        self.log.behaviour(t, [decision.behaviour], frame, responses=[response])
        self.items_sent += 1

    def _state(self, lane: str, value: str) -> str:
        """VALUE on LANE, or OTHER_STATE once the lane holds MAX_LANE_STATES others (the file view's rule)."""
        from etouch_tools.view import entities as ent

        shown = self._lanes[lane]
        (state,), _order, folded = ent.cap_states([value], [*shown, value])
        if not folded and value not in shown:
            shown.append(value)
        elif folded:
            self.folded[lane].add(value)
        return state

    def close(self) -> None:
        if self.rec is None:
            return
        try:
            self.rec.flush(timeout_sec=1.0)  # a viewer that is not there must not hold up the end
        finally:
            self.rec.disconnect()

    def summary(self) -> dict[str, Any]:
        from etouch_tools.view import entities as ent

        out: dict[str, Any] = {"view_items_sent": self.items_sent}
        caps = [*self.notes] + [f"view: {len(names)} more distinct {lane.strip('/')} states than the lane shows "
                                f"({ent.MAX_LANE_STATES}), as {ent.OTHER_STATE!r}"
                                for lane, names in self.folded.items() if names]
        if caps:
            out["view_caps"] = caps
        return out
