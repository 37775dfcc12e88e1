"""The numba kernels of `lif_numba` (what they do and why: its docstring). Imported only when
numba is: a module of its own, so that the kernels sit at module level, where numba's on-disk
cache finds them again in the next process (closures would be compiled anew each time)."""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

from etouch_tools.snn.lif import QUANT_BITS

ONES = np.uint64(0x0101010101010101)


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]  # numba is not analysed
def fired(flat: np.ndarray, words: np.ndarray, start: int, n: int, idx: np.ndarray) -> int:
    """Offsets (0..n-1) of the set bytes of flat[start:start + n] into idx (in any order); their count."""
    k = 0
    p = start
    end = start + n
    while p < end and (p & 7):
        if flat[p]:
            idx[k] = p - start
            k += 1
        p += 1
    while p + 8 <= end:
        nw = min(8, (end - p) >> 3)
        w0 = p >> 3
        any_set = np.uint64(0)
        for j in range(nw):
            any_set |= words[w0 + j]
        if any_set:
            base = p - start
            if any_set & ~ONES:  # a bool byte other than 0/1 (not made by numpy): byte by byte
                for q in range(8 * nw):
                    if flat[p + q]:
                        idx[k] = base + q
                        k += 1
            else:  # byte q of word j becomes bit 8q + j
                m = np.uint64(0)
                for j in range(nw):
                    m |= words[w0 + j] << np.uint64(j)
                while m:
                    bit = trailing_zeros(m)
                    idx[k] = base + ((bit & 7) << 3) + (bit >> 3)
                    k += 1
                    m &= m - np.uint64(1)
        p += 8 * nw
    while p < end:
        if flat[p]:
            idx[k] = p - start
            k += 1
        p += 1
    return k


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def network(spikes: np.ndarray, w1_units: np.ndarray, b1_units: np.ndarray, w2_t: np.ndarray, b2: np.ndarray,
            beta: float, threshold: float, hidden: np.ndarray, out: np.ndarray, counts: np.ndarray) -> None:
    batch, steps, n_in = spikes.shape
    n_hid = w1_units.shape[1]
    quantum = np.float32(2.0 ** -QUANT_BITS)
    n_out = w2_t.shape[1]
    flat = spikes.reshape(-1)
    words = flat[: (flat.shape[0] // 8) * 8].view(np.uint64)
    hflat = hidden.reshape(-1)
    hwords = hflat[: (hflat.shape[0] // 8) * 8].view(np.uint64)
    zero = np.float32(0.0)
    idx = np.empty(max(n_in, n_hid), np.int64)
    v1 = np.empty(n_hid, np.float32)  # separate arrays and plain loops: numba vectorises these, not slices of one
    c1 = np.empty(n_hid, np.int32)  # the input current in weight quanta: int16 rows, half the bytes of float32
    v2 = np.empty(n_out, np.float32)
    c2 = np.empty(n_out, np.float32)
    for b in range(batch):
        v1[:] = zero
        v2[:] = zero
        for o in range(n_out):
            counts[b, o] = 0
        for t in range(steps):
            k = fired(flat, words, (b * steps + t) * n_in, n_in, idx)
            for h in range(n_hid):
                c1[h] = b1_units[h]
            j = 0
            while j + 3 < k:  # four rows per pass over the currents
                r0, r1, r2, r3 = idx[j], idx[j + 1], idx[j + 2], idx[j + 3]
                for h in range(n_hid):
                    c1[h] += (np.int32(w1_units[r0, h]) + np.int32(w1_units[r1, h])) + \
                        (np.int32(w1_units[r2, h]) + np.int32(w1_units[r3, h]))
                j += 4
            while j < k:
                r0 = idx[j]
                for h in range(n_hid):
                    c1[h] += np.int32(w1_units[r0, h])
                j += 1
            row = hidden[b, t]
            for h in range(n_hid):
                x = v1[h] * beta + np.float32(c1[h]) * quantum  # = the float32 current, exactly
                spike = x > threshold
                row[h] = spike
                v1[h] = zero if spike else x
            k = fired(hflat, hwords, (b * steps + t) * n_hid, n_hid, idx)
            for o in range(n_out):
                c2[o] = b2[o]
            for j in range(k):
                r0 = idx[j]
                for o in range(n_out):
                    c2[o] += w2_t[r0, o]
            for o in range(n_out):
                x = v2[o] * beta + c2[o]
                spike = x > threshold
                out[b, t, o] = spike
                v2[o] = zero if spike else x
                counts[b, o] += spike


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def raw_uniform(raw: np.ndarray, j: int) -> np.float32:
    """Draw j of Generator.random(float32) from 64-bit PCG64 outputs: 24 bits of half a word, low half first."""
    bits = (raw[j >> 1] >> np.uint64((j & 1) * 32)) & np.uint64(0xFFFFFFFF)
    return np.float32(bits >> np.uint64(8)) * np.float32(1.0 / 16777216.0)


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def uniforms_from_raw(raw: np.ndarray, out: np.ndarray) -> None:
    flat = out.reshape(-1)
    for j in range(flat.shape[0]):
        flat[j] = raw_uniform(raw, j)


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def encode(windows: np.ndarray, raw: np.ndarray, draws: np.ndarray, n_delta: int, delta_threshold: float,
           out: np.ndarray) -> None:
    """rate (inputs 0..F-1: draw < feature; the draws from `raw` when it is not empty, else
    `draws`) then, if n_delta, the ON and OFF events of features 0..n_delta-1."""
    batch, steps, n_feat = windows.shape
    from_raw = raw.shape[0] > 0
    th = np.float32(delta_threshold)
    neg = -th
    scale = np.float32(1.0 / 16777216.0)
    low = np.uint64(0xFFFFFFFF)
    u = np.empty(n_feat, np.float32)
    change = np.empty(n_delta, np.float32)
    for b in range(batch):
        for t in range(steps):
            x = windows[b, t]
            row = out[b, t]
            first = (b * steps + t) * n_feat
            if not from_raw:
                u[:] = draws[b, t]
            elif (first | n_feat) & 1:
                for i in range(n_feat):
                    u[i] = raw_uniform(raw, first + i)
            else:  # whole words: the low half, then the high half
                for i in range(n_feat >> 1):
                    word = raw[(first >> 1) + i]
                    u[2 * i] = np.float32((word & low) >> np.uint64(8)) * scale
                    u[2 * i + 1] = np.float32(word >> np.uint64(40)) * scale
            for i in range(n_feat):
                row[i] = u[i] < x[i]
            if t == 0:  # x[-1] = 0: the change is x itself (x - 0 compares alike)
                change[:] = x[:n_delta]
            else:
                prev = windows[b, t - 1]
                for i in range(n_delta):
                    change[i] = x[i] - prev[i]
            # separate single-store loops: numba vectorises these, not one loop storing twice
            on = row[n_feat:n_feat + n_delta]
            for i in range(n_delta):
                on[i] = change[i] > th
            off = row[n_feat + n_delta:n_feat + 2 * n_delta]
            for i in range(n_delta):
                off[i] = change[i] < neg


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def encode_network(windows: np.ndarray, raw: np.ndarray, draws: np.ndarray, n_delta: int, delta_threshold: float,
                   w1_units: np.ndarray, b1_units: np.ndarray, w2_t: np.ndarray, b2: np.ndarray, beta: float,
                   threshold: float, spikes: np.ndarray, hidden: np.ndarray, out: np.ndarray, counts: np.ndarray) -> None:
    encode(windows, raw, draws, n_delta, delta_threshold, spikes)
    network(spikes, w1_units, b1_units, w2_t, b2, beta, threshold, hidden, out, counts)
