"""Touch features of one capture: the numbers the social-touch literature classifies on.

The CoST and HAART challenge entries (and their successors) describe a capture by statistics of
its total load and contact area, their temporal shape and spectra, the path of the pressure
centroid, the spatial spread of the pressed region and the number and rhythm of touches. This is
the project's one set of them: the feature references of `study` (forest, boost) use all of
them, the summary-feature baseline (`metrics.baseline_predict`, printed by `train`, `evaluate`
and `study`) a named subset of 12, `SUMMARY_FEATURES`.

Input: a recording's raw step features (n_steps, 192) as `load_dataset` gives them; the first 144
columns are the canonical 12 x 12 pressure image. Scale: level features (`load_*`, `peak_*`,
`pressure_at_peak`, `dload_*`, `load_impulse`) are in the steps' own units (kPa after import's
calibration; for uncalibrated captures the per-recording scale `import` chose), so two sensors
with different gains differ there; every other feature is scale-free (times in seconds, shares,
spectral shares, taxel distances, counts), and contact area counts a taxel above `contact` in the
steps' units. Frequencies are in Hz from `step_s`, so captures read at different steps compare.
Every feature is finite for empty, flat and one-step captures (0 where undefined).
"""

from __future__ import annotations

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.snn.series import PressureSeries, pressure_series

CONTACT_KPA = 5.0  # a taxel is touched above this (kPa, the raw step features)
RELATIVE_CONTACT = 0.2  # `rel_area_*`: taxels above this share of the capture's peak taxel (scale-free)
PEAK_PROMINENCE = 0.2  # a load peak rises this share of the capture's peak load over its surroundings
BANDS_HZ = ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, np.inf))

# name -> what (docs/study.md shows this table; a test keeps the two equal)
FEATURES: dict[str, str] = {
    "duration_s": "length of the capture (s)",
    "load_mean": "mean total load (sum of the 144 taxels per step)",
    "load_max": "peak total load",
    "load_std": "standard deviation of the total load",
    "load_p25": "25th percentile of the total load",
    "load_median": "median total load",
    "load_p75": "75th percentile of the total load",
    "load_p90": "90th percentile of the total load",
    "load_skew": "skewness of the total load (0 when flat)",
    "load_kurtosis": "excess kurtosis of the total load (0 when flat)",
    "load_impulse": "total load integrated over time (load x s)",
    "area_mean": "mean contact area (share of taxels above `contact`)",
    "area_max": "peak contact area",
    "area_std": "standard deviation of the contact area",
    "area_median": "median contact area",
    "area_p90": "90th percentile of the contact area",
    "rel_area_mean": "mean share of taxels above 20 % of the capture's peak taxel (scale-free area)",
    "rel_area_max": "peak of that share",
    "peak_taxel": "highest taxel pressure of the capture",
    "peak_taxel_mean": "mean over steps of the highest taxel pressure",
    "pressure_at_peak": "mean pressure of the touched taxels at the step of peak load",
    "concentration": "peak taxel over the mean touched taxel at peak load (1: flat contact; high: a point)",
    "time_to_peak_s": "time from the start to the peak load (s)",
    "time_to_peak_frac": "the same as a share of the capture",
    "rise_time_s": "time the load takes from 10 % to 90 % of its peak, before the peak (s)",
    "fall_time_s": "time from the peak until the load falls below 10 % of it (s)",
    "above_10_s": "time the load is above 10 % of its peak (s)",
    "above_50_s": "time above 50 % of the peak (s)",
    "above_90_s": "time above 90 % of the peak (s)",
    "time_in_contact": "share of the capture with the load above 10 % of its peak",
    "dload_abs_mean": "mean absolute load change (load / s)",
    "dload_abs_max": "largest absolute load change (load / s)",
    "dload_std": "standard deviation of the load change (load / s)",
    "rise_rate_max": "fastest load increase (load / s)",
    "fall_rate_max": "fastest load decrease (load / s, positive)",
    "dominant_hz": "frequency of the strongest component of the load's spectrum (mean removed, Hann window)",
    "spectral_centroid_hz": "power-weighted mean frequency of the load",
    "spectral_entropy": "normalised entropy of the load's power spectrum (0: one line, 1: flat)",
    "band_0_0.5hz": "share of the load's power below 0.5 Hz",
    "band_0.5_1hz": "share in 0.5-1 Hz",
    "band_1_2hz": "share in 1-2 Hz",
    "band_2_4hz": "share in 2-4 Hz",
    "band_4hz_up": "share above 4 Hz (0 at steps of 125 ms and longer)",
    "centroid_path": "length of the pressure centroid's path while in contact (taxels)",
    "centroid_speed": "mean centroid speed while in contact (taxels / s)",
    "centroid_speed_max": "highest centroid speed while in contact (taxels / s)",
    "centroid_extent": "diagonal of the box the centroid visits while in contact (taxels)",
    "centroid_row": "load-weighted mean centroid row (0-11)",
    "centroid_col": "load-weighted mean centroid column (0-11)",
    "spread_mean": "mean spatial spread while in contact: sqrt of the pressure image's second central moments (taxels)",
    "spread_at_peak": "spatial spread at the peak load (taxels)",
    "eccentricity_mean": "mean elongation while in contact, sqrt(1 - minor / major eigenvalue of the second moments)",
    "eccentricity_at_peak": "elongation at the peak load",
    "touches": "rising crossings of 50 % of the peak load (the first step counts when above)",
    "load_peaks_per_s": "touches per second",
    "peaks": "local maxima of the load at least 20 % of its peak above the lower of the neighbouring minima",
    "peaks_per_s": "those peaks per second",
    "peak_interval_mean_s": "mean time between those peaks (s; 0 with fewer than two)",
    "peak_interval_cv": "coefficient of variation of the intervals (rhythm: 0 = regular)",
    "autocorr_peak": "highest autocorrelation of the load after its first dip below 0, within half the capture (repetition)",
    "autocorr_lag_s": "its lag (s)",
}
NAMES: tuple[str, ...] = tuple(FEATURES)
INDEX = {name: k for k, name in enumerate(NAMES)}

# The summary-feature baseline's 12 numbers (their definitions are the baseline's since before the study harness).
SUMMARY_FEATURES = (
    "duration_s", "load_mean", "load_max", "load_std", "area_mean", "area_max", "peak_taxel",
    "dload_abs_mean", "dload_abs_max", "centroid_speed", "load_peaks_per_s", "time_in_contact",
)
SUMMARY_INDEX = np.array([INDEX[name] for name in SUMMARY_FEATURES])


def touch_features(steps: np.ndarray, *, step_s: float, contact: float = CONTACT_KPA) -> np.ndarray:
    """One recording's raw step features -> the len(NAMES) touch features (float64, finite)."""
    p = np.clip(np.asarray(steps, np.float64)[:, : wk.CANONICAL_ROWS * wk.CANONICAL_COLS], 0.0, None)
    n = len(p)
    if n == 0:
        return np.zeros(len(NAMES))
    grid = p.reshape(n, wk.CANONICAL_ROWS, wk.CANONICAL_COLS)
    series = pressure_series(p, contact=contact)
    load = series.load
    peak_load = float(load.max())
    touching = load > 0.1 * max(peak_load, 1e-9)
    f: dict[str, float] = {"duration_s": n * step_s}
    f.update(_stats("load", load, step_s))
    f.update(_areas(p, series, contact))
    f.update(_temporal(load, step_s))
    f.update(_spectrum(load, step_s))
    f.update(_centroid(series, touching, step_s))
    f.update(_spread(grid, series, touching))
    f.update(_rhythm(load, step_s))
    f["time_in_contact"] = float(touching.mean())
    return np.array([f[name] for name in NAMES], np.float64)


def feature_matrix(raws: list[np.ndarray], *, step_s: float) -> np.ndarray:
    """(n, len(NAMES)) touch features of recordings' raw step features."""
    return np.stack([touch_features(r, step_s=step_s) for r in raws]) if raws else np.zeros((0, len(NAMES)))


def summary_features(steps: np.ndarray, *, step_s: float, contact: float = CONTACT_KPA) -> np.ndarray:
    """The 12 SUMMARY_FEATURES of one recording (the summary-feature baseline's input)."""
    return touch_features(steps, step_s=step_s, contact=contact)[SUMMARY_INDEX]


def _moments(x: np.ndarray) -> tuple[float, float]:
    """Skewness and excess kurtosis; 0 for a flat signal."""
    s = x.std()
    if s < 1e-12 * max(1.0, float(np.abs(x).max())):
        return 0.0, 0.0
    z = (x - x.mean()) / s
    return float((z**3).mean()), float((z**4).mean() - 3.0)


def _stats(prefix: str, load: np.ndarray, step_s: float) -> dict[str, float]:
    skew, kurt = _moments(load)
    p25, p50, p75, p90 = np.percentile(load, [25, 50, 75, 90])
    d = np.diff(load) / step_s if len(load) > 1 else np.zeros(1)
    return {f"{prefix}_mean": float(load.mean()), f"{prefix}_max": float(load.max()), f"{prefix}_std": float(load.std()),
            f"{prefix}_p25": float(p25), f"{prefix}_median": float(p50), f"{prefix}_p75": float(p75),
            f"{prefix}_p90": float(p90), f"{prefix}_skew": skew, f"{prefix}_kurtosis": kurt,
            f"{prefix}_impulse": float(load.sum() * step_s),
            "dload_abs_mean": float(np.abs(d).mean()), "dload_abs_max": float(np.abs(d).max()), "dload_std": float(d.std()),
            "rise_rate_max": float(max(d.max(), 0.0)), "fall_rate_max": float(max(-d.min(), 0.0))}


def _areas(p: np.ndarray, series: PressureSeries, contact: float) -> dict[str, float]:
    load, area = series.load, series.area
    peak_taxel = float(p.max())
    rel = (p > RELATIVE_CONTACT * peak_taxel).mean(axis=1) if peak_taxel > 0 else np.zeros(len(p))
    at = int(np.argmax(load))
    touched = p[at] > contact
    pressure_at_peak = float(p[at][touched].mean()) if touched.any() else 0.0
    return {"area_mean": float(area.mean()), "area_max": float(area.max()), "area_std": float(area.std()),
            "area_median": float(np.median(area)), "area_p90": float(np.percentile(area, 90)),
            "rel_area_mean": float(rel.mean()), "rel_area_max": float(rel.max()),
            "peak_taxel": peak_taxel, "peak_taxel_mean": float(p.max(axis=1).mean()),
            "pressure_at_peak": pressure_at_peak,
            "concentration": float(p[at].max() / pressure_at_peak) if pressure_at_peak > 0 else 0.0}


def _temporal(load: np.ndarray, step_s: float) -> dict[str, float]:
    n, peak = len(load), float(load.max())
    at = int(np.argmax(load))
    out = {"time_to_peak_s": at * step_s, "time_to_peak_frac": at / n}
    if peak <= 0:
        return {**out, "rise_time_s": 0.0, "fall_time_s": 0.0, "above_10_s": 0.0, "above_50_s": 0.0, "above_90_s": 0.0}
    before = load[: at + 1]
    below_10 = np.flatnonzero(before < 0.1 * peak)
    below_90 = np.flatnonzero(before < 0.9 * peak)
    start = below_10[-1] if len(below_10) else 0  # last step under 10 % before the peak
    end = below_90[-1] + 1 if len(below_90) else 0  # first step at 90 % (after the last under it)
    after = np.flatnonzero(load[at:] < 0.1 * peak)
    return {**out, "rise_time_s": max(end - start, 0) * step_s,
            "fall_time_s": (after[0] if len(after) else n - at) * step_s,
            "above_10_s": float((load > 0.1 * peak).sum() * step_s), "above_50_s": float((load > 0.5 * peak).sum() * step_s),
            "above_90_s": float((load > 0.9 * peak).sum() * step_s)}


def _spectrum(load: np.ndarray, step_s: float) -> dict[str, float]:
    names = [f"band_{lo:g}_{hi:g}hz" if np.isfinite(hi) else f"band_{lo:g}hz_up" for lo, hi in BANDS_HZ]
    x = load - load.mean()
    power = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2 if len(x) > 2 else np.zeros(1)
    freq = np.fft.rfftfreq(len(x), step_s) if len(x) > 2 else np.zeros(1)
    power, freq = power[1:], freq[1:]  # the mean (0 Hz) is removed
    total = float(power.sum())
    if total <= 1e-12 * max(1.0, float(np.abs(load).max()) ** 2) or not len(power):
        return {"dominant_hz": 0.0, "spectral_centroid_hz": 0.0, "spectral_entropy": 0.0, **dict.fromkeys(names, 0.0)}
    share = power / total
    entropy = float(-(share[share > 0] * np.log(share[share > 0])).sum() / np.log(len(share))) if len(share) > 1 else 0.0
    bands = {name: float(share[(freq >= lo) & (freq < hi)].sum()) for name, (lo, hi) in zip(names, BANDS_HZ, strict=True)}
    return {"dominant_hz": float(freq[np.argmax(power)]), "spectral_centroid_hz": float((share * freq).sum()),
            "spectral_entropy": entropy, **bands}


def _centroid(series: PressureSeries, touching: np.ndarray, step_s: float) -> dict[str, float]:
    load = series.load
    centroid = np.stack([series.row, series.col], axis=1)
    moves = np.linalg.norm(np.diff(centroid, axis=0), axis=1)
    both = touching[1:] & touching[:-1]
    seen = centroid[touching]
    weight = load / load.sum() if load.sum() > 0 else np.zeros(len(load))
    return {"centroid_path": float(moves[both].sum()),
            "centroid_speed": float(moves[both].mean() / step_s) if both.any() else 0.0,
            "centroid_speed_max": float(moves[both].max() / step_s) if both.any() else 0.0,
            "centroid_extent": float(np.linalg.norm(np.ptp(seen, axis=0))) if len(seen) else 0.0,
            "centroid_row": float((weight * centroid[:, 0]).sum()), "centroid_col": float((weight * centroid[:, 1]).sum())}


def _spread(grid: np.ndarray, series: PressureSeries, touching: np.ndarray) -> dict[str, float]:
    """Second central moments of each step's pressure image -> spread and elongation."""
    rr, cc = np.meshgrid(np.arange(grid.shape[1]), np.arange(grid.shape[2]), indexing="ij")
    load, mr, mc = series.load, series.row, series.col
    w = np.maximum(load, 1e-9)
    dr, dc = rr[None] - mr[:, None, None], cc[None] - mc[:, None, None]
    srr = (grid * dr * dr).sum(axis=(1, 2)) / w
    scc = (grid * dc * dc).sum(axis=(1, 2)) / w
    src = (grid * dr * dc).sum(axis=(1, 2)) / w
    half_trace, det_root = (srr + scc) / 2, np.sqrt(np.maximum(((srr - scc) / 2) ** 2 + src**2, 0.0))
    major, minor = half_trace + det_root, np.maximum(half_trace - det_root, 0.0)
    spread = np.sqrt(np.maximum(srr + scc, 0.0))
    ecc = np.where(major > 1e-12, np.sqrt(np.clip(1.0 - minor / np.maximum(major, 1e-12), 0.0, 1.0)), 0.0)
    at = int(np.argmax(load))
    on = touching & (load > 0)
    return {"spread_mean": float(spread[on].mean()) if on.any() else 0.0, "spread_at_peak": float(spread[at]),
            "eccentricity_mean": float(ecc[on].mean()) if on.any() else 0.0, "eccentricity_at_peak": float(ecc[at])}


def _rhythm(load: np.ndarray, step_s: float) -> dict[str, float]:
    n, peak = len(load), float(load.max())
    duration = n * step_s
    half = load > 0.5 * max(peak, 1e-9)
    touches = int(np.sum(half[1:] & ~half[:-1]) + half[0])
    peaks = _prominent_peaks(load, PEAK_PROMINENCE * peak) if peak > 0 else np.zeros(0, int)
    gaps = np.diff(peaks) * step_s
    ac_peak, ac_lag = _autocorr(load)
    return {"touches": float(touches), "load_peaks_per_s": touches / duration, "peaks": float(len(peaks)),
            "peaks_per_s": len(peaks) / duration, "peak_interval_mean_s": float(gaps.mean()) if len(gaps) else 0.0,
            "peak_interval_cv": float(gaps.std() / gaps.mean()) if len(gaps) > 1 and gaps.mean() > 0 else 0.0,
            "autocorr_peak": ac_peak, "autocorr_lag_s": ac_lag * step_s}


def _prominent_peaks(x: np.ndarray, prominence: float) -> np.ndarray:
    """Indices of local maxima (a plateau counts once, at its start) at least `prominence` above
    the higher of the lowest points between them and the next higher point (or the capture's
    edge: a capture starts and ends at rest, 0) on either side."""
    padded = np.r_[0.0, x, 0.0]
    out = []
    k = 1
    while k < len(padded) - 1:
        j = k
        while j + 1 < len(padded) - 1 and padded[j + 1] == padded[k]:
            j += 1  # a plateau
        if padded[k - 1] < padded[k] > padded[j + 1]:
            if padded[k] - max(_base(padded, k, -1), _base(padded, j, 1)) >= prominence:
                out.append(k - 1)
        k = j + 1
    return np.array(out, int)


def _base(x: np.ndarray, start: int, direction: int) -> float:
    """The lowest value walking from `start` in `direction` until the signal exceeds x[start] or ends."""
    height, low, i = x[start], x[start], start + direction
    while 0 <= i < len(x) and x[i] <= height:
        low = min(low, x[i])
        i += direction
    return float(low)


def _autocorr(x: np.ndarray) -> tuple[float, int]:
    """Highest normalised autocorrelation after its first dip below 0 (a repetition, not the
    smoothness of one touch), within half the capture, and that lag in steps; (0, 0) if none."""
    x = x - x.mean()
    var = float((x * x).sum())
    if len(x) < 4 or var <= 1e-12 * max(1.0, float(np.abs(x).max()) ** 2):
        return 0.0, 0
    ac = np.correlate(x, x, mode="full")[len(x) - 1:] / var
    half = ac[: len(x) // 2 + 1]
    below = np.flatnonzero(half < 0)
    if not len(below) or below[0] + 1 >= len(half):
        return 0.0, 0
    best = int(below[0] + np.argmax(half[below[0]:]))
    return float(max(half[best], 0.0)), best if half[best] > 0 else 0
