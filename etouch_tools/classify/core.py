"""Classify one session file: stream its frames through the SNN window by window and write a new
file holding every input record plus the annotated channels (spikes, class, behaviour)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.classify.behaviour import BehaviourConfig
from etouch_tools.classify.report import FileReport, class_share, left_out_note, truth_agreement, truth_left_out
from etouch_tools.classify.provenance import write_provenance
from etouch_tools.classify.rewrite import CLASSIFY_RULES
from etouch_tools.classify.stream import ClassifierStream, ProgressFn
from etouch_tools.config import option
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.outpath import CLASSIFIED_TAG, derived_output, is_input, output_file
from etouch_tools.session.atomic import atomic_path, check_new_output
from etouch_tools.session.reader import SessionReader
from etouch_tools.session.rewrite import DerivedMessage, Rewriter


@dataclass(frozen=True)
class ClassifyOptions:
    """How one file is classified: `classify_file`'s settings (a field with help is a `classify` option)."""

    window_s: float | None = option(None, "Window length in seconds; default: the model's trained window.")
    hop_s: float | None = option(None, "Seconds between windows (one class estimate and behaviour decision each); default: "
                                       "a quarter of the window.")
    seed: int | None = option(None, "Seed of the rate coding; default: the model card's encoder seed. Recorded in the "
                                    "provenance metadata.")
    behaviour: BehaviourConfig = field(default_factory=BehaviourConfig)
    frames_per_block: int = 4096
    batch_windows: int = 32
    # numpy: for batches of windows it beats the numba loop (2.4 vs 3.3 ms per 32 windows) and skips
    # numba's 0.3 s start-up and ~140 MB; every backend gives the same spikes bit for bit
    backend: str = "numpy"
    one_pass: bool = True  # False: always read frames through the session reader (a second read)
    behaviour_map: dict | None = None  # class name -> behaviour entry (classify/behaviour_map.py); None: built-in
    # True: fsync the output before its rename (survives power loss). Off as for `record` without
    # --fsync: the output is derived (the input is never touched) and a cut one reads as damaged;
    # the fsync waits for ~130 MB per 30-min session to reach the disk, most of classify's I/O wait
    fsync: bool = option(False, "fsync each output before its rename, so it survives a power loss (slower).")
    overwrite: bool = option(False, "Replace existing outputs (and --report). Without it an existing NAME.etouch.mcap is "
                                    "refused, left as it is; --skip-existing replaces only outdated ones.")


@dataclass(frozen=True)
class Plan:
    """Window, hop and seed resolved against the model's step grid."""

    window_steps: int
    hop_steps: int
    step_ns: int
    seed: int
    notes: tuple[str, ...]

    @property
    def window_ns(self) -> int:
        return self.window_steps * self.step_ns

    @property
    def hop_ns(self) -> int:
        return self.hop_steps * self.step_ns


def plan(model, options: ClassifyOptions) -> Plan:
    step_ns, notes = int(model.step_ns), []
    window_s = model.window_s if options.window_s is None else float(options.window_s)
    if not (np.isfinite(window_s) and window_s > 0):
        raise InvalidDataError(f"--window-s must be a positive number of seconds, got {options.window_s}")
    window_steps = max(1, round(window_s * 1e9 / step_ns))
    if window_steps != model.steps_per_window:
        notes.append(f"window {window_steps * step_ns / 1e9:g} s differs from the {model.window_s:g} s the model was trained on")
    hop_s = window_steps * step_ns / 4e9 if options.hop_s is None else float(options.hop_s)
    if not (np.isfinite(hop_s) and hop_s > 0):
        raise InvalidDataError(f"--hop-s must be a positive number of seconds, got {options.hop_s}")
    hop_steps = max(1, round(hop_s * 1e9 / step_ns))
    if abs(hop_steps * step_ns - hop_s * 1e9) > 1:
        notes.append(f"hop rounded to {hop_steps * step_ns / 1e9:g} s (whole model steps of {step_ns / 1e9:g} s)")
    seed = int(model.encoder_seed if options.seed is None else options.seed)
    return Plan(window_steps, hop_steps, step_ns, seed, tuple(notes))


def default_output(src: Path) -> Path:
    """NAME.mcap -> NAME.etouch.mcap next to it (NAME.etouch.mcap maps onto itself: refused later)."""
    return derived_output(src, CLASSIFIED_TAG, once=True)


def classify_file(src: Path | str, dst: Path | str, model, options: ClassifyOptions | None = None,
                  *, progress: ProgressFn | None = None) -> FileReport:
    """Classify `src` into `dst` (temp file + rename). Raises EtouchError on unusable input."""
    src, options = Path(src), options or ClassifyOptions()
    dst = output_file(dst, default_output(src).name)  # a directory: the default name inside it
    started = time.perf_counter()
    _check_paths(src, dst, overwrite=options.overwrite)
    p = plan(model, options)
    report = FileReport(input=str(src), output=str(dst), notes=list(p.notes))
    with SessionReader(src) as reader:
        layout = reader.layout()
        prep = model.preprocessor(layout)
        run = ClassifierStream(model, p, options, prep, source=str(src), progress=progress)
        report.notes.extend(prep.notes)
        report.notes.extend(run.behaviour.notes)  # the behaviour map, resolved once, by the stream
        labels = reader.labels()
        with atomic_path(dst, overwrite=options.overwrite) as tmp:
            stats, report.one_pass = _rewrite(tmp, run, p, options, reader, src)
            if run.frames == 0:
                raise InvalidDataError(f"{src}: holds no tactile frames ({wk.TOPIC_FRAME}); nothing to classify")
        report.truncated = reader.data_lost or stats.chunks_damaged > 0
        if report.truncated:
            report.exit_code = 3
            reason = reader.scan.reason or "no summary"
            report.notes.append(
                f"input truncated or damaged ({reason}; {stats.chunks_damaged + reader.scan.chunks_damaged} damaged chunk(s)): "
                f"classified the {run.frames} complete frames up to {run.last_frame_s:.2f} s"
            )
    t = np.asarray(run.decision_ns, np.int64)
    ids = np.asarray(run.class_ids, np.int64)
    report.frames, report.windows = run.frames, len(ids)
    report.duration_s = run.duration_s
    report.class_share = class_share(t, ids, p.hop_ns, model.class_names)
    report.dominant_class = max(report.class_share, key=lambda name: report.class_share[name]) if len(ids) else None
    report.truth_agreement, report.truth_time_s = truth_agreement(
        t, ids, hop_ns=p.hop_ns, window_ns=p.window_ns, labels=labels, class_names=model.class_names
    )
    report.truth_left_out, report.truth_left_out_share = truth_left_out(labels, model.class_names)
    if report.truth_left_out:
        report.notes.append(left_out_note(report.truth_left_out, report.truth_left_out_share))
    report.seconds = time.perf_counter() - started
    return report


def _rewrite(tmp: Path, stream: ClassifierStream, p: Plan, options: ClassifyOptions, reader: SessionReader, src: Path):
    """Write the output into `tmp`: (rewrite stats, whether it was one pass).

    One pass (frames fed to the stream as their chunks are copied) when the index says the frame
    chunks do not overlap in time; else the frames come through the reader's log-time merge.
    """
    one_pass = options.one_pass and reader.frame_chunks_in_time_order() is not None

    def derived() -> Iterator[DerivedMessage]:
        # the preprocessor checks for NaN itself: the reader need not scan the frames twice
        for block in reader.iter_frame_blocks(frames_per_block=options.frames_per_block, check_finite=False):
            yield from stream.push(block)
        yield from stream.finish()

    with open(tmp, "wb") as out:
        rewriter = Rewriter(reader, out, rules=CLASSIFY_RULES, sink=stream if one_pass else None,
                            derived=None if one_pass else derived())
        stats = rewriter.run(lambda o: _finish(o, stream.model, p, options, stream, src))
        out.flush()
        if options.fsync:
            os.fsync(out.fileno())
    return stats, rewriter.one_pass


def _check_paths(src: Path, dst: Path, *, overwrite: bool) -> None:
    if not src.is_file():
        from etouch_tools.errors import CorruptRecordingError

        raise CorruptRecordingError(f"{src}: no such file" if not src.exists() else f"{src}: not a file")
    if is_input(src, dst):
        raise InvalidDataError(f"{src}: the output would overwrite the input; pass -o OUT or --out-dir DIR")
    check_new_output(dst, overwrite=overwrite)


def _finish(out, model, p: Plan, options: ClassifyOptions, stream: ClassifierStream, src: Path) -> None:
    """Provenance metadata and the model card, after all messages."""
    def attach(name: str, media_type: str, data: bytes, _log_time_ns: int) -> None:
        out.write_attachment(name, data, media_type=media_type, log_time_ns=stream.last_frame_ns)

    write_provenance(out.add_metadata, attach, model, p, options, stream, tool="etouch-tools classify", source=src)



def safe_classify(src: Path, dst: Path, model, options: ClassifyOptions, *, progress: ProgressFn | None = None) -> FileReport:
    """classify_file, with a failure turned into a report (the batch goes on)."""
    started = time.perf_counter()
    try:
        return classify_file(src, dst, model, options, progress=progress)
    except EtouchError as exc:
        return FileReport(input=str(src), output=None, ok=False, error=str(exc), exit_code=exc.exit_code,
                          seconds=time.perf_counter() - started)
    except OSError as exc:
        return FileReport(input=str(src), output=None, ok=False, error=f"{exc.filename or src}: {exc.strerror or exc}",
                          exit_code=1, seconds=time.perf_counter() - started)
