"""Turn one session file into a Rerun recording: column-wise, block by block, one stream per file.

Entities are logged with `send_columns` on the caller's `RecordingStream` (never Rerun's global one),
so many files export in one process. Frames come `frames_per_block` at a time and rasters are flushed
every `SPIKE_ROWS_PER_SEND` steps: memory stays bounded (only frame times, 8 bytes a frame, are kept).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import jsonio
from etouch_tools import wellknown as wk
from etouch_tools.errors import EtouchError, InvalidDataError, LayoutMismatchError
from etouch_tools.session.codec import unpack_raster
from etouch_tools.session.reader import SessionReader
from etouch_tools.view import entities as ent
from etouch_tools.view.plan import ViewReport, _Plan, _plan, plan_views, recording_id_for
from etouch_tools.view.rerun_log import PressureScale, RerunLog, event_line

MAX_TRUTH_LABELS = 100_000  # truth labels a view decodes and shows (a label is ~0.1 ms to decode)
MAX_PROPERTY_KEYS = 256  # keys of one metadata record sent as recording properties
MAX_PROPERTY_CHARS = 4096  # characters of one property value
SPIKE_ROWS_PER_SEND = 4096  # steps per send_columns call: ~6 MiB of float64 for 192 neurons
FRAMES_PER_BLOCK = 4096  # ~20 s of canonical frames, ~3 MiB decoded
# A raster message the view shows: at most this many neurons, and steps x neurons cells (a window
# of the shipped model: 40 x 480). Larger ones are skipped with a note, before they are unpacked
# (a raster claiming 2^28 steps or 2^24 neurons would need 2-4.5 GB).
MAX_RASTER_NEURONS = 4096
MAX_RASTER_CELLS = 1 << 22  # 32 MiB as the float64 the plot needs

Connect = Callable[[Any, Any], None]  # (RecordingStream, Blueprint) -> None: attach the stream's sink


def export_rrd(path: Path | str, out_path: Path | str, **kwargs: Any) -> ViewReport:
    """Write the view of one session file to an `.rrd` with the default blueprint embedded."""
    from etouch_tools.view.targets import RerunTarget

    out_path = Path(out_path)
    report = view_session(path, RerunTarget.save(out_path), **kwargs)
    report.out_path = out_path
    return report


def view_session(
    path: Path | str,
    connect: Connect,
    *,
    frames_per_block: int = FRAMES_PER_BLOCK,
    on_frames: Callable[[int], None] | None = None,
    keep_open: bool = False,
) -> ViewReport:
    """Log one session file to a new RecordingStream; `connect(rec, blueprint)` picks the sink.

    Returns the report; with keep_open the stream is flushed but not disconnected (for a server
    that must keep serving it) and is returned as `report.stream`.
    """
    import rerun as rr

    from etouch_tools.view.blueprint import build_blueprint

    path = Path(path)
    with SessionReader(path) as reader:
        plan = _plan(reader)
        session_id = str(plan.metadata.get(wk.METADATA_SESSION, {}).get("session_id", "")) or path.stem
        report = ViewReport(path=path, recording_id=recording_id_for(path, session_id), session_id=session_id)
        report.truncated = reader.truncated
        report.missing = [t for t in (wk.TOPIC_FRAME, *wk.ANNOTATED_TOPICS) if not plan.has(t)]
        rec = rr.RecordingStream(ent.APP_ID, recording_id=report.recording_id)
        connect(rec, build_blueprint(plan_views(plan)))
        try:
            _Exporter(reader, rec, plan, report, frames_per_block, on_frames).run()
            _flush(rec, path)
        finally:
            if not keep_open:
                rec.disconnect()
        if keep_open:
            report.stream = rec
        return report


def _flush(rec: Any, path: Path) -> None:
    """Wait until the sink has everything; an unreachable viewer becomes one clear line."""
    try:
        rec.flush()
    except RuntimeError as exc:  # rerun reports sink failures (gRPC, file) as RuntimeError
        raise EtouchError(
            f"{path}: the Rerun viewer did not receive the recording ({exc}); is a viewer running? "
            "Without a display use --save or --serve-web"
        ) from None


class _Exporter:
    def __init__(
        self,
        reader: SessionReader,
        rec: Any,
        plan: _Plan,
        report: ViewReport,
        frames_per_block: int,
        on_frames: Callable[[int], None] | None,
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.reader, self.rec, self.plan, self.report = reader, rec, plan, report
        self.frames_per_block = frames_per_block
        self.on_frames = on_frames or (lambda n: None)
        self.frame_times_ns = np.zeros(0, np.int64)
        names = _label_map_names(plan.metadata)
        if len(names) > ent.MAX_LANE_STATES:
            report.cap(f"label map: {len(names)} classes; the view colours the first {ent.MAX_LANE_STATES}")
            names = names[: ent.MAX_LANE_STATES]
        self.log = RerunLog(rec, start_ns=plan.start_ns, class_names=names)
        self.colors = self.log.colors

    # -- driver --------------------------------------------------------------------------------

    def run(self) -> None:
        self.rec.send_recording_name(self.reader.path.name)
        self._log_properties()
        self._log_info()  # early, so a live viewer shows it at once; logged again with the totals
        if self.plan.has(wk.TOPIC_FRAME):
            self._log_frames()
        if self.plan.has(wk.TOPIC_LABEL_TRUTH):
            self._log_truth()
        self._log_spikes(wk.TOPIC_INPUT_SPIKES, ent.INPUT_SPIKES, "input")
        self._log_spikes(wk.TOPIC_HIDDEN_SPIKES, ent.HIDDEN_SPIKES, "hidden")
        if self.plan.has(wk.TOPIC_CLASS):
            self._log_class()
        if self.plan.has(wk.TOPIC_BEHAVIOUR):
            self._log_behaviour()
        if self.reader.data_lost:
            self.report.truncated = True
            self.report.notes.append(
                "the file is truncated or damaged: showing the complete chunks, in file order"
            )
        self._log_info()

    # -- time columns --------------------------------------------------------------------------

    def _frame_at(self, times_ns: np.ndarray) -> np.ndarray | None:
        """Index of the last frame acquired at or before each instant (0 before the first)."""
        if not len(self.frame_times_ns):
            return None
        idx = np.searchsorted(self.frame_times_ns, np.asarray(times_ns, np.int64), side="right") - 1
        return np.clip(idx, 0, None).astype(np.int64)

    def _send(self, entity: str, times_ns: np.ndarray, columns: Any) -> None:
        self.log.send(entity, times_ns, columns, self._frame_at(times_ns))

    def _static(self, entity: str, archetype: Any) -> None:
        self.log.static(entity, archetype)

    # -- metadata ------------------------------------------------------------------------------

    def _log_properties(self) -> None:
        for name, values in sorted(self.plan.metadata.items()):
            if not values:
                continue
            keys = sorted(values)[:MAX_PROPERTY_KEYS]
            clean = {k.replace("/", "_").replace(" ", "_"): str(values[k])[:MAX_PROPERTY_CHARS] for k in keys}
            if len(values) > MAX_PROPERTY_KEYS:
                self.report.cap(f"metadata {name}: {len(values)} keys; the recording's properties hold the first {MAX_PROPERTY_KEYS}")
            self.rec.send_property(name, self.rr.AnyValues(**clean))

    def _log_info(self) -> None:
        from etouch_tools.view.info import info_markdown

        text = info_markdown(self.reader.path, self.plan, self.report)
        self._static(ent.INFO, self.rr.TextDocument(text, media_type=self.rr.MediaType.MARKDOWN))

    # -- frames --------------------------------------------------------------------------------

    def _log_frames(self) -> None:
        layout = self.plan.layout
        times: list[np.ndarray] = []
        done = 0
        shape: tuple[int, int, int, int] | None = None
        scale = PressureScale(layout)
        nonfinite = 0
        for block in self.reader.iter_frame_blocks(frames_per_block=self.frames_per_block, check_finite=False):
            block_shape = (block.rows, block.cols, block.temperature_c.shape[1], block.electrostatic.shape[1])
            if shape is None:
                shape = block_shape
                self.log.frame_statics(block, layout)
            elif block_shape != shape:
                raise LayoutMismatchError(
                    f"{self.reader.path}: frame shape changes from {shape} to {block_shape} at sequence "
                    f"{int(block.sequence[0])}"
                )
            n = len(block)
            frames = np.arange(done, done + n, dtype=np.int64)
            nonfinite += len(block.nonfinite_rows())
            scale.update(block.pressure_kpa)
            self.log.frames(block, frames)
            times.append(np.asarray(block.log_time_ns, np.int64))
            done += n
            self.on_frames(n)
        self.frame_times_ns = np.concatenate(times) if times else np.zeros(0, np.int64)
        if len(self.frame_times_ns) > 1 and np.any(np.diff(self.frame_times_ns) < 0):
            self.frame_times_ns = np.sort(self.frame_times_ns)  # file order of a damaged file; map by time
        self.report.frames = done
        if done:
            self.report.duration_s = float(self.frame_times_ns[-1] - self.frame_times_ns[0]) / 1e9
        if nonfinite:
            self.report.notes.append(f"{nonfinite} frame(s) hold NaN or infinite values (shown as gaps)")
        top = scale.top_kpa
        # logged once, after the pass that measures it (a second static value was not applied by the viewer)
        self.log.pressure_range(top)
        unit = layout.pressure_unit if layout is not None else "kPa"
        self.report.pressure_range = top
        self.report.notes.append(f"pressure colour scale 0-{top:.3g} {unit} (the highest 99th percentile of one frame)")

    # -- ground truth --------------------------------------------------------------------------

    def _log_truth(self) -> None:
        labels = self.reader.labels(limit=MAX_TRUTH_LABELS + 1)
        if len(labels) > MAX_TRUTH_LABELS:
            labels = labels[:MAX_TRUTH_LABELS]
            self.report.cap(f"truth: more than {MAX_TRUTH_LABELS} labels; the lane shows the first {MAX_TRUTH_LABELS} in the file")
        labels.sort(key=lambda lb: lb.start_time_ns)
        if not labels:
            return
        times, states = [], []
        for i, label in enumerate(labels):
            times.append(label.start_time_ns)
            states.append(label.class_name)
            following = labels[i + 1].start_time_ns if i + 1 < len(labels) else None
            if following is None or following > label.end_time_ns:
                times.append(label.end_time_ns)
                states.append(ent.UNLABELLED)
        order = self.colors.order({lb.class_name for lb in labels})
        states, names, folded = ent.cap_states(states, order)
        if folded:
            self.report.cap(f"truth: {len(order)} distinct labels; the lane shows {ent.MAX_LANE_STATES}, "
                                     f"the other {folded} as {ent.OTHER_STATE!r}")
        self.log.state_config(ent.TRUTH, [*names, ent.UNLABELLED], hidden=frozenset({ent.UNLABELLED}))
        self._send(ent.TRUTH, np.array(times, np.int64), self.rr.StateChange.columns(state=states))
        self.report.truth_labels = len(labels)

    # -- spike rasters -------------------------------------------------------------------------

    def _log_spikes(self, topic: str, entity: str, layer: str) -> None:
        """Raster as a multi-series Scalars: value = neuron index at a spike, NaN elsewhere.

        Windows overlap when the hop is shorter than the window; each step is shown once, from
        the first window that reaches it (the steps after the previous window's end).
        """
        if not self.plan.has(topic):
            return
        rr = self.rr
        shown_until_ns: int | None = None
        pending_t: list[np.ndarray] = []
        pending_v: list[np.ndarray] = []
        pending_rows = 0
        neurons: int | None = None
        steps = 0
        miscounted = 0
        oversized = 0
        for log_time_ns, msg in self.reader.decoded(topic):
            claimed_steps, claimed_neurons = int(msg.step_count), int(msg.neuron_count)
            if claimed_neurons > MAX_RASTER_NEURONS or claimed_steps * claimed_neurons > MAX_RASTER_CELLS:
                oversized += 1  # never unpacked: what it claims is past what a view allocates
                continue
            bits = unpack_raster(msg, self.reader.path, log_time_ns)
            if neurons is None:
                neurons = int(msg.neuron_count)
                self._raster_statics(entity, layer, neurons)
            elif int(msg.neuron_count) != neurons:
                raise InvalidDataError(
                    f"{self.reader.path}: {topic} neuron count changes from {neurons} to {msg.neuron_count}"
                )
            if int(bits.sum()) != int(msg.spike_count):
                miscounted += 1
            starts = int(msg.window_start_ns) + np.arange(int(msg.step_count), dtype=np.int64) * int(msg.step_ns)
            keep = slice(None) if shown_until_ns is None else starts >= shown_until_ns
            starts, bits = starts[keep], bits[keep]
            if len(starts):
                shown_until_ns = int(starts[-1]) + int(msg.step_ns)
                values = np.where(bits, np.arange(neurons, dtype=np.float64), np.nan)
                pending_t.append(starts)
                pending_v.append(values)
                pending_rows += len(starts)
                steps += len(starts)
            if pending_rows >= SPIKE_ROWS_PER_SEND:
                self._send(entity, np.concatenate(pending_t), rr.Scalars.columns(scalars=np.concatenate(pending_v)))
                pending_t, pending_v, pending_rows = [], [], 0
        if pending_rows:
            self._send(entity, np.concatenate(pending_t), rr.Scalars.columns(scalars=np.concatenate(pending_v)))
        self.report.spike_steps[layer] = steps
        if miscounted:
            self.report.notes.append(f"{miscounted} {layer} raster(s) whose spike_count disagrees with their bits")
        if oversized:
            self.report.cap(f"{oversized} {layer} raster(s) larger than the view shows ({MAX_RASTER_NEURONS} "
                                     f"neurons, {MAX_RASTER_CELLS} steps x neurons) skipped")

    def _raster_statics(self, entity: str, layer: str, neurons: int) -> None:
        if layer == "input" and neurons == wk.CANONICAL_FEATURES:
            taxels = wk.CANONICAL_ROWS * wk.CANONICAL_COLS
            temps = wk.CANONICAL_TEMPERATURE_CHANNELS
            colors = (
                [ent.PRESSURE_SPIKE_COLOR] * taxels
                + [ent.TEMPERATURE_SPIKE_COLOR] * temps
                + [ent.ELECTROSTATIC_SPIKE_COLOR] * (neurons - taxels - temps)
            )
        else:
            colors = [ent.HIDDEN_SPIKE_COLOR if layer == "hidden" else ent.PRESSURE_SPIKE_COLOR] * neurons
        self._static(
            entity,
            self.rr.SeriesPoints(
                names=[f"{layer[0]}{i:03d}" for i in range(neurons)],
                colors=np.array(colors, dtype=np.uint32),
                markers=["square"] * neurons,
                marker_sizes=[1.5] * neurons,
            ),
        )

    # -- class estimates -----------------------------------------------------------------------

    def _log_class(self) -> None:
        times, states, probs = [], [], []
        class_names: list[str] | None = None
        for log_time_ns, msg in self.reader.decoded(wk.TOPIC_CLASS):
            names = [str(n) for n in msg.class_names]
            if class_names is None:
                class_names = names
            elif names != class_names:
                raise InvalidDataError(f"{self.reader.path}: {wk.TOPIC_CLASS} class names change at {log_time_ns} ns")
            p = np.asarray(msg.probabilities, np.float64)
            if len(p) != len(names):
                raise InvalidDataError(
                    f"{self.reader.path}: {wk.TOPIC_CLASS} has {len(p)} probabilities for {len(names)} classes"
                )
            times.append(log_time_ns)
            states.append(str(msg.class_name))
            probs.append(p)
        if not times:
            return
        assert class_names is not None
        t = np.array(times, np.int64)
        probabilities = np.stack(probs)
        if len(class_names) > ent.MAX_LANE_STATES:
            self.report.cap(f"class: {len(class_names)} classes; the view plots the first {ent.MAX_LANE_STATES}")
            class_names, probabilities = class_names[: ent.MAX_LANE_STATES], probabilities[:, : ent.MAX_LANE_STATES]
        states, _shown, folded = ent.cap_states(states, [*class_names, *states])
        if folded:
            self.report.cap(f"class: {folded} more estimated classes than the lane shows, as {ent.OTHER_STATE!r}")
        self.log.estimate_statics(class_names, extra_states=states)
        self.log.estimates(t, states, probabilities, self._frame_at(t))
        self.report.class_windows = len(times)

    # -- behaviour commands --------------------------------------------------------------------

    def _log_behaviour(self) -> None:
        rows = [(t, msg) for t, msg in self.reader.decoded(wk.TOPIC_BEHAVIOUR)]
        if not rows:
            return
        t = np.array([r[0] for r in rows], np.int64)
        commands = [m for _, m in rows]
        responses = [str(m.response) for m in commands]
        shown, order, folded = ent.cap_states(responses, [*_mapped_responses(self.plan.metadata), *responses])
        if folded:
            self.report.cap(f"behaviour: {len(order) - 1 + folded} distinct responses; the lane shows "
                                     f"{ent.MAX_LANE_STATES}, the other {folded} as {ent.OTHER_STATE!r}")
        self.log.behaviour_statics(order)
        self.log.behaviour(t, commands, self._frame_at(t), responses=shown)
        self.report.decisions = len(rows)


def _mapped_responses(metadata: dict[str, dict[str, str]]) -> list[str]:
    """The behaviour map's responses in class order (`provenance`; format 1 called them `gestures`),
    so a file and a live view of the same session colour them alike; none when the file does not say."""
    provenance = metadata.get(wk.METADATA_PROVENANCE, {})
    try:
        responses = jsonio.loads(provenance.get("responses", provenance.get("gestures", "{}")), where="provenance responses")
    except EtouchError:
        return []
    return [str(g) for g in responses.values()] if isinstance(responses, dict) else []


def _label_map_names(metadata: dict[str, dict[str, str]]) -> list[str]:
    """The file's class set (its `label_map`, id order); the four emotions when it has none."""
    mapping = metadata.get(wk.METADATA_LABEL_MAP) or {}
    ids = sorted((int(k), str(v)) for k, v in mapping.items() if str(k).isdigit() and len(str(k)) <= 9)
    return [v for _, v in ids] or list(wk.EMOTIONS)


__all__ = ["ViewReport", "event_line", "export_rrd", "recording_id_for", "view_session"]
