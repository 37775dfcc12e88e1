"""The LIF network as one compiled loop (numba), for batch-1 latency: same spikes as `lif`.

Per neuron and step it does the float32 operations of `lif.SEMANTICS` in the same order
(multiply by beta, add the current, compare, reset to zero); numba does not contract a multiply
and an add into an FMA unless fastmath is asked for, which it is not here. The currents are
sums of 2^-12-quantised weights over the inputs that spiked: exact in any order (see `lif`).
Optional: without numba installed, `available()` is False and callers use the numpy path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_KERNEL: Any = None
_ERROR = ""


def available() -> bool:
    return _kernel() is not None


def _kernel() -> Any:
    global _KERNEL, _ERROR
    if _KERNEL is None and not _ERROR:
        try:
            import numba
        except ImportError as exc:  # optional dependency
            _ERROR = str(exc)
            return None

        @numba.njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]  # numba is not analysed
        def network(spikes: np.ndarray, w1_t: np.ndarray, b1: np.ndarray, w2_t: np.ndarray, b2: np.ndarray,
                    beta: float, threshold: float, hidden: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
            steps, batch, n_in = spikes.shape
            n_hid = w1_t.shape[1]
            n_out = w2_t.shape[1]
            zero = np.float32(0.0)
            v1 = np.empty(n_hid, np.float32)
            v2 = np.empty(n_out, np.float32)
            c1 = np.empty(n_hid, np.float32)
            c2 = np.empty(n_out, np.float32)
            for b in range(batch):
                v1[:] = zero
                v2[:] = zero
                for t in range(steps):
                    c1[:] = b1
                    for i in range(n_in):
                        if spikes[t, b, i]:
                            for h in range(n_hid):
                                c1[h] += w1_t[i, h]
                    c2[:] = b2
                    for h in range(n_hid):
                        x = v1[h] * beta + c1[h]
                        fired = x > threshold
                        hidden[t, b, h] = fired
                        v1[h] = zero if fired else x
                        if fired:
                            for o in range(n_out):
                                c2[o] += w2_t[h, o]
                    for o in range(n_out):
                        x = v2[o] * beta + c2[o]
                        fired = x > threshold
                        out[t, b, o] = fired
                        v2[o] = zero if fired else x

        _KERNEL = network
    return _KERNEL


def network_numba(spikes_tbn: np.ndarray, w1_t: np.ndarray, b1: np.ndarray, w2_t: np.ndarray, b2: np.ndarray, *,
                  beta: float, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(T, B, n_in) bool -> (hidden (T, B, H), output (T, B, O)) bool; RuntimeError without numba."""
    kernel = _kernel()
    if kernel is None:
        raise RuntimeError(f"numba is not available ({_ERROR})")
    steps, batch, _ = spikes_tbn.shape
    hidden = np.empty((steps, batch, w1_t.shape[1]), np.bool_)
    out = np.empty((steps, batch, w2_t.shape[1]), np.bool_)
    kernel(np.ascontiguousarray(spikes_tbn), w1_t, b1, w2_t, b2, np.float32(beta), np.float32(threshold), hidden, out)
    return hidden, out
