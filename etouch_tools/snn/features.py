"""Preprocessing: any skin layout and frame rate -> the model's 192 features on its step grid.

Per frame: the pressure grid is area-resampled onto 12x12 and channel strips interpolated
onto 24 channels (`snn.resample`). In time: frames are interpolated onto a fine sub-step grid
(so 10 Hz and 200 Hz recordings are treated alike) and averaged over each model step (a box
filter: the noise filtering). Then each modality is normalised with parameters fitted on the
training split and stored in the model card:

    pressure      clip((p - floor_kpa) / scale_kpa, 0, 1)      (knee_kpa = 0, the default: linear)
                  clip(log1p((p - floor_kpa) / knee_kpa) / log1p(scale_kpa / knee_kpa), 0, 1)
                  (knee_kpa > 0: compressive); 0 = no touch
    temperature   floor + (1 - floor) * clip((dT - lo_c) / (hi_c - lo_c), 0, 1), where dT is
                  the warming over the recording's resting temperature (a leaky minimum per pad
                  that follows cooling at once and warming with a 60 s time constant)
    electrostatic floor + (1 - floor) * clip((e - lo) / (hi - lo), 0, 1)

A present temperature or electrostatic channel never falls below `floor` (it always fires a
little), so silence on those inputs means only one thing: the modality is absent. The model is
trained with modality dropout (whole modalities silenced at random), so absence is a state it
has seen, not "cold" or "far".
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError, LayoutMismatchError
from etouch_tools.notes import RESULT, Note
from etouch_tools.session.model import FrameBlock, SkinLayout
from etouch_tools.snn import resample

N_PRESSURE = wk.CANONICAL_ROWS * wk.CANONICAL_COLS
N_TEMPERATURE = wk.CANONICAL_TEMPERATURE_CHANNELS
N_ELECTROSTATIC = wk.CANONICAL_ELECTROSTATIC_CHANNELS
N_FEATURES = wk.CANONICAL_FEATURES
PRESSURE = slice(0, N_PRESSURE)
TEMPERATURE = slice(N_PRESSURE, N_PRESSURE + N_TEMPERATURE)
ELECTROSTATIC = slice(N_PRESSURE + N_TEMPERATURE, N_FEATURES)
CANONICAL_FULL_SCALE_KPA = 200.0
DEFAULT_UNCALIBRATED_PEAK_KPA = 36.0  # median session peak of the synthetic training data
TEMPERATURE_BASELINE_S = 60.0  # the resting temperature follows warming this slowly


@dataclass(frozen=True)
class Normalisation:
    """Per-modality normalisation, fitted on the training split (`fit`), stored in model.json."""

    pressure_floor_kpa: float
    pressure_scale_kpa: float
    pressure_knee_kpa: float
    temperature_lo_c: float
    temperature_hi_c: float
    electrostatic_lo: float
    electrostatic_hi: float
    present_floor: float = 0.05
    pressure_typical_peak_kpa: float = 0.0  # median peak step pressure of a training session (0: unknown)

    def to_json(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Normalisation:
        fields = cls.__dataclass_fields__
        return cls(**{k: float(data[k]) for k in fields if k in data or fields[k].default is MISSING})

    @classmethod
    def fit(cls, raw_steps: list[np.ndarray], *, present_floor: float = 0.05, knee_kpa: float = 0.0,
            scale_quantile: float = 0.99) -> Normalisation:
        """Fit on raw step features (n, 192) of the training sessions (one array per session)."""
        if not raw_steps:
            raise InvalidDataError("no training data to fit the normalisation on")
        typical_peak = float(np.median([r[:, PRESSURE].max() for r in raw_steps]))
        raw = np.concatenate(raw_steps)
        step_max = raw[:, PRESSURE].max(axis=1)
        floor = float(np.quantile(raw[:, PRESSURE], 0.5))  # the resting taxel: noise and offset
        scale = float(np.quantile(step_max, scale_quantile)) - floor  # of the steps' peak taxel
        t_lo, t_hi = np.quantile(raw[:, TEMPERATURE], [0.01, 0.99])
        e_lo, e_hi = np.quantile(raw[:, ELECTROSTATIC], [0.01, 0.99])
        return cls(
            pressure_floor_kpa=max(floor, 0.0),
            pressure_scale_kpa=max(scale, 1e-3),
            pressure_knee_kpa=float(knee_kpa),
            temperature_lo_c=float(t_lo),
            temperature_hi_c=float(max(t_hi, t_lo + 1e-3)),
            electrostatic_lo=float(e_lo),
            electrostatic_hi=float(max(e_hi, e_lo + 1e-3)),
            present_floor=present_floor,
            pressure_typical_peak_kpa=typical_peak,
        )

    def apply(self, raw: np.ndarray, *, temperature: bool = True, electrostatic: bool = True) -> np.ndarray:
        """(..., 192) raw step features -> float32 in [0, 1]; absent modalities silent (0)."""
        out = np.zeros(raw.shape, np.float32)
        knee = self.pressure_knee_kpa
        p = np.maximum(raw[..., PRESSURE] - self.pressure_floor_kpa, 0.0)
        if knee > 0:
            out[..., PRESSURE] = np.minimum(np.log1p(p / knee) / np.log1p(self.pressure_scale_kpa / knee), 1.0)
        else:  # linear
            out[..., PRESSURE] = np.minimum(p / self.pressure_scale_kpa, 1.0)
        f = self.present_floor
        if temperature:
            x = (raw[..., TEMPERATURE] - self.temperature_lo_c) / (self.temperature_hi_c - self.temperature_lo_c)
            out[..., TEMPERATURE] = f + (1.0 - f) * np.clip(x, 0.0, 1.0)
        if electrostatic:
            x = (raw[..., ELECTROSTATIC] - self.electrostatic_lo) / (self.electrostatic_hi - self.electrostatic_lo)
            out[..., ELECTROSTATIC] = f + (1.0 - f) * np.clip(x, 0.0, 1.0)
        return out


@dataclass
class Preprocessor:
    """Frames of one layout -> features on the model's step grid; stateful across `features` calls."""

    layout: SkinLayout
    step_ns: int
    sub_steps: int
    normalisation: Normalisation | None  # None: raw step features (for fitting)
    notes: list[str] = field(default_factory=list)
    uncalibrated_peak_kpa: float = 0.0  # uncalibrated units: a recording's peak maps to this (0: the model's)
    # (temperature, electrostatic) the model was trained with: a channel it never saw stays silent,
    # never normalised against statistics fitted on channels that were not there
    model_modalities: tuple[bool, bool] = (True, True)
    absence_trained: bool = True  # the model saw absent modalities in training (modality dropout)

    def __post_init__(self) -> None:
        lay = self.layout
        if lay.rows < 1 or lay.cols < 1:
            raise LayoutMismatchError(f"skin layout {lay.sensor_model!r} has no pressure grid ({lay.rows}x{lay.cols})")
        if self.step_ns % self.sub_steps:
            raise InvalidDataError(f"step {self.step_ns} ns is not a multiple of {self.sub_steps} sub-steps")
        self.has_temperature = lay.temperature_count > 0 and self.model_modalities[0]
        self.has_electrostatic = lay.electrostatic_count > 0 and self.model_modalities[1]
        self._pressure_gain = 1.0
        self._adaptive_pressure = False
        self._recorded_peak = lay.pressure_peak if lay.pressure_uncalibrated else 0.0  # 0: the running peak
        self._running_max = 0.0
        norm_peak = self.normalisation.pressure_typical_peak_kpa if self.normalisation else 0.0
        self._reference_kpa = self.uncalibrated_peak_kpa or norm_peak or DEFAULT_UNCALIBRATED_PEAK_KPA
        self._describe()
        self._time = resample.TimeResampler(self.step_ns // self.sub_steps)
        self._pending = np.zeros((0, N_FEATURES), np.float64)
        self._origin_ns: int | None = None
        self._steps_done = 0
        self._temp_base: np.ndarray | None = None

    def _describe(self) -> None:
        lay, notes = self.layout, self.notes
        if (lay.rows, lay.cols) != (wk.CANONICAL_ROWS, wk.CANONICAL_COLS):
            notes.append(f"resampled pressure {lay.rows}x{lay.cols} -> {wk.CANONICAL_ROWS}x{wk.CANONICAL_COLS} (area-weighted)")
        notes.extend(self._modality_notes())
        for name, count, target, used in (("temperature", lay.temperature_count, N_TEMPERATURE, self.has_temperature),
                                          ("electrostatic", lay.electrostatic_count, N_ELECTROSTATIC, self.has_electrostatic)):
            if used and count != target:
                notes.append(f"resampled {name} {count} -> {target} channels (linear along the strip)")
        if lay.pressure_unit.strip().lower() not in ("kpa", ""):
            if not lay.pressure_uncalibrated:
                self._pressure_gain = CANONICAL_FULL_SCALE_KPA / lay.pressure_full_scale
                notes.append(Note(f"pressure in {lay.pressure_unit!r}: scaled by the layout's full scale "
                                  f"({lay.pressure_full_scale:g} -> {CANONICAL_FULL_SCALE_KPA:g} kPa)", kind=RESULT))
            elif self._recorded_peak > 0:
                self._adaptive_pressure = True
                notes.append(Note(f"pressure in {lay.pressure_unit!r} without calibration: normalised per recording by "
                                  f"its peak recorded at import ({self._recorded_peak:g} -> {self._reference_kpa:.0f} kPa, "
                                  "a typical touch's peak; one gain for the whole file)", kind=RESULT))
            else:
                self._adaptive_pressure = True
                notes.append(Note(f"pressure in {lay.pressure_unit!r} without calibration and no peak recorded at import: "
                                  f"normalised per recording (its running peak step pressure maps to "
                                  f"{self._reference_kpa:.0f} kPa, a typical touch's peak)", kind=RESULT))
        rate = lay.sample_rate_hz
        if rate and abs(rate - wk.CANONICAL_SAMPLE_RATE_HZ) > 1e-6:
            notes.append(f"frames at {rate:g} Hz interpolated onto the {self.step_ns // self.sub_steps / 1e6:g} ms sub-step grid")

    def _modality_notes(self) -> list[str]:
        """At most two notes, starting "modalities:": what the model lacks, and what the file lacks."""
        lay, notes = self.layout, list[str]()
        pairs = (("temperature", lay.temperature_count, N_TEMPERATURE, self.model_modalities[0]),
                 ("electrostatic", lay.electrostatic_count, N_ELECTROSTATIC, self.model_modalities[1]))
        unused = [(name, count) for name, count, _, wanted in pairs if count > 0 and not wanted]
        if unused:
            names = " and ".join(name for name, _ in unused)
            counts = " and ".join(f"{count} {name}" for name, count in unused)
            inputs = sum(target for name, count, target, wanted in pairs if count > 0 and not wanted)
            notes.append(Note(f"modalities: the model was trained without {names} channels; this file's {counts} channels "
                              f"are treated as absent (those {inputs} inputs stay silent)", kind=RESULT))
        lacking = [(name, target) for name, count, target, wanted in pairs if count == 0 and wanted]
        if lacking:
            names = " and no ".join(name for name, _ in lacking)
            inputs = sum(target for _, target in lacking)
            seen = ("absent modality, seen in training" if self.absence_trained
                    else "the model never saw it absent in training: its estimates may be off")
            notes.append(Note(f"modalities: no {names} channels in this file, which the model was trained with: "
                              f"those {inputs} inputs stay silent ({seen})", kind=RESULT))
        return notes

    def frame_features(self, block: FrameBlock) -> np.ndarray:
        """(n, 192) float64 per-frame values on the canonical skin (absent modalities 0)."""
        self.layout.check_block(block)
        n = len(block)
        out = np.zeros((n, N_FEATURES), np.float64)
        out[:, PRESSURE] = resample.resample_grid(block.pressure_kpa).reshape(n, -1)
        if self.has_temperature:
            out[:, TEMPERATURE] = resample.resample_channels(block.temperature_c, N_TEMPERATURE)
        if self.has_electrostatic:
            out[:, ELECTROSTATIC] = resample.resample_channels(block.electrostatic, N_ELECTROSTATIC)
        return out

    def raw_features(self, block: FrameBlock) -> tuple[np.ndarray, np.ndarray]:
        """Frames -> (raw step features (n_steps, 192) float64, step end times (n_steps,) int64 ns)."""
        if len(block) == 0:
            return np.zeros((0, N_FEATURES)), np.zeros(0, np.int64)
        bad = block.nonfinite_rows()
        if len(bad):
            raise InvalidDataError(f"{len(bad)} frames hold NaN or infinite values (first at {int(block.log_time_ns[bad[0]])} ns)")
        if self._origin_ns is None:
            self._origin_ns = int(block.log_time_ns[0])
        _, fine = self._time.push(block.log_time_ns, self.frame_features(block))
        pending = np.concatenate([self._pending, fine]) if len(self._pending) else fine.astype(np.float64)
        n_steps = len(pending) // self.sub_steps
        used = n_steps * self.sub_steps
        steps = pending[:used].reshape(n_steps, self.sub_steps, N_FEATURES).mean(axis=1)
        self._pending = pending[used:]
        ends = self._origin_ns + (self._steps_done + 1 + np.arange(n_steps, dtype=np.int64)) * self.step_ns
        self._steps_done += n_steps
        self._calibrate(steps)
        return steps, ends

    def _calibrate(self, steps: np.ndarray) -> None:
        """Pressure to kPa (layout full scale, or per recording when uncalibrated); warming. In place."""
        steps[:, PRESSURE] *= self._pressure_gain
        if self._adaptive_pressure and len(steps):
            self._running_max = scale_uncalibrated(steps, self._reference_kpa, recorded_peak=self._recorded_peak,
                                                   running_max=self._running_max)
        self._warming(steps)

    def _warming(self, steps: np.ndarray) -> None:
        """Temperature columns -> warming over the resting temperature (a leaky minimum), in place."""
        if not self.has_temperature or not len(steps):
            return
        follow = min(1.0, self.step_ns / 1e9 / TEMPERATURE_BASELINE_S)
        base = steps[0, TEMPERATURE].copy() if self._temp_base is None else self._temp_base
        for k in range(len(steps)):
            t = steps[k, TEMPERATURE].copy()
            base = np.minimum(t, base + (t - base) * follow)
            steps[k, TEMPERATURE] = t - base
        self._temp_base = base

    def features(self, block: FrameBlock) -> tuple[np.ndarray, np.ndarray]:
        """Frames -> (features (n_steps, 192) float32 in [0, 1], step end times (n_steps,) int64 ns).

        Only complete steps are returned; the rest waits for the next block (or `flush`)."""
        raw, ends = self.raw_features(block)
        return self._normalise(raw), ends

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """The last, partial step if at least half of it was covered (end of a recording)."""
        if len(self._pending) * 2 < self.sub_steps or self._origin_ns is None:
            return np.zeros((0, N_FEATURES), np.float32), np.zeros(0, np.int64)
        raw = self._pending.mean(axis=0, keepdims=True)
        self._calibrate(raw)
        self._pending = self._pending[:0]
        self._steps_done += 1
        ends = np.array([self._origin_ns + self._steps_done * self.step_ns], np.int64)
        return self._normalise(raw), ends

    def _normalise(self, raw: np.ndarray) -> np.ndarray:
        if self.normalisation is None:
            return raw.astype(np.float32)
        norm = self.normalisation
        return norm.apply(raw, temperature=self.has_temperature, electrostatic=self.has_electrostatic)


def windows_from_steps(features: np.ndarray, steps_per_window: int, *, hop_steps: int | None = None) -> np.ndarray:
    """(n, 192) step features -> (w, steps_per_window, 192) windows; a short recording is padded
    with "no touch" (pressure 0, the other modalities holding their last value)."""
    hop = hop_steps or steps_per_window
    n = len(features)
    if n == 0:
        raise InvalidDataError("no complete model step in the recording")
    if n < steps_per_window:
        return padded_window(features, steps_per_window)[None]
    starts = range(0, n - steps_per_window + 1, hop)
    return np.stack([features[s:s + steps_per_window] for s in starts])


def padded_window(features: np.ndarray, steps_per_window: int) -> np.ndarray:
    """The one window of a recording shorter than a window: its steps, then "no touch" (pressure 0,
    the other modalities holding their last value). Training and classify both pad with this."""
    pad = np.repeat(features[-1:], steps_per_window - len(features), axis=0)
    pad[:, PRESSURE] = 0.0
    return np.concatenate([features, pad])


def scale_uncalibrated(steps: np.ndarray, reference_kpa: float, *, recorded_peak: float = 0.0,
                       running_max: float = 0.0) -> float:
    """Uncalibrated pressure to kPa, in place: the one scaling rule (classify, train, evaluate and the
    capture-like augmentation all call it). With the recording's peak recorded at import
    (`SkinLayout.pressure_peak`, `session.model.recording_peak`), one gain, reference / that peak, for
    every step: a whole file and each segment cut from it (which carries its parent's layout) scale
    alike. Without one (live recordings, older files), each step times reference / the running peak
    step pressure so far (starting from `running_max`): causal, so a stream and a file are scaled
    alike. Returns the new running peak (the recorded peak when given). The peak maps to a typical
    training touch's peak, not to the top of the scale (that would make every touch a grab)."""
    if recorded_peak > 0:
        steps[:, PRESSURE] *= reference_kpa / recorded_peak
        return float(recorded_peak)
    peaks = np.maximum.accumulate(np.maximum(steps[:, PRESSURE].max(axis=1), running_max))
    steps[:, PRESSURE] *= (reference_kpa / np.maximum(peaks, 1e-9))[:, None].astype(steps.dtype)
    return float(peaks[-1])
