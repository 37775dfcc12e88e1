"""The one frame-rate rule: a rate is the median of the frame intervals (robust to gaps and bursts),
and is shown as such ("median"). `info`, the layout `import` writes and the viewer use it."""

from __future__ import annotations

import numpy as np

MAX_INTERVALS_PER_BLOCK = 8192  # a summary keeps at most this many intervals of each block


def median_interval_ns(intervals_ns: np.ndarray) -> float:
    """The median of positive frame intervals; 0 when there is none."""
    positive = intervals_ns[intervals_ns > 0]
    return float(np.median(positive)) if len(positive) else 0.0


def median_rate_hz(times_ns: np.ndarray) -> float:
    """Frames per second from the median interval of increasing times; 0 with fewer than two."""
    interval = median_interval_ns(np.diff(np.asarray(times_ns, np.int64))) if len(times_ns) > 1 else 0.0
    return 1e9 / interval if interval > 0 else 0.0


class IntervalSample:
    """Frame intervals collected block by block (bounded: a strided sample of a long block)."""

    def __init__(self) -> None:
        self._parts: list[np.ndarray] = []
        self._last: int | None = None

    def add(self, times_ns: np.ndarray) -> None:
        times = np.asarray(times_ns, np.int64)
        if not len(times):
            return
        joined = times if self._last is None else np.concatenate([[self._last], times])
        diffs = np.diff(joined)
        step = max(1, len(diffs) // MAX_INTERVALS_PER_BLOCK)
        self._parts.append(diffs[::step])
        self._last = int(times[-1])

    def rate_hz(self) -> float:
        interval = median_interval_ns(np.concatenate(self._parts)) if self._parts else 0.0
        return 1e9 / interval if interval > 0 else 0.0
