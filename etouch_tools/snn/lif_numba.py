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
- `encode_network` applies the `rate`, `rate+delta` and `rate+delta+global` rules of
  `snn/encode.py` in one pass, then runs `network`, in one compiled call. It draws the rate code's
  uniforms as 64-bit words (`random_raw`) where that is the same stream: numpy's PCG64 makes each
  float32 draw from 32 bits, the low half of a 64-bit output first, then the high half, as
  (bits >> 8) * 2^-24. A self-check at first use compares both ways; other generators, a
  generator holding a buffered half word, or a failed check take `rng.random` itself.
- The global channels (`global_step`, per step: 3 x 144 products, three sums, 120 comparisons)
  repeat `encode.global_encode`'s float64 operations in numpy's order, its pairwise sums included
  (a load on a ladder level in one order of adding is under it in another), so each threshold sees
  the same bits. A self-check at first use compares them with numpy's on `global_probe`; a failed
  check (a numpy that sums otherwise) leaves that kind to the numpy encoder.

Optional: without numba installed, `available()` is False and callers use the numpy path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools.snn.encode import N_GLOBAL, global_encode
from etouch_tools.snn.lif import QUANT_BITS, is_quantised
from etouch_tools.snn.series import COLS, ROWS

N_GLOBAL_PRESSURE = ROWS * COLS  # the taxels the global channels read (the first features)

_KERNELS: dict[str, Any] = {}
_ERROR = ""
_RAW_DRAWS: bool | None = None  # whether random_raw reproduces Generator.random(float32) here (checked once)
_GLOBAL_OK: bool | None = None  # whether the compiled global channels equal encode.global_encode here (checked once)


def available() -> bool:
    return bool(_kernels())


def _kernels() -> dict[str, Any]:
    global _ERROR
    if not _KERNELS and not _ERROR:
        try:
            from etouch_tools.snn import lif_numba_kernels as k  # imports numba: only here, when first needed
        except ImportError as exc:  # optional dependency
            _ERROR = str(exc)
            return _KERNELS
        _KERNELS.update(network=k.network, uniforms_from_raw=k.uniforms_from_raw, encode_network=k.encode_network,
                        encode=k.encode)
    return _KERNELS


ENCODERS = ("rate", "rate+delta", "rate+delta+global")  # the kinds of snn/encode.py compiled here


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
    `encode` for the kinds in ENCODERS (with delta events: the first `n_delta` features are the
    pressure, ROWS * COLS of them for the global channels), the same spikes and the same generator
    state afterwards, then `network`, in one compiled call. None for another kind, or global
    channels this numpy's sums do not reproduce (the caller encodes with numpy and calls `network`)."""
    if kind not in ENCODERS:
        return None
    with_global = kind == "rate+delta+global"
    if with_global and (n_delta != N_GLOBAL_PRESSURE or not _global_ok()):
        return None
    kernels = _kernels()
    windows = np.ascontiguousarray(windows, dtype=np.float32)
    batch, steps, n_feat = windows.shape
    n_delta = n_delta if kind != "rate" else 0
    spikes = np.empty((batch, steps, n_feat + 2 * n_delta + (N_GLOBAL if with_global else 0)), np.bool_)
    hidden, out, counts = _outputs((batch, steps), w1_units.shape[1], w2_t.shape[1])
    raw = _raw_words(rng, windows.size)
    draws = _NO_DRAWS if raw is not None else rng.random(windows.shape, dtype=np.float32)
    kernels["encode_network"](windows, _NO_WORDS if raw is None else raw, draws, n_delta, np.float32(delta_threshold),
                              with_global, w1_units, b1_units, w2_t, b2, np.float32(beta), np.float32(threshold), spikes, hidden, out, counts)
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


def global_channels(pressure: np.ndarray) -> np.ndarray:
    """(B, T, ROWS * COLS) normalised pressure -> (B, T, N_GLOBAL) bool: the compiled global
    channels alone (the kernel `encode_network` runs), for the self-check and the tests."""
    x = np.ascontiguousarray(pressure, dtype=np.float32)
    if x.ndim != 3 or x.shape[2] != N_GLOBAL_PRESSURE:
        raise ValueError(f"pressure must be (batch, steps, {N_GLOBAL_PRESSURE}); got {x.shape}")
    out = np.empty((*x.shape[:2], x.shape[2] * 3 + N_GLOBAL), np.bool_)  # rate, ON, OFF, global
    _kernels()["encode"](x, _NO_WORDS, np.zeros(x.shape, np.float32), x.shape[2], np.float32(0.0), True, out)
    return out[..., 3 * x.shape[2]:]


def _global_ok() -> bool:
    """Whether the compiled global channels are numpy's here (checked once, on `global_probe`)."""
    global _GLOBAL_OK
    if _GLOBAL_OK is None:
        from etouch_tools.snn.lif_numba_kernels import PAIRWISE_MAX

        if N_GLOBAL_PRESSURE > PAIRWISE_MAX:  # a larger canonical grid: sums the kernel does not reproduce
            _GLOBAL_OK = False
            return False
        probe = global_probe()
        _GLOBAL_OK = bool(np.array_equal(global_channels(probe), global_encode(probe)))
    return _GLOBAL_OK


def global_probe() -> np.ndarray:
    """(4, 24, ROWS * COLS) float32 pressure whose sums depend on the order of the additions:
    values spread over many magnitudes, single taxels, rest, full scale, a light touch, and a load
    that reaches a level only in numpy's order."""
    rng = np.random.default_rng(20261222)
    n = N_GLOBAL_PRESSURE
    x = (rng.random((4, 24, n)) * 10.0 ** rng.integers(-9, 1, (4, 24, n))).astype(np.float32)
    x[1, ::3] = 0.0  # rest between touches
    x[1, 1::3, rng.integers(0, n)] = 1.0  # one taxel
    x[2, :12] = 1.0  # saturated, then a light moving touch
    x[2, 12:] *= np.float32(0.06)
    x[3] = np.where(rng.random((24, n)) < 0.3, rng.random((24, n)), 0.0)
    # a load of 1 - 2^-52 plus 2^-54s: under the first level summed left to right, on it summed pairwise
    x[3, 0] = 2.0**-54
    x[3, 0, [0, 8, 16]] = [1 - 2.0**-24, 2.0**-24 - 2.0**-48, 2.0**-48 - 2.0**-52]
    return x


_NO_WORDS = np.empty(0, np.uint64)
_NO_DRAWS = np.empty((0, 0, 0), np.float32)
