"""The one place imported pressure values are shaped: unit, sign and rest level.

`import` (captures and logs) passes every pressure block through a `PressureShaper`:

- the unit is one of `PRESSURE_UNITS` (`--pressure-unit`); pressure units other than kPa are
  converted to kPa (values and full scale), force, voltage and raw counts stay as they are (the
  model scales them by the full scale, else per recording: docs/import.md);
- `invert`: the values are negated (sensors whose reading falls when pressed);
- `tare_s`: each taxel's rest level, the median of its first `tare_s` seconds, is subtracted
  (after `invert`); values below the rest level stay negative (noise is not clipped away).

What comes out is checked: a share of clearly negative values, or a rest level far from zero,
becomes a note naming `--tare-s` and `--invert`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import SkinLayout, recording_peak

# --pressure-unit (any case) -> (unit written into the layout, factor to it)
PRESSURE_UNITS: dict[str, tuple[str, float]] = {
    "kpa": ("kPa", 1.0), "pa": ("kPa", 1e-3), "mpa": ("kPa", 1e3), "bar": ("kPa", 100.0), "mbar": ("kPa", 0.1),
    "psi": ("kPa", 6.894757),  # pressure: converted to kPa
    "n": ("N", 1.0), "mn": ("mN", 1.0), "g": ("g", 1.0),  # force (per taxel)
    "v": ("V", 1.0), "mv": ("mV", 1.0),  # a sensor's output voltage
    "raw": ("raw", 1.0), "counts": ("raw", 1.0),  # ADC counts, no unit
}
UNIT_LIST = "kPa, Pa, MPa, bar, mbar, psi (converted to kPa), N, mN, g (force), V, mV, raw or counts"
REST_CHECK_S = 1.0  # the rest level is checked over the first second (or the tare window)
NEGATIVE_TOLERANCE = 0.05  # a value below -5 % of the largest magnitude counts as negative
NEGATIVE_SHARE_NOTE = 0.01  # more than 1 % of values clearly negative: a note
REST_FAR = 0.25  # a rest level beyond a quarter of the value range is far from zero
SAMPLE_FRAMES = 64  # frames per block kept for the checks (bounded memory over hours)


def pressure_unit(text: str | None, *, default: str = "raw") -> tuple[str, float]:
    """(unit written, factor) for `--pressure-unit` (None: `default`); one line listing the units."""
    key = (text if text is not None else default).strip().lower()
    if key == "":
        key = "kpa"  # an empty unit reads as kPa downstream
    if key not in PRESSURE_UNITS:
        raise InvalidDataError(f"--pressure-unit {text!r}: not a known unit; use one of {UNIT_LIST}")
    return PRESSURE_UNITS[key]


@dataclass(frozen=True)
class PressureShaping:
    """What the user asked for; `check()` refuses bad values before anything is read."""

    unit: str | None = None
    full_scale: float | None = None
    tare_s: float | None = None
    invert: bool = False

    def check(self) -> None:
        if self.unit is not None:
            pressure_unit(self.unit)
        for name, value in (("--pressure-full-scale", self.full_scale), ("--tare-s", self.tare_s)):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise InvalidDataError(f"{name} must be a positive number (> 0); got {value:g}")

    @property
    def changes_values(self) -> bool:
        return self.invert or self.tare_s is not None


@dataclass(kw_only=True)
class ShapingOptions:
    """The pressure options every importer takes (captures and bags alike)."""

    pressure_unit: str | None = None  # default: what the source says, else "raw"
    pressure_full_scale: float | None = None  # in pressure_unit; default: the source's, else 0 (unknown)
    tare_s: float | None = None  # subtract each taxel's median over the first tare_s seconds
    invert: bool = False  # negate the values (a reading that falls when pressed)

    def shaping(self) -> PressureShaping:
        return PressureShaping(unit=self.pressure_unit, full_scale=self.pressure_full_scale, tare_s=self.tare_s,
                               invert=self.invert)


@dataclass
class PressureShaper:
    """Shapes one recording's pressure blocks in order. With a tare, blocks are held until the
    tare window is complete (its median is the rest level), then released shaped."""

    shaping: PressureShaping
    factor: float = 1.0
    source: str = ""
    _held: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    _rest: np.ndarray | None = None
    _t0: int | None = None
    _sample: list[np.ndarray] = field(default_factory=list)
    _lo: float = np.inf
    _hi: float = -np.inf
    rest_level: float | None = None  # median rest level over taxels, after shaping
    tare_short: bool = False  # the recording was shorter than the tare window

    def feed(self, times_ns: np.ndarray, values: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(times, values) blocks ready to write; `values` (n, ...) keeps its shape."""
        if self._t0 is None and len(times_ns):
            self._t0 = int(times_ns[0])
        if self.shaping.tare_s is None or self._rest is not None:
            return [self._shape(times_ns, values)]
        self._held.append((times_ns, values))
        if int(times_ns[-1]) - (self._t0 or 0) < self.shaping.tare_s * 1e9:
            return []
        return self._release()

    def flush(self) -> list[tuple[np.ndarray, np.ndarray]]:
        if not self._held:
            return []
        self.tare_short = True
        return self._release()

    def _release(self) -> list[tuple[np.ndarray, np.ndarray]]:
        times = np.concatenate([t for t, _ in self._held])
        values = np.concatenate([self._signed(v) for _, v in self._held])
        inside = times - (self._t0 or 0) < (self.shaping.tare_s or 0.0) * 1e9  # held only while a tare is asked
        self._rest = np.median(values[inside].reshape(int(inside.sum()), -1), axis=0)
        out = [self._shape(t, v) for t, v in self._held]
        self._held = []
        return out

    def _signed(self, values: np.ndarray) -> np.ndarray:
        x = np.asarray(values, np.float64)
        x = x * self.factor if self.factor != 1.0 else x
        return -x if self.shaping.invert else x

    def _shape(self, times_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.factor == 1.0 and not self.shaping.changes_values:  # nothing to change: only checked
            self._observe(times_ns, values)
            return times_ns, values
        x = self._signed(values)
        if self._rest is not None:
            x = (x.reshape(len(x), -1) - self._rest).reshape(x.shape)
        self._observe(times_ns, x)
        return times_ns, x.astype(np.float32)

    def _observe(self, times_ns: np.ndarray, x: np.ndarray) -> None:
        if not len(x):
            return
        flat = x.reshape(len(x), -1)
        self._lo, self._hi = min(self._lo, float(flat.min())), max(self._hi, float(flat.max()))
        self._sample.append(flat[:: max(1, len(flat) // SAMPLE_FRAMES)])
        if self.rest_level is None:
            window_s = max(REST_CHECK_S, self.shaping.tare_s or 0.0)
            first = flat[times_ns - self._t0 < window_s * 1e9]
            self.rest_level = float(np.median(np.median(first, axis=0))) if len(first) else None

    def negative_share(self) -> float:
        """Share of values clearly below zero (beyond the tolerance of the largest magnitude)."""
        if not self._sample:
            return 0.0
        sample = np.concatenate(self._sample)
        tolerance = NEGATIVE_TOLERANCE * max(abs(self._lo), abs(self._hi))
        return float(np.mean(sample < -tolerance)) if tolerance > 0 else 0.0

    def rest_far(self) -> bool:
        span = self._hi - self._lo
        return self.rest_level is not None and abs(self.rest_level) > REST_FAR * span and self.rest_level != 0

    def notes(self, unit: str) -> list[str]:
        """What the user must see on the console: values that do not look like pressure, what was done."""
        where = f"{self.source}: " if self.source else ""
        notes = []
        if self.shaping.tare_s is not None and self._rest is not None:
            short = " (the recording is shorter: its whole length)" if self.tare_short else ""
            notes.append(f"{where}pressure tared: each taxel's median over the first {self.shaping.tare_s:g} s{short} "
                         f"subtracted (rest levels {float(self._rest.min()):.4g} to {float(self._rest.max()):.4g} {unit})")
        share = self.negative_share()
        looks = []
        if share > NEGATIVE_SHARE_NOTE:
            looks.append(f"{100 * share:.0f} % of the values are negative")
        if self.rest_far():
            looks.append(f"the rest level is {self.rest_level:.4g} {unit}, far from zero "
                         f"(values {self._lo:.4g} to {self._hi:.4g})")
        if looks:
            hint = []
            if self.shaping.tare_s is None:
                hint.append("--tare-s S subtracts each taxel's rest level (its median over the first S seconds)")
            if share > NEGATIVE_SHARE_NOTE:
                hint.append("--invert is for sensors whose reading falls when pressed")
            notes.append(f"{where}this does not look like pressure: {' and '.join(looks)}"
                         + (f"; {'; '.join(hint)}" if hint else ""))
        return notes


def uncalibrated_note(unit: str, full_scale: float) -> str | None:
    """The note for pressure the model will scale per recording (no kPa, no full scale)."""
    if unit.strip().lower() in ("kpa", "") or full_scale > 0:
        return None
    return (f"pressure in {unit!r} without a full scale: classify, train and evaluate normalise it per recording, "
            "by its peak recorded in the session (the highest pressure held for 50 ms: one gain for the whole file "
            "and every segment cut from it); --pressure-full-scale keeps its scale")


class PeakTracker:
    """The per-frame peaks of one recording as it is written, for its recorded scale
    (`session.model.recording_peak`, computed once over the whole recording)."""

    def __init__(self) -> None:
        self._peaks: list[np.ndarray] = []

    def feed(self, pressure: np.ndarray) -> None:
        """(n, rows, cols) shaped pressure (its final unit, sign and tare)."""
        if len(pressure):
            self._peaks.append(np.asarray(pressure, np.float64).reshape(len(pressure), -1).max(axis=1))

    def peak(self, *, rate_hz: float) -> float:
        """The recording's peak so far (0: no frames, or nothing above 0)."""
        return recording_peak(np.concatenate(self._peaks) if self._peaks else np.zeros(0), rate_hz=rate_hz)


def with_recorded_peak(layout: SkinLayout, pressure: np.ndarray) -> SkinLayout:
    """An uncalibrated layout with the peak of the whole recording's pressure (n, rows, cols);
    calibrated layouts (kPa, or a full scale) need none and are returned as they are."""
    if not layout.pressure_uncalibrated:
        return layout
    tracker = PeakTracker()
    tracker.feed(pressure)
    return replace(layout, pressure_peak=tracker.peak(rate_hz=layout.sample_rate_hz))
