"""Session files for the view tests and benchmark: real writer, hand-made frames and annotations.

The annotated channels follow schemas/etouch_msgs/msg/*.msg exactly as `classify` writes them
(SpikeRaster packed with numpy.packbits(bitorder="little"), step-major), with known contents so
tests can check the view shows them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.session.writer import SessionWriter, session_metadata

from conftest import make_block

PERIOD_NS = 5_000_000  # 200 Hz
WINDOW_NS = 1_000_000_000
HOP_NS = 500_000_000  # windows overlap by half: the raster must show each step once
STEP_NS = 5_000_000
RESPONSE_OF = {"stress": "withdraw", "neutral": "hold_still", "comfort": "gentle_squeeze", "affection": "hug_back"}


@dataclass
class Truth:
    """What was written, to compare the .rrd against."""

    block: FrameBlock
    labels: list[TouchLabel]
    rasters: dict[str, list[tuple[int, int, np.ndarray]]]  # layer -> (window_start_ns, window_end_ns, bits)
    estimates: list[tuple[int, str, np.ndarray]]  # (log_time_ns, class, probabilities)
    behaviour: list[tuple[int, dict]]


def write_view_session(
    path: Path,
    *,
    segments: tuple[tuple[str, float], ...] = (("comfort", 2.0), ("stress", 2.0)),
    start_ns: int = 1_765_000_000_000_000_000,
    seed: int = 0,
    annotated: bool = True,
    truth: bool = True,
    layout: SkinLayout | None = None,
    frames_per_write: int = 4000,
) -> Truth:
    """Write a session (frames, layout, labels) and, when annotated, the classify channels."""
    layout = layout or SkinLayout.canonical()
    rng = np.random.default_rng(seed + 1)
    total_s = sum(d for _, d in segments)
    n = int(round(total_s * 1e9 / PERIOD_NS))
    labels, t = [], start_ns
    for name, duration_s in segments:
        end = t + int(round(duration_s * 1e9))
        labels.append(TouchLabel(name, t, end, gesture="scripted"))
        t = end
    record = Truth(block=make_block(0, layout=layout, seed=seed, start_ns=start_ns), labels=labels if truth else [],
                   rasters={"input": [], "hidden": []}, estimates=[], behaviour=[])
    blocks = []
    with SessionWriter(path) as w:
        w.write_metadata(wk.METADATA_SESSION, session_metadata(session_id=path.stem, source="test", layout=layout, seed=seed))
        w.write_metadata(wk.METADATA_LABEL_MAP, wk.LABEL_MAP)
        w.write_layout(layout, log_time_ns=start_ns)
        if truth:
            for label in labels:
                w.write_label(label)
        for i in range(0, n, frames_per_write):  # bounded memory for long sessions
            block = make_block(min(frames_per_write, n - i), layout=layout, seed=seed + i, start_ns=start_ns + i * PERIOD_NS)
            block.sequence[:] = np.arange(i, i + len(block), dtype=np.uint64)
            w.write_frames(block)
            if n <= 20_000:
                blocks.append(block)
        if blocks:
            record.block = FrameBlock.concat(blocks)
        if annotated:
            w.write_metadata(wk.METADATA_PROVENANCE, {"model_id": "test-model", "window_s": 1.0, "hop_s": 0.5})
            _write_annotations(w, record, labels, start_ns=start_ns, end_ns=start_ns + n * PERIOD_NS, rng=rng)
    return record


def _write_annotations(w: SessionWriter, record: Truth, labels: list[TouchLabel], *, start_ns: int, end_ns: int,
                       rng: np.random.Generator) -> None:
    steps = WINDOW_NS // STEP_NS
    for ws in range(start_ns, end_ns - WINDOW_NS + 1, HOP_NS):
        we = ws + WINDOW_NS
        truth = next((lb.class_name for lb in labels if lb.start_time_ns <= we - 1 < lb.end_time_ns), "neutral")
        for layer, neurons, topic, rate in (("input", wk.CANONICAL_FEATURES, wk.TOPIC_INPUT_SPIKES, 0.08),
                                            ("hidden", 128, wk.TOPIC_HIDDEN_SPIKES, 0.04)):
            bits = rng.random((steps, neurons)) < rate
            w.write(topic, log_time_ns=we, layer=layer, window_start_ns=ws, window_end_ns=we, step_ns=STEP_NS,
                    step_count=steps, neuron_count=neurons, spike_count=int(bits.sum()),
                    spikes_packed=np.packbits(bits.reshape(-1), bitorder="little"))
            record.rasters[layer].append((ws, we, bits))
        p = rng.dirichlet(np.ones(4)).astype(np.float32)
        p = 0.3 * p + 0.7 * np.eye(4, dtype=np.float32)[wk.EMOTIONS.index(truth)]
        p = (p / p.sum()).astype(np.float32)
        cls = int(np.argmax(p))
        w.write(wk.TOPIC_CLASS, log_time_ns=we, window_start_ns=ws, window_end_ns=we, class_name=wk.EMOTIONS[cls],
                class_id=cls, confidence=float(p[cls]), class_names=list(wk.EMOTIONS), probabilities=p,
                model_id="test-model")
        record.estimates.append((we, wk.EMOTIONS[cls], p))
        cmd = dict(class_name=wk.EMOTIONS[cls], confidence=float(p[cls]), grip_force_n=float(np.float32(2.0 + cls)),
                   response_delay_s=float(np.float32(0.1 * (cls + 1))), interaction_intensity=float(np.float32(0.25 * cls)),
                   response=RESPONSE_OF[wk.EMOTIONS[cls]])
        w.write(wk.TOPIC_BEHAVIOUR, log_time_ns=we, **cmd)
        record.behaviour.append((we, cmd))


# -- reading an .rrd back (pyarrow only, via rerun.chunk.RrdReader) ----------------------------


def rrd_column(path: Path, entity: str, component: str, *, static: bool = False):
    """(time_ns, frame or None, pyarrow array of the component) over all chunks, in time order."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    times, frames, values = [], [], []
    for chunk in RrdReader(path).stream().filter(content=entity, is_static=static).to_chunks():
        rb = chunk.to_record_batch()
        if component not in rb.schema.names:
            continue
        values.append(rb.column(component))
        if not static:
            times.append(rb.column("time").cast(pa.int64()).to_numpy())
            frames.append(rb.column("frame").to_numpy() if "frame" in rb.schema.names else None)
    if not values:
        return None, None, None
    column = pa.concat_arrays(values)
    if static:
        return None, None, column
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    f = None if any(x is None for x in frames) else np.concatenate(frames)[order]
    return t[order], f, column.take(pa.array(order))


def rrd_static(path: Path, entity: str, component: str) -> list:
    """The last static value of a component (as Python objects)."""
    _, _, column = rrd_column(path, entity, component, static=True)
    return None if column is None else column.to_pylist()[-1]
