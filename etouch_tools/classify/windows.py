"""Sliding windows over a stream of model steps. (The spike raster bit format is `session.codec`.)"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from etouch_tools.session.codec import pack_spikes, unpack_spikes  # noqa: F401 - the old home
from etouch_tools.snn.features import N_FEATURES, padded_window


@dataclass
class WindowBatch:
    features: np.ndarray  # (B, steps, 192) float32
    start_ns: np.ndarray  # (B,) int64, first instant each window covers
    end_ns: np.ndarray  # (B,) int64, end of each window (exclusive): the derived messages' log time


class Windower:
    """Push step features as they stream in; take fixed-size batches of windows out.

    A window covers `window_steps` consecutive steps; one starts every `hop_steps`. Batches have a
    fixed size (the last one excepted) so the rate coding draws the same random numbers whatever
    the block sizes of the input, which keeps a seeded run reproducible.
    """

    def __init__(self, *, window_steps: int, hop_steps: int, step_ns: int, batch_windows: int = 32) -> None:
        if window_steps < 1 or hop_steps < 1:
            raise ValueError("window and hop must be at least one step")
        self.window_steps, self.hop_steps, self.step_ns = window_steps, hop_steps, step_ns
        self.batch_windows = batch_windows
        self._feats = np.zeros((0, N_FEATURES), np.float32)
        self._ends = np.zeros(0, np.int64)
        self._first_step = 0  # absolute index of _feats[0]
        self._next_start = 0  # absolute index of the next window's first step
        self._ready: list[int] = []  # absolute start indices of complete windows not yet batched
        self.steps_seen = 0
        self.windows_made = 0

    def push(self, features: np.ndarray, step_end_ns: np.ndarray) -> Iterator[WindowBatch]:
        """Add steps; yield every full batch now complete."""
        if len(features):
            self._feats = np.concatenate([self._feats, np.asarray(features, np.float32)])
            self._ends = np.concatenate([self._ends, np.asarray(step_end_ns, np.int64)])
            self.steps_seen += len(features)
        while self._next_start + self.window_steps <= self.steps_seen:
            self._ready.append(self._next_start)
            self._next_start += self.hop_steps
        while len(self._ready) >= self.batch_windows:
            yield self._take(self.batch_windows)

    def finish(self) -> Iterator[WindowBatch]:
        """The last, partial batch; a stream shorter than one window gets one padded window."""
        if self._ready:
            yield self._take(len(self._ready))
        elif self.windows_made == 0 and self.steps_seen:
            yield self._padded()

    def _take(self, n: int) -> WindowBatch:
        starts = np.asarray(self._ready[:n]) - self._first_step
        del self._ready[:n]
        idx = starts[:, None] + np.arange(self.window_steps)
        batch = WindowBatch(
            self._feats[idx],
            self._ends[starts] - self.step_ns,
            self._ends[starts + self.window_steps - 1],
        )
        self.windows_made += n
        keep_from = (self._ready[0] if self._ready else self._next_start) - self._first_step
        keep_from = min(keep_from, len(self._feats))
        self._feats, self._ends = self._feats[keep_from:], self._ends[keep_from:]
        self._first_step += keep_from
        return batch

    def _padded(self) -> WindowBatch:
        """A short recording: one window padded as training pads it."""
        self.windows_made += 1
        return WindowBatch(
            padded_window(self._feats, self.window_steps)[None],
            np.array([self._ends[0] - self.step_ns], np.int64),
            np.array([self._ends[-1]], np.int64),
        )
