"""Per-step global series of a pressure image: total load, contact area, load-weighted centroid.

The one home of these series: the touch features (`learn.touch_features`, on raw step pressure)
and the SNN's global input channels (`snn.encode`, on normalised pressure) both read them here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etouch_tools import wellknown as wk

ROWS, COLS = wk.CANONICAL_ROWS, wk.CANONICAL_COLS
_RR, _CC = np.meshgrid(np.arange(ROWS), np.arange(COLS), indexing="ij")


@dataclass(frozen=True)
class PressureSeries:
    """Series over steps, each of shape (..., n): the pressure's leading axes."""

    load: np.ndarray  # sum of the taxels
    area: np.ndarray  # share of the taxels above `contact`
    row: np.ndarray  # load-weighted centroid row (0 .. ROWS - 1); 0 where there is no load
    col: np.ndarray  # load-weighted centroid column (0 .. COLS - 1)


def pressure_series(pressure: np.ndarray, *, contact: float) -> PressureSeries:
    """(..., n, ROWS * COLS) non-negative pressure (row-major 12 x 12) -> its PressureSeries."""
    p = np.asarray(pressure)
    grid = p.reshape(*p.shape[:-1], ROWS, COLS)
    load = p.sum(axis=-1)
    w = np.maximum(load, 1e-9)
    return PressureSeries(load=load, area=(p > contact).mean(axis=-1),
                          row=(grid * _RR).sum(axis=(-2, -1)) / w, col=(grid * _CC).sum(axis=(-2, -1)) / w)
