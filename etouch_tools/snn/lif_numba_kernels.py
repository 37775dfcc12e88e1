"""The numba kernels of `lif_numba` (what they do and why: its docstring). Imported only when
numba is: a module of its own, so that the kernels sit at module level, where numba's on-disk
cache finds them again in the next process (closures would be compiled anew each time)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

from etouch_tools.snn import encode as enc
from etouch_tools.snn.lif import QUANT_BITS
from etouch_tools.snn.series import COLS, ROWS

ONES = np.uint64(0x0101010101010101)
# the global channels' code (snn/encode.py's GLOBAL_RULE), frozen into the kernels as constants
LADDERS = np.array([enc.AMOUNT_LADDER, enc.AMOUNT_LADDER, enc.MOTION_LADDER, enc.MOTION_LADDER, enc.MOTION_LADDER])
CONTACT = float(enc.GLOBAL_CONTACT)
LEVELS = enc.GLOBAL_LEVELS
N_SCALARS = len(enc.GLOBAL_SCALARS)
PW_BLOCK = 128  # numpy's pairwise summation block (PW_BLOCKSIZE)
# Exact sums: taxels of 0 or in [EXACT_FLOOR, 1] are multiples of 2^-EXACT_BITS (float32: 24
# significant bits), and every sum of them, times a row or column index, stays under 2^(53 - EXACT_BITS):
# exact in float64 in any order of adding, so numpy's pairwise result is the exact one too.
EXACT_BITS = 53 - int(np.ceil(np.log2(ROWS * COLS * max(ROWS - 1, COLS - 1, 1))))
EXACT_FLOOR = 2.0 ** (23 - EXACT_BITS)
ROW_OF = np.repeat(np.arange(ROWS, dtype=np.float64), COLS)  # taxel i's row and column (row-major), as floats
COL_OF = np.tile(np.arange(COLS, dtype=np.float64), ROWS)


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


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def clipped(x: np.ndarray, i: int) -> float:
    """x[i] as float64, negatives 0: np.clip(x, 0, None) (NaN stays NaN, as there)."""
    v = np.float64(x[i])
    return 0.0 if v < 0.0 else v


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def block_sums(x: np.ndarray, start: int, n: int, acc: np.ndarray) -> tuple[float, float, float]:
    """numpy's float64 sums of v, v * row and v * col over v = clipped x[start:start + n], n <= PW_BLOCK,
    each in numpy's order: eight interleaved partial sums (taxels i, i + 8, ...) combined as a tree,
    then the rest one by one; under 8 values, one running sum. acc: (3, 8) float64 scratch.
    (numpy starts each partial sum from a value, these from 0: 0 + v = v, but for -0, which no
    threshold tells from 0.)"""
    if n < 8:
        load = 0.0
        rows = 0.0
        cols = 0.0
        for i in range(start, start + n):
            v = clipped(x, i)
            load += v
            rows += v * ROW_OF[i]
            cols += v * COL_OF[i]
        return load, rows, cols
    a0, a1, a2 = acc[0], acc[1], acc[2]
    for j in range(8):
        a0[j] = 0.0
        a1[j] = 0.0
        a2[j] = 0.0
    whole = n - n % 8
    for m in range(start, start + whole, 8):
        for j in range(8):  # eight lanes: numba vectorises this
            v = clipped(x, m + j)
            a0[j] += v
            a1[j] += v * ROW_OF[m + j]
            a2[j] += v * COL_OF[m + j]
    load = ((a0[0] + a0[1]) + (a0[2] + a0[3])) + ((a0[4] + a0[5]) + (a0[6] + a0[7]))
    rows = ((a1[0] + a1[1]) + (a1[2] + a1[3])) + ((a1[4] + a1[5]) + (a1[6] + a1[7]))
    cols = ((a2[0] + a2[1]) + (a2[2] + a2[3])) + ((a2[4] + a2[5]) + (a2[6] + a2[7]))
    for i in range(start + whole, start + n):
        v = clipped(x, i)
        load += v
        rows += v * ROW_OF[i]
        cols += v * COL_OF[i]
    return load, rows, cols


PAIRWISE_MAX = 248  # the largest n whose pairwise halves are both single blocks: what `pressure_sums` reproduces


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def pressure_sums(x: np.ndarray, n: int, acc: np.ndarray) -> tuple[float, float, float]:
    """numpy's pairwise float64 sums (`block_sums`) over taxels 0..n-1, n <= PAIRWISE_MAX: one block,
    or two halves split at a multiple of 8. Not recursive: numba's cache does not load recursive kernels."""
    if n <= PW_BLOCK:
        return block_sums(x, 0, n, acc)
    half = n // 2
    half -= half % 8
    l0, r0, c0 = block_sums(x, 0, half, acc)
    l1, r1, c1 = block_sums(x, half, n - half, acc)
    return l0 + l1, r0 + r1, c0 + c1


@njit(cache=True, nogil=True, fastmath={"reassoc"})  # type: ignore[untyped-decorator]
def exact_sums(x: np.ndarray, n: int) -> tuple[float, float, float]:
    """`pressure_sums` for a step whose every sum is exact (`global_step` checks): in any order the
    same bits, so this one may reorder the additions (vectorised). Products are exact as well."""
    load = 0.0
    rows = 0.0
    cols = 0.0
    for i in range(n):
        v = max(np.float64(x[i]), 0.0)
        load += v
        rows += v * ROW_OF[i]
        cols += v * COL_OF[i]
    return load, rows, cols


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def load_block(x: np.ndarray, start: int, n: int, acc: np.ndarray) -> float:
    """`block_sums`' first sum alone (v), in the same order."""
    if n < 8:
        load = 0.0
        for i in range(start, start + n):
            load += clipped(x, i)
        return load
    a0 = acc[0]
    for j in range(8):
        a0[j] = 0.0
    whole = n - n % 8
    for m in range(start, start + whole, 8):
        for j in range(8):
            a0[j] += clipped(x, m + j)
    load = ((a0[0] + a0[1]) + (a0[2] + a0[3])) + ((a0[4] + a0[5]) + (a0[6] + a0[7]))
    for i in range(start + whole, start + n):
        load += clipped(x, i)
    return load


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def load_sum(x: np.ndarray, n: int, acc: np.ndarray) -> float:
    """`pressure_sums`' load alone, in the same order."""
    if n <= PW_BLOCK:
        return load_block(x, 0, n, acc)
    half = n // 2
    half -= half % 8
    return load_block(x, 0, half, acc) + load_block(x, half, n - half, acc)


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def ladder_bits(out: np.ndarray, at: int, value: float, s: int) -> None:
    """out[at + k] = value >= LADDERS[s, k], k < LEVELS (unsigned indices: no wraparound test)."""
    base = np.uint64(at)
    for k in range(LEVELS):
        out[base + np.uint64(k)] = value >= LADDERS[s, k]


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def global_step(x: np.ndarray, t: int, acc: np.ndarray, state: np.ndarray, out: np.ndarray, at: int) -> None:
    """One step of `encode.global_encode` (GLOBAL_RULE) from x (the step's features, the first
    ROWS * COLS the normalised pressure, float32) into out[at:at + N_GLOBAL], in float64 with
    numpy's operations and order. state (float64, 8): the step before's load, area, row, col,
    speed, touching; acc: (3, 8) float64 scratch."""
    n = ROWS * COLS
    in_contact = 0
    exact = True
    for i in range(n):
        v = np.float64(x[i])
        in_contact += int(v > CONTACT)
        exact &= bool((v <= 0.0) | ((v >= EXACT_FLOOR) & (v <= 1.0)))
    area = np.rint(np.float64(in_contact) / n * n)  # the mean's share back to taxels, as encode does
    touching = area >= 1.0
    if exact:  # normalised pressure, nearly always: exact sums, numpy's bits in any order
        load, rows, cols = exact_sums(x, n)
    elif touching:
        load, rows, cols = pressure_sums(x, n, acc)
    else:  # the centroid is not used out of contact: the load alone
        load, rows, cols = load_sum(x, n, acc), 0.0, 0.0
    both = t > 0 and touching and state[5] > 0.0
    w = 1e-9 if load < 1e-9 else load  # np.maximum(load, 1e-9), NaN kept
    row = rows / w if touching else 0.0
    col = cols / w if touching else 0.0
    prev_row, prev_col = (state[2], state[3]) if t > 0 else (0.0, 0.0)
    speed = math.hypot(row - prev_row, col - prev_col) if both else 0.0
    series = (load, area, row, col, speed)
    for s in range(N_SCALARS):
        value = series[s]
        change = value - state[s] if t > 0 else value - 0.0
        if (s == 2 or s == 3) and not both:  # arriving or leaving is not moving
            change = 0.0
        ladder_bits(out, at + (N_SCALARS + s) * LEVELS, change, s)
        ladder_bits(out, at + (2 * N_SCALARS + s) * LEVELS, -change, s)
        if s == 2 or s == 3:  # place code: the centroid's bin, only in contact
            b = np.floor(value * LEVELS / ROWS)
            b = 0.0 if b < 0.0 else (LEVELS - 1.0 if b > LEVELS - 1.0 else b)
            base = np.uint64(at + s * LEVELS)
            for k in range(LEVELS):
                out[base + np.uint64(k)] = touching and b == k
        else:
            ladder_bits(out, at + s * LEVELS, value, s)
        state[s] = value
    state[5] = 1.0 if touching else 0.0


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def encode(windows: np.ndarray, raw: np.ndarray, draws: np.ndarray, n_delta: int, delta_threshold: float,
           with_global: bool, out: np.ndarray) -> None:
    """rate (inputs 0..F-1: draw < feature; the draws from `raw` when it is not empty, else
    `draws`) then, if n_delta, the ON and OFF events of features 0..n_delta-1, then, if
    with_global, the global channels of features 0..ROWS * COLS - 1 (the pressure; `global_step`)."""
    batch, steps, n_feat = windows.shape
    from_raw = raw.shape[0] > 0
    th = np.float32(delta_threshold)
    neg = -th
    scale = np.float32(1.0 / 16777216.0)
    low = np.uint64(0xFFFFFFFF)
    u = np.empty(n_feat, np.float32)
    change = np.empty(n_delta, np.float32)
    acc = np.empty((3, 8), np.float64)
    state = np.zeros(8, np.float64)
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
            if with_global:
                global_step(x, t, acc, state, row, n_feat + 2 * n_delta)


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def encode_network(windows: np.ndarray, raw: np.ndarray, draws: np.ndarray, n_delta: int, delta_threshold: float,
                   with_global: bool, w1_units: np.ndarray, b1_units: np.ndarray, w2_t: np.ndarray, b2: np.ndarray, beta: float,
                   threshold: float, spikes: np.ndarray, hidden: np.ndarray, out: np.ndarray, counts: np.ndarray) -> None:
    encode(windows, raw, draws, n_delta, delta_threshold, with_global, spikes)
    network(spikes, w1_units, b1_units, w2_t, b2, beta, threshold, hidden, out, counts)
