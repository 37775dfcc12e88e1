"""Training windows that look like real captures: one touch, uncalibrated pressure.

One touch: a session's touch cut from its onset and padded.

A recording segmented around one touch (a real capture of a punch, 0.5 s) reaches the model
as that touch followed by "no touch" padding (`windows_from_steps`). Windows of continuous
5-s training sessions never look like that: they hold several touches. A `TouchCropper` makes
such windows from the training sessions themselves, so the network sees both kinds.

Uncalibrated pressure: an imported raw-unit recording reaches the model scaled by one gain, so
that its peak (recorded at import, `session.model.recording_peak`) is a typical training peak
(`snn.features.scale_uncalibrated`); `as_uncalibrated` gives a kPa training window that same
scaling (the gain from its session's peak, or from its own when the window is a touch cropped
like a capture), so the network learns touch as such recordings present it.

Spread like real touch: synthetic touch of one class is far more alike than real touch is. In
real-calib (people conveying an emotion to iCub and Pepper) one person's trials of one class
vary in touch duration by 3.7x between quartiles, in contact area and mean pressure by 2.0x (the
narrower of the two robots); synthetic sessions by 1.4x, 1.5x and 1.2x
(`synth.calibration.within_class_spread`). With `spread`, each cropped window is played faster
or slower, its footprint scaled and its pressure scaled, each log-uniformly within the missing
spread (`synth.calibration.missing_log_spread`, `CAPTURE_LOG_SPREAD`), so that a network trained
on crops cannot read the class from a touch's absolute size or length alone.

Touch already under way: a `Splicer` cuts a window across two same-class sessions, as a sliding
window over a long session sees it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools.learn.augment import time_rate, warp
from etouch_tools.learn.dataset import Dataset
from etouch_tools.session.model import recording_peak
from etouch_tools.snn.features import PRESSURE, Normalisation, scale_uncalibrated, windows_from_steps

# Half-ranges of the log-uniform jitters that give synthetic crops real-calib's within-class spread
# (missing_log_spread of the narrower real robot against generator 2.0; tests/learn/test_learn_capture_spread.py
# recomputes them from ../shared/data/real-calib): touch duration, contact area, pressure.
CAPTURE_LOG_SPREAD = {"duration": 1.27, "area": 0.60, "pressure": 0.68}
TOUCH_LOAD_SHARE = 0.1  # a touch is on while the load exceeds this share of the session's peak load
MAX_LEAD_STEPS = 2  # a crop starts up to this many steps before the onset (segmentation is not exact)


def touch_spans(raw_steps: np.ndarray, floor_kpa: float) -> list[tuple[int, int]]:
    """[start, end) step ranges of a session's touches (raw step features, kPa)."""
    load = np.clip(raw_steps[:, PRESSURE] - floor_kpa, 0.0, None).sum(axis=1)
    if load.max() <= 0:
        return []
    on = np.r_[False, load > TOUCH_LOAD_SHARE * load.max(), False]
    edges = np.flatnonzero(np.diff(on.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


class TouchCropper:
    """One touch of a training session, onset-aligned and padded to the window length."""

    def __init__(self, raw_by_session: list[np.ndarray], steps: int, *, floor_kpa: float, step_s: float = 0.0,
                 step_peaks_by_session: list[np.ndarray] | None = None) -> None:
        self.steps = steps
        self.step_s = step_s  # the model step (s): a recorded peak is held 50 ms (0: 2 steps)
        self.raw = raw_by_session
        # per session and step, the peak import records from the frames (`Item.step_peaks_kpa`; empty: from the steps)
        self.step_peaks = step_peaks_by_session or [np.zeros(0)] * len(raw_by_session)
        self.floor_kpa = floor_kpa
        self._spans: list[list[tuple[int, int]]] | None = None  # found on first use: nothing to do when off
        self._peaks: dict[int, float] = {}

    @property
    def spans(self) -> list[list[tuple[int, int]]]:
        if self._spans is None:
            self._spans = [touch_spans(r, self.floor_kpa) for r in self.raw]
        return self._spans

    def peak(self, session: int) -> float:
        """The session's peak as `import` would record it (found on first use, then kept)."""
        if session not in self._peaks:
            self._peaks[session] = self._recorded(session, 0, len(self.raw[session]))
        return self._peaks[session]

    def _recorded(self, session: int, start: int, end: int) -> float:
        """The peak `import` records for steps [start, end) cut as a capture: from the frames when
        known (their held peak is above the steps': a step averages its frames), else from the steps."""
        frames = self.step_peaks[session]
        if len(frames) == len(self.raw[session]) and frames[start:end].max(initial=0.0) > 0:
            return float(frames[start:end].max())
        return session_peak(self.raw[session][start:end], step_s=self.step_s)

    def window(self, session: int, rng: np.random.Generator) -> np.ndarray | None:
        """(steps, 192) raw features, or None when the session has no touch."""
        crop = self.crop(session, rng)
        return None if crop is None else crop[0]

    def crop(self, session: int, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
        """(steps, 192) raw features of one touch and the peak `import` would record for it as a
        capture of its own; None when the session has no touch."""
        spans = self.spans[session]
        if not spans:
            return None
        start, end = spans[int(rng.integers(0, len(spans)))]
        start = max(0, start - int(rng.integers(0, MAX_LEAD_STEPS + 1)))
        end = min(end + 1, len(self.raw[session]), start + self.steps)  # one step of release
        window = windows_from_steps(self.raw[session][start:end].astype(np.float32), self.steps)[0]
        return window, self._recorded(session, start, end)


def session_peak(raw_steps: np.ndarray, *, step_s: float = 0.0) -> float:
    """A session's (or a capture's) peak as `import` records it (`recording_peak`, its per-step
    peaks held for 50 ms and at least 2 steps; `step_s` 0: 2 steps)."""
    return recording_peak(raw_steps[:, PRESSURE].max(axis=1), rate_hz=1.0 / step_s if step_s > 0 else 0.0)


def as_uncalibrated(raw_window: np.ndarray, reference_kpa: float, *, peak: float | None = None,
                    step_s: float = 0.0) -> np.ndarray:
    """(steps, 192) raw window with its pressure scaled as the preprocessor scales an imported
    recording in uncalibrated units: one gain, reference / the recording's peak: `peak` (that of
    the session the window was cut from), else the window's own (a window that is a whole capture)."""
    out = raw_window.copy()
    recorded = session_peak(out, step_s=step_s) if peak is None else peak
    scale_uncalibrated(out, reference_kpa, recorded_peak=recorded)  # no touch (peak 0): the running-peak rule
    return out


def capture_like(raw: np.ndarray, sessions: np.ndarray, rng: np.random.Generator, *, cropper: TouchCropper,
                 crop_prob: float, uncalibrated_prob: float, reference_kpa: float, spread: float = 0.0) -> None:
    """A training batch (B, steps, 192) of raw windows of `sessions` (B,), in place: with
    `crop_prob` a window becomes one touch of its session (with `spread`, its duration and
    footprint jittered, `spread_shape`), with `uncalibrated_prob` its pressure is scaled as an
    uncalibrated recording's; then a crop's pressure is jittered (`spread_pressure`). No random
    draw for an option that is off, so older seeds give the same models."""
    cropped = np.zeros(len(raw), bool)
    crop_peak = np.zeros(len(raw))
    if crop_prob > 0:
        for k in np.flatnonzero(rng.random(len(raw)) < crop_prob):
            crop = cropper.crop(int(sessions[k]), rng)
            if crop is not None:
                (raw[k], crop_peak[k]), cropped[k] = crop, True
                if spread > 0:
                    raw[k] = spread_shape(raw[k], rng, spread=spread)
    if uncalibrated_prob > 0:
        for k in np.flatnonzero(rng.random(len(raw)) < uncalibrated_prob):
            # a crop is a capture of its own (its peak); a window of a session, a part of that recording
            peak = (crop_peak[k] or None) if cropped[k] else cropper.peak(int(sessions[k]))
            raw[k] = as_uncalibrated(raw[k], reference_kpa, peak=peak, step_s=cropper.step_s)
    if spread > 0:
        for k in np.flatnonzero(cropped):
            raw[k] = spread_pressure(raw[k], rng, spread=spread)


def _log_uniform(rng: np.random.Generator, half_range: float) -> float:
    return float(np.exp(rng.uniform(-half_range, half_range)))


def spread_shape(window: np.ndarray, rng: np.random.Generator, *, spread: float) -> np.ndarray:
    """A (T, 192) onset-aligned crop played at a rate log-uniform within +-spread x the duration
    spread (from its onset: the touch stays at the window's start) and its footprint scaled about
    the patch's centre, both axes alike, so that its area varies log-uniformly within +-spread x the
    area spread (`CAPTURE_LOG_SPREAD`). What comes from beyond the crop is "no touch" (0 kPa),
    as the crop's padding is (`padded_window`), so a later uncalibrated gain leaves it at 0."""
    rate = _log_uniform(rng, spread * CAPTURE_LOG_SPREAD["duration"])
    out = time_rate(window, rate, offset=0.0, fill_kpa=0.0)
    scale = _log_uniform(rng, spread * CAPTURE_LOG_SPREAD["area"] / 2)  # area goes with the scale squared
    return warp(out, scale_rows=scale, scale_cols=scale, angle_rad=0.0, fill_kpa=0.0)


def spread_pressure(window: np.ndarray, rng: np.random.Generator, *, spread: float) -> np.ndarray:
    """A (T, 192) window with its pressure scaled by a gain log-uniform within +-spread x the
    pressure spread (`CAPTURE_LOG_SPREAD`); after the uncalibrated scaling, whose one gain would
    otherwise undo it (one gain on kPa, as the uncalibrated scaling's: no touch stays 0)."""
    out = window.copy()
    out[:, PRESSURE] *= np.float32(_log_uniform(rng, spread * CAPTURE_LOG_SPREAD["pressure"]))
    return out


def capture_windows(raw_by_session: list[np.ndarray], steps: int, *, norm: Normalisation, reference_kpa: float,
                    rng: np.random.Generator, step_s: float = 0.0,
                    step_peaks_by_session: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (W, steps, 192) windows as a segmented capture of a pressure-only sensor in raw
    units reaches the model: one touch of each session from its onset, padded, scaled as an
    uncalibrated recording, temperature and electrostatic absent; and the sessions they came from
    (W,). Sessions without a touch give none. For fitting a decision (snn/decision.py) on such
    captures without real labels."""
    cropper = TouchCropper(raw_by_session, steps, floor_kpa=norm.pressure_floor_kpa, step_s=step_s,
                           step_peaks_by_session=step_peaks_by_session)
    xs, kept = [], []
    for k in range(len(raw_by_session)):
        crop = cropper.crop(k, rng)
        if crop is not None:
            raw = as_uncalibrated(crop[0], reference_kpa, peak=crop[1] or None, step_s=step_s)[None]
            xs.append(norm.apply(raw, temperature=False, electrostatic=False)[0])
            kept.append(k)
    if not xs:
        return np.zeros((0, steps, 192), np.float32), np.zeros(0, int)
    return np.stack(xs).astype(np.float32), np.array(kept)


class Splicer:
    """Training windows cut at random offsets across two sessions of the same class, so the
    network sees touch that started before the window and goes on after it (as in a long
    session classified with a sliding window), not only interactions that start at rest."""

    def __init__(self, ds: Dataset, indices: list[int], steps: int) -> None:
        self.steps = steps
        self.by_class: dict[int, list[Any]] = {}
        for i in indices:
            it = ds.items[i]
            self.by_class.setdefault(ds.class_id(it.label), []).append(
                (it.raw.astype(np.float32), (it.has_temperature, it.has_electrostatic)))

    def window(self, label: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        pool = self.by_class[label]
        (a, pa), (b, pb) = (pool[int(k)] for k in rng.integers(0, len(pool), 2))
        seq = np.concatenate([a, b])
        if len(seq) < self.steps:
            seq = windows_from_steps(seq, self.steps)[0]
        start = int(rng.integers(0, len(seq) - self.steps + 1))
        return seq[start:start + self.steps], np.array([pa[0] and pb[0], pa[1] and pb[1]])
