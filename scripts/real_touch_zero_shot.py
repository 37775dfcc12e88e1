"""The zero-shot half of scripts/real_touch_report.py: the captures as imported, the shipped
model through `classify`, the summary-feature baseline fitted on synthetic sessions, and where
the synthetic -> real gap opens. Metrics and the baseline are the package's."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.dataset_dir import MANIFEST_NAME, read_manifest
from etouch_tools.session.model import FrameBlock, SkinLayout
from etouch_tools.session.reader import SessionReader
from etouch_tools.learn import metrics, touch_features
from etouch_tools.study import score_predictions

SYNTHETIC_DURATION_S = 5.0
NORMALISED_CONTACT = 0.05  # a taxel is touched above this on the model's normalised input (0-1)


@dataclass
class Session:
    """One imported capture: its frames, layout and manifest row."""

    file: str
    label: str
    subject: str
    gesture: str
    layout: SkinLayout
    block: FrameBlock
    path: Path

    @property
    def y(self) -> int:
        return wk.EMOTIONS.index(self.label)


def load_sessions(imported: Path) -> list[Session]:
    _, rows = read_manifest(imported / MANIFEST_NAME)
    sessions = []
    for row in rows:
        with SessionReader(imported / row["file"]) as reader:
            sessions.append(Session(row["file"], row["label"], row["subject"], row.get("gesture", row["source_label"]),
                                    reader.layout(), reader.read_frames(), imported / row["file"]))
    return sessions


def step_features(model, layout: SkinLayout, block: FrameBlock) -> np.ndarray:
    """The model's input for one recording: (n_steps, 192) in [0, 1], the last partial step included."""
    prep = model.preprocessor(layout)
    feats, _ = prep.features(block)
    tail, _ = prep.flush()
    return np.concatenate([feats, tail]) if len(tail) else feats



# -- the measurements ----------------------------------------------------------------------------


def classify_predictions(model, sessions: list[Session], out_dir: Path, *, seed: int) -> np.ndarray:
    """Each capture through `classify` (the user's path: NAME.etouch.mcap with class estimates
    every quarter window); the prediction is the class of the mean estimated probabilities."""
    from etouch_tools.classify.core import ClassifyOptions, classify_file

    out_dir.mkdir(parents=True, exist_ok=True)
    preds = []
    for s in sessions:
        dst = out_dir / (s.path.stem + ".etouch.mcap")
        classify_file(s.path, dst, model, ClassifyOptions(seed=seed, overwrite=True))
        with SessionReader(dst) as reader:
            probs = [np.asarray(msg.probabilities, np.float64) for _, msg in reader.decoded(wk.TOPIC_CLASS)]
        dst.unlink()
        if not probs:
            raise SystemExit(f"{s.path}: classify wrote no class estimate")
        preds.append(int(np.argmax(np.mean(probs, axis=0))))
    return np.array(preds)


def window_summaries(model, steps: np.ndarray) -> np.ndarray:
    """Summary features of each of a recording's model windows (short ones padded as the model does)."""
    from etouch_tools.snn import windows_from_steps

    windows = windows_from_steps(steps, model.steps_per_window)
    return np.array([touch_features.summary_features(w, step_s=model.step_ns / 1e9, contact=NORMALISED_CONTACT) for w in windows])


def synthetic_reference(model, *, per_class: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Window summaries of synthetic sessions (canonical skin, 5 s each) through the model's
    preprocessing: the zero-shot baseline is fitted on the kind of data the shipped model saw,
    one row per model window."""
    from etouch_tools.synth import Subject, synthesize_session

    layout = SkinLayout.canonical()
    xs, ys = [], []
    for c, name in enumerate(wk.EMOTIONS):
        for j in range(per_class):
            session_seed = int(np.random.SeedSequence([seed, c, j]).generate_state(1)[0])
            block, _ = synthesize_session([(name, SYNTHETIC_DURATION_S)], seed=session_seed, subject=Subject.from_seed(session_seed))
            rows = window_summaries(model, step_features(model, layout, block))
            xs.append(rows)
            ys += [c] * len(rows)
    return np.concatenate(xs), np.array(ys)


def windowed_baseline_predictions(model, baseline: metrics.LogisticBaseline, sessions: list[Session]) -> np.ndarray:
    """Like the model: class probabilities per window, averaged over the capture."""
    return np.array([int(np.argmax(baseline.predict_proba(window_summaries(model, step_features(model, s.layout, s.block)))
                                   .mean(axis=0))) for s in sessions])


def model_predict(model, layout: SkinLayout, block: FrameBlock, *, rng: np.random.Generator) -> int:
    """The model's own path (preprocessing, windows with short recordings padded, inference),
    class of the mean window probabilities."""
    from etouch_tools.snn import windows_from_steps

    windows = windows_from_steps(step_features(model, layout, block), model.steps_per_window)
    return int(np.argmax(model.infer(windows, rng=rng).probabilities.mean(axis=0)))


ONSET_LOAD_SHARE = 0.1  # a touch has begun when the load above rest first exceeds this share of its peak


def load_above_rest(block: FrameBlock) -> np.ndarray:
    """(n,) total pressure above the resting taxel (the recording's median value), per frame."""
    p = block.pressure_kpa.reshape(len(block), -1)
    return np.clip(p - np.median(p), 0, None).sum(axis=1)


def first_frame_load_share(block: FrameBlock) -> float:
    """How far into the touch a capture starts: its first frame's load over its peak load."""
    load = load_above_rest(block)
    return float(load[0] / load.max()) if load.max() > 0 else 0.0


def span_from_onset(block: FrameBlock, span_s: float) -> FrameBlock:
    """The `span_s` seconds from the touch's onset: a capture segmented around one touch."""
    load = load_above_rest(block)
    onset = int(np.flatnonzero(load > ONSET_LOAD_SHARE * load.max())[0]) if load.max() > 0 else 0
    t = block.log_time_ns
    keep = np.flatnonzero((t >= t[onset]) & (t < t[onset] + int(span_s * 1e9)))
    return block[int(keep[0]):int(keep[-1]) + 1]


@dataclass
class ForeignSkin:
    """The development set's kind of skin, simulated over the canonical patch."""

    generate: SkinLayout  # what the simulator draws on (kPa, the simulator's rate)
    recorded: SkinLayout  # what the recording says: the rate after decimation, raw units
    decimate: int

    @classmethod
    def like(cls, grid: tuple[int, int], rate_hz: float) -> ForeignSkin:
        rows, cols = grid
        canonical = SkinLayout.canonical()
        side_mm = canonical.rows * canonical.taxel_pitch_mm  # the same patch of skin, sampled differently
        yy, xx = np.mgrid[0:rows, 0:cols]
        layout = SkinLayout(rows=rows, cols=cols, sample_rate_hz=canonical.sample_rate_hz, sensor_model="sim-foreign",
                            taxel_pitch_mm=side_mm / max(rows, cols),
                            taxel_x_mm=tuple(((xx.ravel() + 0.5) * side_mm / cols).tolist()),
                            taxel_y_mm=tuple(((yy.ravel() + 0.5) * side_mm / rows).tolist()),
                            temperature_names=(), electrostatic_names=())
        decimate = max(1, int(round(canonical.sample_rate_hz / rate_hz)))
        recorded = SkinLayout(**{**layout.__dict__, "sample_rate_hz": canonical.sample_rate_hz / decimate,
                                 "pressure_unit": "raw", "pressure_full_scale": 0.0})
        return cls(layout, recorded, decimate)

    def capture(self, label: str, *, seed: int, span_s: float) -> FrameBlock:
        from etouch_tools.synth import Subject, SkinSimulator

        sim = SkinSimulator(seed=seed, subject=Subject.from_seed(seed), layout=self.generate)
        block, _ = sim.generate(label, duration_s=SYNTHETIC_DURATION_S)
        return span_from_onset(block[:: self.decimate], span_s)


def gap_analysis(model, *, per_class: int, seed: int, grid: tuple[int, int], rate_hz: float, cut_s: float,
                 first_share: float) -> list[dict]:
    """Where synthetic touch stops being recognised: the shipped model on fresh synthetic sessions,
    changed step by step towards the development set (cumulative)."""
    from etouch_tools.synth import Subject, SkinSimulator

    rows, cols = grid
    canonical = SkinLayout.canonical()
    foreign = ForeignSkin.like(grid, rate_hz)
    pressure_only = SkinLayout(**{**canonical.__dict__, "temperature_names": (), "electrostatic_names": ()})
    decimate = foreign.decimate
    steps = [
        ("as trained: canonical 12 x 12 skin, all modalities, "
         f"{canonical.sample_rate_hz:g} Hz, {SYNTHETIC_DURATION_S:g} s", canonical, {}),
        ("pressure only (no temperature, no electrostatic channels)", pressure_only, {}),
        (f"+ a {rows} x {cols} grid over the same patch, resampled", foreign.generate, {}),
        (f"+ {canonical.sample_rate_hz / decimate:g} Hz (every {decimate}th frame)", foreign.generate, {"decimate": decimate}),
        ("+ raw units, normalised per recording", foreign.generate, {"decimate": decimate, "raw": True}),
        (f"+ only the {cut_s:.2f} s from the touch's onset (a capture of the development captures' median "
         f"length that, like them, starts in the touch: their first frame holds a median {100 * first_share:.0f} % "
         "of their peak load)", foreign.generate, {"decimate": decimate, "raw": True, "cut_s": cut_s}),
    ]
    out = []
    for name, layout, change in steps:
        y, pred = [], []
        rng = np.random.default_rng([seed, 0x6A9])
        for c, label in enumerate(wk.EMOTIONS):
            for j in range(per_class):
                session_seed = int(np.random.SeedSequence([seed, 0x6A9, c, j]).generate_state(1)[0])
                sim = SkinSimulator(seed=session_seed, subject=Subject.from_seed(session_seed), layout=layout)
                block, _ = sim.generate(label, duration_s=SYNTHETIC_DURATION_S)
                used = layout
                if change.get("decimate", 1) > 1:
                    block = block[:: change["decimate"]]
                    used = SkinLayout(**{**used.__dict__, "sample_rate_hz": canonical.sample_rate_hz / change["decimate"]})
                if change.get("raw"):
                    used = foreign.recorded
                if "cut_s" in change:
                    block = span_from_onset(block, change["cut_s"])
                y.append(c)
                pred.append(model_predict(model, used, block, rng=rng))
        out.append(scored(name, np.array(y), np.array(pred), seed=seed))
    return out


def generator_check(model, real: list[Session], *, per_class: int, seed: int, grid: tuple[int, int], rate_hz: float,
                    cut_s: float) -> list[dict]:
    """Is the gap the model's or the synthetic touch's? A summary-feature baseline fitted on
    synthetic captures made like the development set's (the gap analysis's last row, other seeds),
    scored on fresh synthetic captures and on the development captures; both through the model's
    input (resampled, normalised per recording, windows padded as the model's are)."""
    foreign = ForeignSkin.like(grid, rate_hz)

    def captures(branch: int) -> tuple[list[FrameBlock], np.ndarray]:
        blocks, y = [], []
        for c, label in enumerate(wk.EMOTIONS):
            for j in range(per_class):
                session_seed = int(np.random.SeedSequence([seed, branch, c, j]).generate_state(1)[0])
                blocks.append(foreign.capture(label, seed=session_seed, span_s=cut_s))
                y.append(c)
        return blocks, np.array(y)

    def summaries(layout: SkinLayout, block: FrameBlock) -> np.ndarray:
        return window_summaries(model, step_features(model, layout, block))

    fit_blocks, fit_y = captures(0xF17)
    rows = [summaries(foreign.recorded, b) for b in fit_blocks]
    baseline = metrics.LogisticBaseline().fit(np.concatenate(rows), np.repeat(fit_y, [len(r) for r in rows]))

    def predict(layout: SkinLayout, block: FrameBlock) -> int:
        return int(np.argmax(baseline.predict_proba(summaries(layout, block)).mean(axis=0)))

    test_blocks, test_y = captures(0x7E57)
    y_real = np.array([s.y for s in real])
    return [scored("on fresh synthetic captures", test_y,
                   np.array([predict(foreign.recorded, b) for b in test_blocks]), seed=seed),
            scored("on the development captures (zero-shot)", y_real,
                   np.array([predict(s.layout, s.block) for s in real]), seed=seed)]


def capture_duration_s(s: Session) -> float:
    t = s.block.log_time_ns
    period = np.median(np.diff(t)) if len(t) > 1 else 0
    return float(t[-1] - t[0] + period) / 1e9




def scored(name: str, y: np.ndarray, pred: np.ndarray, *, seed: int, **extra) -> dict:
    """One row of the page: the package's scores of a set of predictions, named."""
    return {"name": name, **score_predictions(y, pred, bootstrap_seed=seed), "pred": np.asarray(pred).tolist(), **extra}
