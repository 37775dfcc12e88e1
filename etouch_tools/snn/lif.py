"""The leaky integrate-and-fire (LIF) core: one definition, a numpy path and a torch path.

Exact semantics (per neuron, per time step t, all in float32; v[-1] = 0):

    I[t] = W @ x[t] + b                  input current (x: binary spikes of the layer below)
    h[t] = beta * v[t-1] + I[t]          decay, then integrate (a float32 multiply, then an add)
    s[t] = 1 if h[t] > threshold else 0  fire (strictly greater)
    v[t] = 0 if s[t] else h[t]           reset to zero in the same step

Reset-to-zero makes the order of reset and threshold unambiguous: it equals snnTorch's
`Leaky(reset_mechanism="zero")` with either `reset_delay`, and it is the reset NIR encodes.
Training uses the ATan surrogate dS/dh = (alpha/2) / (1 + (pi*alpha/2 * (h - threshold))^2)
with the reset detached (no gradient through the reset mask).

Bit-exact numpy/torch agreement: the weights are quantised to multiples of 2^-20 with
|w| < 8 (`quantise`), and at inference the currents are computed in float64, where every such
sum of up to 2^24 terms is exact whatever the summation order of the BLAS; the float64 result is
then rounded once to float32. The scan is the same sequence of float32 operations in both paths.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

BETA = 0.9
THRESHOLD = 1.0
SURROGATE_ALPHA = 2.0
QUANT_BITS = 20  # weights are integer multiples of 2^-QUANT_BITS
WEIGHT_LIMIT = 8.0

SEMANTICS = {
    "current": "I[t] = W @ x[t] + b (inference: float64 sum of 2^-20-quantised float32 weights, exact, then rounded to float32)",
    "integrate": "h[t] = beta * v[t-1] + I[t] (float32 multiply, then float32 add; v[-1] = 0)",
    "fire": "s[t] = 1 if h[t] > threshold else 0",
    "reset": "v[t] = 0 if s[t] else h[t] (reset to zero, same step; = snnTorch Leaky(reset_mechanism='zero'), either reset_delay)",
    "surrogate": "ATan: dS/dh = (alpha/2) / (1 + (pi*alpha/2 * (h - threshold))^2); reset mask detached",
    "readout": "class logits = output spike counts over the window; probabilities = softmax(counts)",
}


def quantise(weights: np.ndarray) -> np.ndarray:
    """Round to multiples of 2^-20 within (-8, 8): exactly representable in float32, and float64
    sums of them are exact, so every GEMM order gives the same currents."""
    scale = float(2**QUANT_BITS)
    limit = WEIGHT_LIMIT - 1.0 / scale
    q = np.round(np.clip(np.asarray(weights, np.float64), -limit, limit) * scale) / scale
    return q.astype(np.float32)


def is_quantised(weights: np.ndarray) -> bool:
    w = np.asarray(weights, np.float64) * 2**QUANT_BITS
    return bool(np.all(w == np.round(w)) and np.all(np.abs(weights) < WEIGHT_LIMIT))


# -- numpy -------------------------------------------------------------------------------------


def currents_numpy(spikes: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """(..., n_in) binary spikes -> (..., n_out) float32 currents, exact in float64 then rounded."""
    flat = spikes.reshape(-1, spikes.shape[-1]).astype(np.float64)
    cur = flat @ weight.astype(np.float64).T
    cur += bias.astype(np.float64)
    return cur.astype(np.float32).reshape(*spikes.shape[:-1], weight.shape[0])


def lif_scan_numpy(current: np.ndarray, *, beta: float = BETA, threshold: float = THRESHOLD) -> np.ndarray:
    """(T, B, N) float32 currents -> (T, B, N) bool spikes (the semantics in the module docstring)."""
    current = np.ascontiguousarray(current, dtype=np.float32)
    steps = current.shape[0]
    spikes = np.empty(current.shape, dtype=bool)
    v = np.zeros(current.shape[1:], np.float32)
    b = np.float32(beta)
    th = np.float32(threshold)
    for t in range(steps):
        np.multiply(v, b, out=v)
        np.add(v, current[t], out=v)
        np.greater(v, th, out=spikes[t])
        np.copyto(v, np.float32(0.0), where=spikes[t])
    return spikes


# -- torch -------------------------------------------------------------------------------------


def lif_scan_torch(current: Any, *, beta: float = BETA, threshold: float = THRESHOLD) -> Any:
    """(T, B, N) float32 torch currents -> (T, B, N) bool spikes, no autograd (inference)."""
    import torch

    b = torch.tensor(beta, dtype=torch.float32)
    th = torch.tensor(threshold, dtype=torch.float32)
    zero = torch.zeros((), dtype=torch.float32)
    v = torch.zeros(current.shape[1:], dtype=torch.float32)
    out = []
    for c in current.unbind(0):
        h = v * b + c
        s = h > th
        v = torch.where(s, zero, h)
        out.append(s)
    return torch.stack(out)


def _surrogate_grad(h: Any, threshold: float, alpha: float) -> Any:
    x = (math.pi * alpha / 2.0) * (h - threshold)
    return (alpha / 2.0) / (1.0 + x * x)


def make_lif_function() -> Any:
    """The training LIF as a torch autograd Function: forward scan without a graph, analytic BPTT."""
    import torch

    class LIFScan(torch.autograd.Function):
        @staticmethod
        def forward(ctx: Any, current: Any, beta: float, threshold: float, alpha: float) -> Any:
            b = torch.tensor(beta, dtype=current.dtype)
            th = torch.tensor(threshold, dtype=current.dtype)
            v = torch.zeros(current.shape[1:], dtype=current.dtype)
            hs, ss = [], []
            for c in current.unbind(0):
                h = v * b + c
                s = (h > th).to(current.dtype)
                v = h * (1.0 - s)
                hs.append(h)
                ss.append(s)
            h_all, s_all = torch.stack(hs), torch.stack(ss)
            ctx.save_for_backward(h_all, s_all)
            ctx.cfg = (beta, threshold, alpha)
            return s_all

        @staticmethod
        def backward(ctx: Any, grad_spikes: Any) -> Any:
            h_all, s_all = ctx.saved_tensors
            beta, threshold, alpha = ctx.cfg
            sg = _surrogate_grad(h_all, threshold, alpha) * grad_spikes
            keep = 1.0 - s_all
            grads = []
            g_v = torch.zeros_like(h_all[0])
            for t in range(h_all.shape[0] - 1, -1, -1):
                g_h = sg[t] + g_v * keep[t]
                grads.append(g_h)
                g_v = beta * g_h
            grads.reverse()
            return torch.stack(grads), None, None, None

    return LIFScan


_LIF_FN: Any = None


def lif_train(current: Any, *, beta: float = BETA, threshold: float = THRESHOLD, alpha: float = SURROGATE_ALPHA) -> Any:
    """Differentiable LIF scan: (T, B, N) float currents -> (T, B, N) float spikes {0, 1}."""
    global _LIF_FN
    if _LIF_FN is None:
        _LIF_FN = make_lif_function()
    return _LIF_FN.apply(current, beta, threshold, alpha)
