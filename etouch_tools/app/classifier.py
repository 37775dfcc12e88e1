"""The live classifier: the SNN on the frames as they are recorded (`record --classify`).

The same `ClassifierStream` as `classify`, pushed block by block with one window per inference,
so a decision comes out as soon as the frame that completes its window is in. Its messages go
into the session file (the same bytes as `classify` on the finished file writes: tested), and
each decision goes to the fan-out for the viewers and the robot.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.app.fanout import FanOut, LiveFrames, Sink, merge_frames
from etouch_tools.session.rewrite import DerivedMessage
from etouch_tools.record.commands import Command
from etouch_tools.record.parts import PartWriter
from etouch_tools.session import codec
from etouch_tools.session.model import FrameBlock

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Decision:
    """One decision: its messages as in the file, and when and on what it was made."""

    index: int  # 0, 1, 2, ... in this recording
    messages: tuple[DerivedMessage, ...]  # input spikes, hidden spikes, estimate, behaviour
    estimate: Any  # the decoded ClassEstimate (exactly what the file holds)
    behaviour: Any  # the decoded BehaviourCommand
    frame_sequence: int  # device sequence number of the frame that completed the window
    frame_index: int  # that frame's index among the session's frames
    received_mono_ns: int | None  # when that frame's packet arrived (None: the simulator, or the tail)
    decided_mono_ns: int
    snn_ns: int  # the SNN's own time on this window

    @property
    def log_time_ns(self) -> int:
        return self.messages[2].log_time_ns

    def command(self) -> Command:
        """The command packet's values: the file's, field for field."""
        est, beh = self.estimate, self.behaviour
        names = [str(n) for n in est.class_names]
        response = str(beh.class_name)
        return Command(
            decision=self.index, frame_sequence=self.frame_sequence,
            window_start_ns=int(est.window_start_ns), window_end_ns=int(est.window_end_ns),
            class_id=int(est.class_id), class_name=str(est.class_name), confidence=float(est.confidence),
            probabilities=tuple(float(p) for p in est.probabilities),
            response_class_id=names.index(response) if response in names else 255, response_class=response,
            response_confidence=float(beh.confidence), response=str(beh.response),
            grip_force_n=float(beh.grip_force_n), response_delay_s=float(beh.response_delay_s),
            interaction_intensity=float(beh.interaction_intensity),
        )


class LiveClassifier(Sink):
    """A sink that is also a producer: frames in, decisions out (to the file and the fan-out)."""

    name = "classify"
    option = "--classify"
    lossless = True  # a skipped block would make the channels differ from `classify`'s

    def __init__(self, fanout: FanOut, *, model_dir: str | None = None, seed: int | None = None,
                 hop_s: float | None = None, backend: str = "auto") -> None:
        from etouch_tools.classify.core import ClassifyOptions, plan
        from etouch_tools.snn import load_model

        try:
            import torch

            torch.set_num_threads(1)  # two threads made this 2-core box 4-40x slower
        except ImportError:
            pass
        self.fanout = fanout
        self.model = load_model(model_dir)
        self.options = ClassifyOptions(seed=seed, hop_s=hop_s, batch_windows=1, backend=backend)
        self.plan = plan(self.model, self.options)
        self.notes: list[str] = [f"--classify: {note}" for note in self.plan.notes]
        self.run: Any = None
        self.decisions = 0
        self.counts: dict[str, int] = {}
        self._grid_ns = self.model.step_ns // self.model.sub_steps
        self._origin_ns: int | None = None  # the first frame's time: the preprocessor's step grid starts there
        self._steps_pushed = 0
        self._held: list[LiveFrames] = []
        self._last: tuple[int, int, int | None] = (0, 0, None)  # (sequence, index, arrival) of the newest frame
        self._warm_up()
        fanout.part_hooks.append(self._part_open)

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.model.class_names)

    def responses(self) -> tuple[str, ...]:
        """The behaviour map's response per class, in class order (the views colour them so)."""
        from etouch_tools.classify.behaviour_map import resolve

        table, _notes = resolve(self.class_names, self.options.behaviour_map)
        return tuple(table[name].name for name in self.class_names)

    def _warm_up(self) -> None:
        """Run the whole decision path once now (compiling the SNN loop, building the message
        codecs), so the first live window is as quick as the others."""
        from etouch_tools.classify.stream import ClassifierStream
        from etouch_tools.record.commands import encode_command
        from etouch_tools.session.model import SkinLayout

        layout = SkinLayout.canonical()
        period_ns = int(1e9 / layout.sample_rate_hz)
        n = (self.plan.window_steps + 1) * self.plan.step_ns // period_ns
        block = FrameBlock(np.arange(n, dtype=np.int64) * period_ns, np.arange(n, dtype=np.uint64),
                           np.zeros((n, layout.rows, layout.cols), np.float32),
                           np.full((n, layout.temperature_count), 30.0, np.float32),
                           np.zeros((n, layout.electrostatic_count), np.float32))
        stream = ClassifierStream(self.model, self.plan, self.options, self.model.preprocessor(layout))
        messages = stream.push(block)
        if len(messages) >= 4:
            estimate = codec.decode(wk.MSG_CLASS_ESTIMATE, messages[2].data)
            behaviour = codec.decode(wk.MSG_BEHAVIOUR_COMMAND, messages[3].data)
            encode_command(Decision(0, tuple(messages[:4]), estimate, behaviour, 0, 0, None, 0, 0).command())

    # -- on the recorder's thread, when a part opens ---------------------------------------------------

    def _part_open(self, parts: PartWriter) -> None:
        from etouch_tools.classify.provenance import write_provenance
        from etouch_tools.classify.stream import ClassifierStream

        if self.run is None:
            prep = self.model.preprocessor(parts.layout)
            self.notes += [f"--classify: {note}" for note in prep.notes]
            for note in self.notes:
                log.warning(note)
            self.run = ClassifierStream(self.model, self.plan, self.options, prep)
        writer = parts.writer
        assert writer is not None, "the recorder opens the part before its frames reach a sink"

        def attach(name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
            writer.write_attachment(name, data, media_type=media_type, log_time_ns=log_time_ns)

        write_provenance(writer.write_metadata, attach, self.model, self.plan, self.options, self.run,
                         tool="etouch-tools record --classify")

    # -- on the sink's thread ----------------------------------------------------------------------------

    def frames(self, frames: LiveFrames) -> None:
        """Frames are held until one completes a model step (the preprocessor's output comes in
        whole steps; pushing in between only costs time), then pushed together: the same
        messages as any other grouping, and the decision's latency counts from that frame."""
        block = frames.block
        if self._origin_ns is None:
            self._origin_ns = int(block.log_time_ns[0])
        self._held.append(frames)
        if int(block.log_time_ns[-1]) < self._next_step_done_ns():
            return
        held, self._held = self._held, []
        merged = held[0] if len(held) == 1 else merge_frames(held)
        messages = self.run.push(merged.block)
        self._steps_pushed = int((int(merged.block.log_time_ns[-1]) + self._grid_ns - self._origin_ns) // self.plan.step_ns)
        if messages:
            self._emit(messages, merged)
        arrivals = merged.received_mono_ns
        self._last = (int(merged.block.sequence[-1]), merged.first_index + len(merged.block) - 1,
                      None if arrivals is None else int(arrivals[-1]))

    def _next_step_done_ns(self) -> int:
        """The time of the last sub-step of the next step: a frame at or after it completes it."""
        assert self._origin_ns is not None, "set by the first frame"
        return self._origin_ns + (self._steps_pushed + 1) * self.plan.step_ns - self._grid_ns

    def finish(self) -> None:
        """The tail, as `classify` does it: the preprocessor's last step, then the last windows."""
        if self.run is None:
            return
        if self._held:
            blocks = [f.block for f in self._held]
            self._emit(self.run.push(FrameBlock.concat(blocks)), None)
            self._held = []
        self._emit(self.run.finish(), None)

    def _emit(self, messages: list[DerivedMessage], frames: LiveFrames | None) -> None:
        decided_ns = time.monotonic_ns()
        for k in range(0, len(messages), 4):
            group = tuple(messages[k : k + 4])
            for msg in group:
                self.fanout.post(msg.topic, msg.data, log_time_ns=msg.log_time_ns)
            estimate = codec.decode(wk.MSG_CLASS_ESTIMATE, group[2].data)
            behaviour = codec.decode(wk.MSG_BEHAVIOUR_COMMAND, group[3].data)
            seq, index, arrival = self._completing_frame(frames, int(estimate.window_end_ns))
            decision = Decision(self.decisions, group, estimate, behaviour, seq, index, arrival, decided_ns,
                                self.run.last_infer_ns)
            self.decisions += 1
            self.counts[str(estimate.class_name)] = self.counts.get(str(estimate.class_name), 0) + 1
            self.fanout.decision(decision)

    def _completing_frame(self, frames: LiveFrames | None, window_end_ns: int) -> tuple[int, int, int | None]:
        """The first frame at or after the window's last sub-step: the resampler emits a grid point
        once a frame at or after it is in, so this frame is the one that completed the window."""
        if frames is None:  # the tail, decided when the stream ended: no frame's arrival answers it
            return self._last[0], self._last[1], None
        block = frames.block
        k = int(np.searchsorted(block.log_time_ns, window_end_ns - self._grid_ns, side="left"))
        k = min(k, len(block) - 1)
        arrival = None if frames.received_mono_ns is None else int(frames.received_mono_ns[k])
        return int(block.sequence[k]), frames.first_index + k, arrival

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"classified_windows": self.decisions, "windows_by_class": dict(self.counts)}
        if self.notes:
            out["classify_notes"] = list(self.notes)
        return out
