"""In-memory forms of what a session file holds: the skin layout, blocks of frames, labels."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError, LayoutMismatchError


@dataclass(frozen=True)
class SkinLayout:
    """Geometry and channels of one skin patch."""

    rows: int
    cols: int
    sample_rate_hz: float
    sensor_model: str
    taxel_pitch_mm: float = 4.0
    temperature_names: tuple[str, ...] = ()
    electrostatic_names: tuple[str, ...] = ()
    pressure_unit: str = "kPa"
    pressure_full_scale: float = 0.0
    temperature_unit: str = "degC"
    electrostatic_unit: str = "1"
    taxel_x_mm: tuple[float, ...] = ()
    taxel_y_mm: tuple[float, ...] = ()
    # uncalibrated pressure: the recording's peak in pressure_unit, measured once at import
    # (`recording_peak`); 0 = none recorded (live recordings, older files)
    pressure_peak: float = 0.0

    @classmethod
    def canonical(cls, *, sensor_model: str = "etouch-sim-12x12") -> SkinLayout:
        """The model's skin: 12x12 taxels, 24 thermal pads, 24 electrodes, 200 Hz."""
        return cls(
            rows=wk.CANONICAL_ROWS,
            cols=wk.CANONICAL_COLS,
            sample_rate_hz=wk.CANONICAL_SAMPLE_RATE_HZ,
            sensor_model=sensor_model,
            taxel_pitch_mm=4.0,
            pressure_full_scale=200.0,
            temperature_names=tuple(f"T{i:02d}" for i in range(wk.CANONICAL_TEMPERATURE_CHANNELS)),
            electrostatic_names=tuple(f"E{i:02d}" for i in range(wk.CANONICAL_ELECTROSTATIC_CHANNELS)),
        )

    @property
    def taxel_count(self) -> int:
        return self.rows * self.cols

    @property
    def pressure_uncalibrated(self) -> bool:
        """Pressure in a unit other than kPa with no full scale to convert it: the SNN's preprocessing
        then scales each recording by its recorded `pressure_peak`, or without one by its running
        peak (`snn.features.scale_uncalibrated`)."""
        return self.pressure_unit.strip().lower() not in ("kpa", "") and not self.pressure_full_scale > 0

    @property
    def temperature_count(self) -> int:
        return len(self.temperature_names)

    @property
    def electrostatic_count(self) -> int:
        return len(self.electrostatic_names)

    def check_block(self, block: FrameBlock) -> None:
        """Raise LayoutMismatchError when the frames do not have this layout's shape."""
        expected = (self.rows, self.cols, self.temperature_count, self.electrostatic_count)
        got = (block.rows, block.cols, block.temperature_c.shape[1], block.electrostatic.shape[1])
        if got != expected:
            raise LayoutMismatchError(
                f"frames are {got[0]}x{got[1]} taxels, {got[2]} temperature, {got[3]} electrostatic "
                f"channels; the layout says {expected[0]}x{expected[1]}, {expected[2]}, {expected[3]}"
            )


@dataclass
class FrameBlock:
    """Consecutive frames as arrays, time-major: one row per frame."""

    log_time_ns: np.ndarray  # (n,) int64, acquisition time
    sequence: np.ndarray  # (n,) uint64, device frame counter
    pressure_kpa: np.ndarray  # (n, rows, cols) float32
    temperature_c: np.ndarray  # (n, k) float32
    electrostatic: np.ndarray  # (n, m) float32, proximity 0-1

    def __post_init__(self) -> None:
        n = len(self.log_time_ns)
        if not (len(self.sequence) == len(self.pressure_kpa) == len(self.temperature_c) == len(self.electrostatic) == n):
            raise InvalidDataError("frame arrays differ in length")
        if self.pressure_kpa.ndim != 3 or self.temperature_c.ndim != 2 or self.electrostatic.ndim != 2:
            raise InvalidDataError("pressure must be (n, rows, cols), temperature and electrostatic (n, k)")

    def __len__(self) -> int:
        return len(self.log_time_ns)

    @property
    def rows(self) -> int:
        return int(self.pressure_kpa.shape[1])

    @property
    def cols(self) -> int:
        return int(self.pressure_kpa.shape[2])

    def __getitem__(self, index: slice) -> FrameBlock:
        return FrameBlock(
            self.log_time_ns[index],
            self.sequence[index],
            self.pressure_kpa[index],
            self.temperature_c[index],
            self.electrostatic[index],
        )

    @classmethod
    def empty(cls, layout: SkinLayout) -> FrameBlock:
        return cls(
            np.zeros(0, np.int64),
            np.zeros(0, np.uint64),
            np.zeros((0, layout.rows, layout.cols), np.float32),
            np.zeros((0, layout.temperature_count), np.float32),
            np.zeros((0, layout.electrostatic_count), np.float32),
        )

    @classmethod
    def concat(cls, blocks: list[FrameBlock]) -> FrameBlock:
        if not blocks:
            raise InvalidDataError("no frames")
        shapes = {(b.pressure_kpa.shape[1:], b.temperature_c.shape[1], b.electrostatic.shape[1]) for b in blocks}
        if len(shapes) > 1:
            raise LayoutMismatchError(f"frames change shape within the stream: {sorted(shapes)}")
        return cls(*(np.concatenate([getattr(b, f) for b in blocks]) for f in _BLOCK_FIELDS))

    def nonfinite_rows(self) -> np.ndarray:
        """Indices of frames holding NaN or infinite values."""
        bad = ~np.isfinite(self.pressure_kpa).all(axis=(1, 2))
        bad |= ~np.isfinite(self.temperature_c).all(axis=1)
        bad |= ~np.isfinite(self.electrostatic).all(axis=1)
        return np.flatnonzero(bad)


PEAK_HOLD_S = 0.05  # `recording_peak`: a peak counts when the pressure holds it this long


def recording_peak(frame_peaks: np.ndarray, *, rate_hz: float, hold_s: float = PEAK_HOLD_S) -> float:
    """The scale of an uncalibrated recording: the highest pressure its per-frame (or per-step) peak
    holds for `hold_s` (at least 2 frames), 0 for no frames. Why not the maximum: one glitching frame
    would set it. Why not a high quantile: it depends on how much of the recording is touch (a long
    log with a few touches has its 99th percentile in the noise). A held peak is neither: it needs
    only one real touch, and a spike shorter than `hold_s` cannot set it."""
    peaks = np.asarray(frame_peaks, np.float64)
    if not len(peaks):
        return 0.0
    width = min(len(peaks), max(2, int(round(hold_s * rate_hz)) if rate_hz > 0 else 2))
    held = np.lib.stride_tricks.sliding_window_view(peaks, width).min(axis=1)
    return float(max(held.max(), 0.0))


def step_held_peaks(frame_peaks: np.ndarray, log_time_ns: np.ndarray, *, origin_ns: int, step_ns: int, n_steps: int,
                    rate_hz: float, hold_s: float = PEAK_HOLD_S) -> np.ndarray:
    """(n_steps,) per model step, the highest pressure the frames' peaks hold for `hold_s` from a
    frame of that step on (`recording_peak`'s rule): the recorded peak of any run of steps is the
    maximum over them, as `import` would record it for a capture cut there (0: no frame)."""
    peaks = np.asarray(frame_peaks, np.float64)
    out = np.zeros(n_steps)
    if not len(peaks) or n_steps <= 0:
        return out
    width = min(len(peaks), max(2, int(round(hold_s * rate_hz)) if rate_hz > 0 else 2))
    held = np.lib.stride_tricks.sliding_window_view(peaks, width).min(axis=1)
    step = (np.asarray(log_time_ns[:len(held)], np.int64) - origin_ns) // step_ns
    keep = (step >= 0) & (step < n_steps)
    np.maximum.at(out, step[keep], np.maximum(held[keep], 0.0))
    return out


_BLOCK_FIELDS = ("log_time_ns", "sequence", "pressure_kpa", "temperature_c", "electrostatic")


@dataclass(frozen=True)
class TouchLabel:
    """A labelled segment of touch, [start_time_ns, end_time_ns)."""

    class_name: str
    start_time_ns: int
    end_time_ns: int
    source: int = wk.LABEL_SOURCE_SYNTHETIC
    gesture: str = ""
    class_id: int = field(default=-1)

    def __post_init__(self) -> None:
        if self.class_id < 0 and self.class_name in wk.EMOTIONS:
            object.__setattr__(self, "class_id", wk.EMOTIONS.index(self.class_name))
        if self.end_time_ns < self.start_time_ns:
            raise InvalidDataError(f"label {self.class_name!r} ends before it starts")
