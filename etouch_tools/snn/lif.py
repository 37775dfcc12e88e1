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

Bit-exact numpy/torch agreement: the weights and biases are quantised to multiples of 2^-12
with |w| < 8 (`quantise`). The inputs are binary, so every partial sum of a current is a multiple
of 2^-12 whose magnitude is at most the neuron's sum of |weights| + |bias|: under 2^12 always for up
to 511 inputs (192 or 480 with the rate and ON/OFF encoders), and checked when a model loads for
more (the 600 of `rate+delta+global`): at most 24 significant bits, exactly representable in float32.
So the float32 GEMM is exact whatever the BLAS's summation order or FMA use, and numpy and torch
give the same currents; the scan is the same sequence of float32 operations in both paths.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

BETA = 0.9
THRESHOLD = 1.0
SURROGATE_ALPHA = 2.0
QUANT_BITS = 12  # weights are integer multiples of 2^-QUANT_BITS
WEIGHT_LIMIT = 8.0

SEMANTICS = {
    "current": "I[t] = W @ x[t] + b in float32; W, b multiples of 2^-12 with |w| < 8, x binary: every sum is exact",
    "integrate": "h[t] = beta * v[t-1] + I[t] (float32 multiply, then float32 add; v[-1] = 0)",
    "fire": "s[t] = 1 if h[t] > threshold else 0",
    "reset": "v[t] = 0 if s[t] else h[t] (reset to zero, same step; = snnTorch Leaky(reset_mechanism='zero'), either reset_delay)",
    "surrogate": "ATan: dS/dh = (alpha/2) / (1 + (pi*alpha/2 * (h - threshold))^2); reset mask detached",
    "readout": "class logits = output spike counts over the window; probabilities = softmax(counts)",
}


def quantise(weights: np.ndarray) -> np.ndarray:
    """Round to multiples of 2^-12 within (-8, 8): with binary inputs every current sum is then
    exact in float32, so any GEMM order gives the same currents."""
    scale = float(2**QUANT_BITS)
    limit = WEIGHT_LIMIT - 1.0 / scale
    q = np.round(np.clip(np.asarray(weights, np.float64), -limit, limit) * scale) / scale
    return q.astype(np.float32)


def is_quantised(weights: np.ndarray) -> bool:
    w = np.asarray(weights, np.float64) * 2**QUANT_BITS
    return bool(np.all(w == np.round(w)) and np.all(np.abs(weights) < WEIGHT_LIMIT))


# -- numpy -------------------------------------------------------------------------------------


def currents_numpy(spikes: np.ndarray, weight_t: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """(..., n_in) binary spikes, (n_in, n_out) quantised weights -> (..., n_out) float32 currents (exact)."""
    flat = spikes.reshape(-1, spikes.shape[-1]).astype(np.float32)
    cur = flat @ weight_t
    cur += bias
    return cur.reshape(*spikes.shape[:-1], weight_t.shape[1])


def lif_scan_numpy(current: np.ndarray, *, beta: float = BETA, threshold: float = THRESHOLD) -> np.ndarray:
    """(T, B, N) float32 currents -> (T, B, N) bool spikes (the semantics in the module docstring)."""
    current = np.ascontiguousarray(current, dtype=np.float32)
    spikes = np.empty(current.shape, dtype=bool)
    v = np.zeros(current.shape[1:], np.float32)
    b, th, zero = np.float32(beta), np.float32(threshold), np.float32(0.0)
    mul, add, greater, copyto = np.multiply, np.add, np.greater, np.copyto  # local names: this loop is the latency
    for c, s in zip(current, spikes):
        mul(v, b, out=v)
        add(v, c, out=v)
        greater(v, th, out=s)
        copyto(v, zero, where=s)
    return spikes


def network_numpy(spikes_tbn: np.ndarray, w1_t: np.ndarray, b1: np.ndarray, w2_t: np.ndarray, b2: np.ndarray, *,
                  beta: float = BETA, threshold: float = THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """Both layers in one time loop: (T, B, n_in) bool -> (hidden (T, B, H), output (T, B, O)) bool.

    Each neuron sees the same float32 operations as in `lif_scan_numpy` layer by layer, but the
    loop makes five numpy calls per step for both layers instead of eight (per-call overhead is
    the batch-1 latency). The state vector is [output O | hidden H | one]: the output layer runs
    one step behind the hidden layer; the reset multiplies by keep = (h <= threshold); and the
    output current comes from the hidden keep mask in one matmul,
    W2 @ (1 - keep) + b2 = [-W2 | b2 + W2 @ 1] @ [keep | 1], exact (multiples of 2^-12, see `quantise`).
    The "one" unit gets no current, so it never fires and its keep stays 1.
    """
    steps, batch, _ = spikes_tbn.shape
    n_out, n_hid = w2_t.shape[1], w1_t.shape[1]
    n = n_out + n_hid + 1
    cur = np.zeros((steps + 1, batch, n), np.float32)
    cur[:steps, :, n_out:n_out + n_hid] = currents_numpy(spikes_tbn, w1_t, b1)
    w2_keep = np.concatenate([-w2_t, (b2 + w2_t.sum(axis=0, dtype=np.float32))[None]]).astype(np.float32)
    keep = np.empty((steps + 1, batch, n), np.float32)
    v = np.zeros((batch, n), np.float32)
    b = np.full((batch, n), beta, np.float32)  # arrays, not scalars, and positional `out`:
    th = np.full((batch, n), threshold, np.float32)  # both save per-call overhead
    mul, add, less_equal, matmul = np.multiply, np.add, np.less_equal, np.matmul
    mul(v, b, v)
    add(v, cur[0], v)
    less_equal(v, th, keep[0])
    mul(v, keep[0], v)
    for t in range(1, steps + 1):
        c = cur[t]
        matmul(keep[t - 1, :, n_out:], w2_keep, c[:, :n_out])  # output-layer current for its step t - 1
        mul(v, b, v)
        add(v, c, v)
        less_equal(v, th, keep[t])
        mul(v, keep[t], v)
    hidden = keep[:steps, :, n_out:n_out + n_hid] == 0
    out = keep[1:, :, :n_out] == 0
    return hidden, out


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
