"""Rate coding: each input fires in a step with probability equal to its normalised amplitude.

numpy's generator, not torch.bernoulli: it is several times faster at these sizes, and one
generator makes the spikes identical for the numpy and torch inference paths.
"""

from __future__ import annotations

import numpy as np


def rate_encode(features: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(..., n) features in [0, 1] -> bool spikes of the same shape: spike iff u < feature, u ~ U[0, 1).

    Values outside [0, 1] act as 0 (never fires) and 1 (always fires)."""
    features = np.asarray(features, dtype=np.float32)
    return rng.random(features.shape, dtype=np.float32) < features
