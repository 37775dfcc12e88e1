"""The one classifier stream: frames in (`push`), derived messages out; `finish` flushes the tail.

Offline `classify` pushes each chunk's frames as the rewriter copies it (or the reader's blocks),
`record --classify` pushes each block as it is recorded: one code path, so both write the same
bytes for the same frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.classify.behaviour import BehaviourGenerator, touch_intensity
from etouch_tools.session.rewrite import DerivedMessage
from etouch_tools.classify.windows import WindowBatch, Windower
from etouch_tools.errors import EtouchError
from etouch_tools.session import codec
from etouch_tools.session.model import FrameBlock
from etouch_tools.snn.features import PRESSURE

ProgressFn = Callable[[int], None]  # frames just processed


class ClassifierStream:
    """features -> windows -> SNN -> spikes, class and behaviour messages, for one stream of frames.

    `source` names the input in error messages. `decision_ns` and `class_ids` list every
    decision so far (for reports and live listeners).
    """

    def __init__(self, model, plan, options, prep, *, source: str = "", progress: ProgressFn | None = None) -> None:
        self.model, self.p, self.options, self.prep = model, plan, options, prep
        self.source, self.progress = source, progress
        self.behaviour = BehaviourGenerator(options.behaviour, class_names=model.class_names,
                                            behaviour_map=options.behaviour_map)
        self.rng = np.random.default_rng(plan.seed)
        self.windower = Windower(window_steps=plan.window_steps, hop_steps=plan.hop_steps, step_ns=plan.step_ns,
                                 batch_windows=options.batch_windows)
        self.frames = 0
        self.first_frame_ns: int | None = None
        self.last_frame_ns = 0
        self.decision_ns: list[int] = []
        self.class_ids: list[int] = []
        self.frame_id = "skin"
        self.class_names = list(model.class_names)
        self.last_infer_ns = 0  # time the SNN took on the latest batch (the live loop reports its share)

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_frame_ns is None else (self.last_frame_ns - self.first_frame_ns) / 1e9

    @property
    def last_frame_s(self) -> float:
        return self.duration_s

    def push(self, block: FrameBlock) -> list[DerivedMessage]:
        if not len(block):
            return []
        if self.first_frame_ns is None:
            self.first_frame_ns = int(block.log_time_ns[0])
        self.last_frame_ns = int(block.log_time_ns[-1])
        self.frames += len(block)
        feats, ends = self._named(self.prep.features, block)
        out: list[DerivedMessage] = []
        for batch in self.windower.push(feats, ends):
            out += self.infer(batch)
        if self.progress:
            self.progress(len(block))
        return out

    def finish(self) -> list[DerivedMessage]:
        """The preprocessor's last step, then the last (or the one padded) windows."""
        feats, ends = self._named(self.prep.flush)
        out: list[DerivedMessage] = []
        for batch in self.windower.push(feats, ends):
            out += self.infer(batch)
        for batch in self.windower.finish():
            out += self.infer(batch)
        return out

    def _named(self, fn, *args):
        try:
            return fn(*args)
        except EtouchError as exc:
            name = self.source
            raise type(exc)(str(exc) if not name or name in str(exc) else f"{name}: {exc}") from None

    def infer(self, batch: WindowBatch) -> list[DerivedMessage]:
        started_ns = time.perf_counter_ns()
        out = self.model.infer(batch.features, rng=self.rng, backend=self.options.backend)
        self.last_infer_ns = time.perf_counter_ns() - started_ns
        probs = np.asarray(out.probabilities, np.float32)
        ids = probs.argmax(axis=1)
        unsure = out.unsure if out.unsure is not None else np.zeros(len(ids), bool)
        in_packed, in_counts = codec.pack_spikes(out.input_spikes)
        hid_packed, hid_counts = codec.pack_spikes(out.hidden_spikes)
        intensity = touch_intensity(batch.features[:, :, PRESSURE])
        steps = batch.features.shape[1]
        n_in, n_hid = out.input_spikes.shape[2], out.hidden_spikes.shape[2]
        msgs: list[DerivedMessage] = []
        for k in range(len(ids)):
            start, end, cid = int(batch.start_ns[k]), int(batch.end_ns[k]), int(ids[k])
            # the raster's window is the step grid it encodes (a short session's padding included),
            # so window_end_ns - window_start_ns == step_count * step_ns always
            raster = dict(stamp_ns=end, frame_id=self.frame_id, window_start_ns=start,
                          window_end_ns=start + steps * self.p.step_ns, step_ns=self.p.step_ns, step_count=steps)
            msgs.append(DerivedMessage(wk.TOPIC_INPUT_SPIKES, end, codec.encode_spike_raster(
                layer="input", neuron_count=n_in, spike_count=int(in_counts[k]), spikes_packed=in_packed[k].tobytes(), **raster)))
            msgs.append(DerivedMessage(wk.TOPIC_HIDDEN_SPIKES, end, codec.encode_spike_raster(
                layer="hidden", neuron_count=n_hid, spike_count=int(hid_counts[k]), spikes_packed=hid_packed[k].tobytes(), **raster)))
            msgs.append(DerivedMessage(wk.TOPIC_CLASS, end, codec.encode_class_estimate(
                stamp_ns=end, frame_id=self.frame_id, window_start_ns=start, window_end_ns=end,
                class_name=self.class_names[cid], class_id=cid, confidence=float(probs[k, cid]),
                class_names=self.class_names, probabilities=probs[k], model_id=self.model.model_id)))
            cmd = self.behaviour.decide(end, probs[k], touch_intensity=float(intensity[k]), unsure=bool(unsure[k]))
            msgs.append(DerivedMessage(wk.TOPIC_BEHAVIOUR, end, codec.encode_behaviour_command(
                stamp_ns=end, frame_id=self.frame_id, **cmd.fields())))
            self.decision_ns.append(end)
            self.class_ids.append(cid)
        return msgs
