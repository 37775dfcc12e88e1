"""The compiled batch-1 path (numba): the card's encoder and the LIF network, same spikes as `lif`
and `encode` bit for bit.

Where the time went (one 5-s window of the shipped model, 40 steps x 480 inputs, ~740 input
spikes): the rate draws, the numpy calls of the delta encoder, a scan of every input of every step
with a branch, and per-call overhead; the arithmetic itself is small. So:

- `network` accumulates, per step, only the weight rows of the inputs that fired. It finds them
  64 input bytes at a time (eight words OR-ed: a silent block costs one test) and walks the set
  bits (trailing-zero count), then adds four rows per pass, in integer weight quanta (int16 rows:
  half the memory of float32). Binary inputs and weights quantised to 2^-12 make every partial sum
  exact (see `lif`), so this order and this form give the dense float32 GEMM's currents.
  Per neuron and step it then does the float32 operations of `lif.SEMANTICS` in the same order
  (multiply by beta, add the current, compare, reset to zero); numba does not contract a multiply
  and an add into an FMA unless fastmath is asked for, which it is not here.
- `encode_network` applies the `rate` and `rate+delta` rules of `snn/encode.py` in one pass, then
  runs `network`, in one compiled call. It draws the rate code's uniforms as 64-bit words
  (`random_raw`) where that is the same stream: numpy's PCG64 makes each float32 draw from 32 bits, the low half of a 64-bit output first, then the high half,
  as (bits >> 8) * 2^-24. A self-check at first use compares both ways; other generators, a
  generator holding a buffered half word, or a failed check take `rng.random` itself.

Optional: without numba installed, `available()` is False and callers use the numpy path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools.snn.lif import QUANT_BITS, is_quantised

_KERNELS: dict[str, Any] = {}
_ERROR = ""
_RAW_DRAWS: bool | None = None  # whether random_raw reproduces Generator.random(float32) here (checked once)


def available() -> bool:
    return bool(_kernels())


def _kernels() -> dict[str, Any]:
    global _ERROR
    if not _KERNELS and not _ERROR:
        try:
            import numba
            from numba.cpython.unsafe.numbers import trailing_zeros
        except ImportError as exc:  # optional dependency
            _ERROR = str(exc)
            return _KERNELS
        _KERNELS.update(_compile(numba, trailing_zeros))
    return _KERNELS


def _compile(numba: Any, trailing_zeros: Any) -> dict[str, Any]:  # pragma: no cover - compiled
    njit = numba.njit
    ones = np.uint64(0x0101010101010101)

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
                if any_set & ~ones:  # a bool byte other than 0/1 (not made by numpy): byte by byte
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
    def raw_uniform(raw: np.ndarray, j: int) -> float:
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

    return {"network": network, "uniforms_from_raw": uniforms_from_raw, "encode_network": encode_network}


ENCODERS = ("rate", "rate+delta")  # the kinds of snn/encode.py compiled here


def units(weights: np.ndarray) -> np.ndarray:
    """Quantised weights (multiples of 2^-12, |w| < 8, `lif.quantise`) in quanta, exactly: int16 for
    a matrix, int32 for a bias (the first layer's form in `network`); ValueError if not quantised."""
    if not is_quantised(weights):
        raise ValueError(f"weights are not quantised to 2^-{QUANT_BITS}")
    q = np.round(np.asarray(weights, np.float64) * 2**QUANT_BITS)
    return np.ascontiguousarray(q, np.int16 if q.ndim == 2 else np.int32)


def network(spikes: np.ndarray, w1_units: np.ndarray, b1_units: np.ndarray, w2_t: np.ndarray, b2: np.ndarray, *,
            beta: float, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, T, n_in) bool input spikes -> (hidden (B, T, H) bool, output (B, T, O) bool, counts (B, O) int32);
    first layer `units` of w1_t (n_in, H) and b1, second w2_t (H, O) and b2 float32 quantised. RuntimeError without numba."""
    kernels = _kernels()
    if not kernels:
        raise RuntimeError(f"numba is not available ({_ERROR})")
    spikes = np.ascontiguousarray(spikes, dtype=np.bool_)
    hidden, out, counts = _outputs(spikes.shape[:2], w1_units.shape[1], w2_t.shape[1])
    kernels["network"](spikes, w1_units, b1_units, w2_t, b2, np.float32(beta), np.float32(threshold), hidden, out, counts)
    return hidden, out, counts


def encode_network(windows: np.ndarray, rng: np.random.Generator, *, kind: str, n_delta: int, delta_threshold: float,
                   w1_units: np.ndarray, b1_units: np.ndarray, w2_t: np.ndarray, b2: np.ndarray, beta: float,
                   threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(B, T, F) float32 features -> (input spikes, hidden, output, counts): `snn/encode.py`'s
    `encode` for the kinds in ENCODERS ("rate+delta": the first `n_delta` features are the
    pressure), the same spikes and the same generator state afterwards, then `network`, in one
    compiled call. None for another kind (the caller encodes with numpy and calls `network`)."""
    if kind not in ENCODERS:
        return None
    kernels = _kernels()
    windows = np.ascontiguousarray(windows, dtype=np.float32)
    batch, steps, n_feat = windows.shape
    n_delta = n_delta if kind == "rate+delta" else 0
    spikes = np.empty((batch, steps, n_feat + 2 * n_delta), np.bool_)
    hidden, out, counts = _outputs((batch, steps), w1_units.shape[1], w2_t.shape[1])
    raw = _raw_words(rng, windows.size)
    draws = _NO_DRAWS if raw is not None else rng.random(windows.shape, dtype=np.float32)
    kernels["encode_network"](windows, _NO_WORDS if raw is None else raw, draws, n_delta, np.float32(delta_threshold),
                              w1_units, b1_units, w2_t, b2, np.float32(beta), np.float32(threshold), spikes, hidden, out, counts)
    return spikes, hidden, out, counts


def _outputs(batch_steps: tuple[int, ...], n_hid: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    batch, steps = batch_steps
    return (np.empty((batch, steps, n_hid), np.bool_), np.empty((batch, steps, n_out), np.bool_),
            np.empty((batch, n_out), np.int32))


def _raw_words(rng: np.random.Generator, size: int) -> np.ndarray | None:
    """The size / 2 64-bit words that make rng.random(size, dtype=float32), drawn; None where
    they would not be the same stream (then nothing is drawn)."""
    bitgen = rng.bit_generator
    if size % 2 or type(bitgen) is not np.random.PCG64 or not _raw_draws_ok() or bitgen.state["has_uint32"]:
        return None
    return bitgen.random_raw(size // 2)


def _raw_draws_ok() -> bool:
    """Whether 64-bit words give Generator.random's float32 draws on this numpy (checked once)."""
    global _RAW_DRAWS
    if _RAW_DRAWS is None:
        a, b = np.random.default_rng(20261222), np.random.default_rng(20261222)
        a.random(3, dtype=np.float32)  # the same odd start for both...
        b.random(3, dtype=np.float32)
        a.random(1, dtype=np.float32)  # ...then back to a whole word
        b.random(1, dtype=np.float32)
        want = a.random((3, 34), dtype=np.float32)
        got = np.empty((3, 34), np.float32)
        _kernels()["uniforms_from_raw"](b.bit_generator.random_raw(51), got)
        sa, sb = a.bit_generator.state, b.bit_generator.state
        _RAW_DRAWS = bool(np.array_equal(want, got) and sa["state"] == sb["state"] and sa["has_uint32"] == sb["has_uint32"] == 0)
    return _RAW_DRAWS


_NO_WORDS = np.empty(0, np.uint64)
_NO_DRAWS = np.empty((0, 0, 0), np.float32)
