"""What a recorder saw on the wire: frames, drops, duplicates, reordering, malformed packets, clock drift."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

SEQUENCE_RESET_GAP = 1 << 16  # a sequence this far below the newest one means the device restarted
PAUSE_S = 0.5  # no frame for this long while the device was streaming counts as a pause


@dataclass
class RecorderStats:
    """Counters of one recording. Drops are sequence numbers never received, between the first and
    the newest frame of each device run (a restart of the device's counter begins a new run)."""

    frames_received: int = 0  # valid frames, duplicates included
    frames_written: int = 0
    duplicates: int = 0
    reordered: int = 0  # arrived after a frame with a higher sequence number
    malformed: int = 0
    malformed_reasons: dict[str, int] = field(default_factory=dict)
    sequence_resets: int = 0
    pauses: int = 0
    longest_pause_s: float = 0.0
    first_sequence: int | None = None
    last_sequence: int | None = None  # the highest sequence of the current run
    _run_first: int | None = None
    _run_unique: int = 0
    _closed_runs_drops: int = 0
    _seen: set[int] = field(default_factory=set)
    _last_arrival_s: float | None = None
    _clock: ClockFit = field(default_factory=lambda: ClockFit())

    # -- per frame ----------------------------------------------------------------------------

    def frame(self, sequence: int, *, device_time_us: int, host_time_ns: int, host_mono_s: float) -> bool:
        """Account one valid frame; False when it is a duplicate (not to be written)."""
        self.frames_received += 1
        self._note_arrival(host_mono_s)
        if self.last_sequence is not None and sequence < self.last_sequence - SEQUENCE_RESET_GAP:
            self._close_run()
            self.sequence_resets += 1
            self._clock.reset()
        if sequence in self._seen:
            self.duplicates += 1
            return False
        if self._run_first is None:
            self._run_first = sequence
            self.first_sequence = sequence if self.first_sequence is None else self.first_sequence
        elif sequence < self.last_sequence:  # type: ignore[operator]
            self.reordered += 1
        self._run_first = min(self._run_first, sequence)
        self.last_sequence = sequence if self.last_sequence is None else max(self.last_sequence, sequence)
        self._seen.add(sequence)
        self._run_unique += 1
        if len(self._seen) > 4 * SEQUENCE_RESET_GAP:  # keep memory bounded on long sessions
            horizon = self.last_sequence - SEQUENCE_RESET_GAP
            self._seen = {s for s in self._seen if s >= horizon}
        self._clock.add(device_time_us, host_time_ns)
        return True

    def bad_packet(self, reason: str) -> None:
        self.malformed += 1
        key = reason.split(" (")[0]
        self.malformed_reasons[key] = self.malformed_reasons.get(key, 0) + 1

    def _note_arrival(self, host_mono_s: float) -> None:
        if self._last_arrival_s is not None:
            gap_s = host_mono_s - self._last_arrival_s
            if gap_s >= PAUSE_S:
                self.pauses += 1
                self.longest_pause_s = max(self.longest_pause_s, gap_s)
        self._last_arrival_s = host_mono_s

    def new_run(self) -> None:
        """The device began a new run (a confirmed jump the sequence alone does not show)."""
        if self._run_first is not None:
            self._close_run()
            self.sequence_resets += 1
            self._clock.reset()

    def _close_run(self) -> None:
        self._closed_runs_drops += self._run_drops()
        self._run_first, self.last_sequence, self._run_unique = None, None, 0
        self._seen = set()

    def _run_drops(self) -> int:
        if self._run_first is None or self.last_sequence is None:
            return 0
        return (self.last_sequence - self._run_first + 1) - self._run_unique

    # -- results -------------------------------------------------------------------------------

    @property
    def drops(self) -> int:
        return self._closed_runs_drops + self._run_drops()

    @property
    def clock_drift_ppm(self) -> float | None:
        return self._clock.drift_ppm()

    def as_dict(self) -> dict[str, Any]:
        drift = self.clock_drift_ppm
        return {
            "frames_received": self.frames_received,
            "frames_written": self.frames_written,
            "drops": self.drops,
            "duplicates": self.duplicates,
            "reordered": self.reordered,
            "malformed": self.malformed,
            "malformed_reasons": dict(self.malformed_reasons),
            "sequence_resets": self.sequence_resets,
            "pauses": self.pauses,
            "longest_pause_s": round(self.longest_pause_s, 3),
            "first_sequence": self.first_sequence,
            "last_sequence": self.last_sequence,
            "device_clock_drift_ppm": None if drift is None else round(drift, 2),
            "arrival_jitter_ms": self._clock.jitter_ms(),
        }


class ClockFit:
    """Device clock against host clock.

    Network and scheduling delays only ever add to the arrival time, so the drift is the slope of
    the lower envelope of (host - device) offsets: a least-squares line through the smallest offset
    of every `window_s` of device time. The scatter of all offsets around it is the arrival jitter.
    """

    def __init__(self, window_s: float = 0.5) -> None:
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self._x0_us: int | None = None
        self._y0_ns = 0
        self._window: int | None = None
        self._window_min: tuple[float, float] | None = None
        self._env = _LineFit()
        self._raw = _LineFit()

    def add(self, device_time_us: int, host_time_ns: int) -> None:
        if self._x0_us is None:
            self._x0_us, self._y0_ns = device_time_us, host_time_ns - device_time_us * 1000
        x = (device_time_us - self._x0_us) * 1e-6  # s of device time
        y = (host_time_ns - device_time_us * 1000 - self._y0_ns) * 1e-3  # us of offset change
        self.n += 1
        self._raw.add(x, y)
        window = int(x // self.window_s)
        if window != self._window:
            if self._window_min is not None:
                self._env.add(*self._window_min)
            self._window, self._window_min = window, (x, y)
        elif y < self._window_min[1]:  # type: ignore[index]
            self._window_min = (x, y)

    def drift_ppm(self) -> float | None:
        """How fast the device clock runs against the host's, ppm (positive: device fast);
        None until three windows are complete."""
        slope = self._env.slope() if self._env.n >= 3 else None
        return None if slope is None else -slope

    def jitter_ms(self) -> float | None:
        """Standard deviation of the offset around its own best line, ms."""
        resid = self._raw.residual_var()
        return None if resid is None else round(resid**0.5 / 1000, 3)


class _LineFit:
    def __init__(self) -> None:
        self.n = 0
        self.sx = self.sy = self.sxx = self.sxy = self.syy = 0.0

    def add(self, x: float, y: float) -> None:
        self.n += 1
        self.sx += x
        self.sy += y
        self.sxx += x * x
        self.sxy += x * y
        self.syy += y * y

    def slope(self) -> float | None:
        if self.n < 2:
            return None
        var_x = self.sxx - self.sx * self.sx / self.n
        return None if var_x <= 1e-12 else (self.sxy - self.sx * self.sy / self.n) / var_x

    def residual_var(self) -> float | None:
        slope = self.slope()
        if slope is None:
            return None
        var_y = self.syy / self.n - (self.sy / self.n) ** 2
        var_x = self.sxx / self.n - (self.sx / self.n) ** 2
        return max(var_y - slope * slope * var_x, 0.0)
