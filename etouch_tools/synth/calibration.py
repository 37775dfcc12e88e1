"""Per-class touch statistics relative to each person, computed one way for real and synthetic touch.

A *trial* is one labelled recording of one person (a synthetic session, a real development
capture, a row of the real-calib feature tables). `touch_stats` turns pressure frames into
per-trial numbers; `relative_table` divides each number by the same person's median over all
of their trials (units and sensors differ, a person's own scale does not) and takes the median
per class (the person's median is balanced over classes). The same function serves every source that has frames, so a synthetic session and
the same frames stored as a real-format capture give the same numbers.

The real-calib tables (iCub, Pepper) carry per-trial features computed by their authors; they
are mapped onto the same names (`CALIB_COLUMNS`) and normalised the same way.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from etouch_tools import jsonio
from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError

CONTACT_SHARE = 0.03  # a taxel is touched above rest + this share of the sensor's full scale
TOUCH_LOAD_SHARE = 0.1  # a touch (episode) is on while the load exceeds this share of the trial's peak load
STATS = ("peak_pressure", "mean_pressure", "contact_area", "peak_load", "contact_s", "touches", "mean_touch_s",
         "load_rate")
STAT_HELP = {
    "peak_pressure": "highest taxel above rest",
    "mean_pressure": "mean pressure above rest over touched taxel-frames",
    "contact_area": "mean share of the skin touched while in contact",
    "peak_load": "highest total load above rest (sum over taxels)",
    "contact_s": "time in contact (s)",
    "touches": "number of touches (load episodes)",
    "mean_touch_s": "mean touch duration (s)",
    "load_rate": "mean |d load / dt| while touching, over the peak load (1/s)",
}
# real-calib columns per statistic (their authors' definitions, not ours: comparable relative to a person only)
CALIB_COLUMNS = {
    "icub": {"peak_pressure": "Max_Pressure", "mean_pressure": "Mean_Pressure", "contact_area": "Contact_Area",
             "touches": "Num_Touches", "mean_touch_s": "Mean_Touch_Duration", "load_rate": "Rate_of_Pressure_Change"},
    "pepper": {"peak_pressure": "max_pressure", "mean_pressure": "mean_pressure", "contact_area": "contact_area",
               "touches": "num_touches", "mean_touch_s": "mean_duration", "load_rate": "rate_of_pressure_change"},
}
CALIB_FILES = {"icub": "icub_touch_features.csv", "pepper": "pepper_touch_features.csv"}
RAW_FULL_SCALE = 255.0  # 8-bit raw captures (the development set)


@dataclass
class Trial:
    """One person's labelled recording reduced to statistics (NaN = the source does not have it)."""

    subject: str
    label: str
    stats: dict[str, float]


def touch_stats(pressure: np.ndarray, time_s: np.ndarray, *, full_scale: float) -> dict[str, float]:
    """Statistics of one recording: pressure (T, ...) in the sensor's units, times (T,) in seconds."""
    p = np.asarray(pressure, np.float64).reshape(len(pressure), -1)
    t = np.asarray(time_s, np.float64)
    if len(p) < 2 or len(t) != len(p):
        raise InvalidDataError(f"a trial needs at least two frames with times (got {len(p)} frames, {len(t)} times)")
    dt = float(np.median(np.diff(t)))
    above = np.clip(p - np.median(p), 0.0, None)  # the resting level: most taxel-frames are untouched
    touched = above > CONTACT_SHARE * full_scale
    area = touched.mean(axis=1)
    load = (above * touched).sum(axis=1)  # touched taxels only: resting noise adds no load
    in_contact = touched.any(axis=1)
    peak_load = float(load.max())
    on = load > TOUCH_LOAD_SHARE * peak_load if peak_load > 0 else np.zeros(len(load), bool)
    touches = int(np.sum(on[1:] & ~on[:-1]) + on[0])
    return {
        "peak_pressure": float(above.max()),
        "mean_pressure": float(above[touched].mean()) if touched.any() else 0.0,
        "contact_area": float(area[in_contact].mean()) if in_contact.any() else 0.0,
        "peak_load": peak_load,
        "contact_s": float(in_contact.sum() * dt),
        "touches": float(touches),
        "mean_touch_s": float(on.sum() * dt / touches) if touches else 0.0,
        "load_rate": _load_rate(load, on, dt),
    }


def _load_rate(load: np.ndarray, on: np.ndarray, dt: float) -> float:
    """Mean |d load / dt| over the peak load, over the steps that touch a touch: a segmented
    capture and a 5-s session with pauses give the same number for the same touch."""
    steps = on[1:] | on[:-1]
    if not steps.any() or load.max() <= 0:
        return 0.0
    return float(np.abs(np.diff(load))[steps].mean() / dt / load.max())


def block_stats(block, *, full_scale: float) -> dict[str, float]:
    """`touch_stats` of a FrameBlock (a synthetic session or a session file's frames)."""
    return touch_stats(block.pressure_kpa, block.log_time_ns / 1e9, full_scale=full_scale)


# -- sources -------------------------------------------------------------------------------------


def capture_trials(root: Path | str, *, full_scale: float = RAW_FULL_SCALE) -> Iterator[Trial]:
    """Real-format captures (manifest.csv + *.npz, label_map.json), mapped to classes; the
    development set's values are raw 0-255."""
    root = Path(root)
    from etouch_tools.dataset_dir import LABEL_MAP_NAME, MANIFEST_NAME, member_path, read_manifest

    map_path = member_path(root, LABEL_MAP_NAME)
    label_map = jsonio.load_file(map_path, what="label map")
    if not isinstance(label_map, dict):
        raise InvalidDataError(f"{map_path}: a label map is a JSON object of label -> class")
    _, rows = read_manifest(root / MANIFEST_NAME)
    for row in rows:
        cls = label_map.get(row["label"])
        if cls is None:
            continue
        yield Trial(row["subject"], cls, capture_stats(member_path(root, row["file"]), full_scale=full_scale))


def capture_stats(path: Path | str, *, full_scale: float = RAW_FULL_SCALE) -> dict[str, float]:
    """`touch_stats` of one real-format capture (.npz with pressure and time_s)."""
    with np.load(path, allow_pickle=False) as npz:
        return touch_stats(npz["pressure"], npz["time_s"], full_scale=full_scale)


def calib_trials(root: Path | str, robot: str) -> Iterator[Trial]:
    """real-calib per-trial features of one robot ('icub' or 'pepper'), rows with a class."""
    columns = CALIB_COLUMNS[robot]
    for row in _csv_rows(Path(root) / CALIB_FILES[robot]):
        if not row.get("class"):
            continue
        # iCub lists every body part of a trial, touched or not: only touched parts are touch
        if robot == "icub" and float(row["Num_Touches"] or 0) <= 0:
            continue
        stats = {name: float(row[col]) if row.get(col) not in (None, "") else np.nan for name, col in columns.items()}
        yield Trial(row["subject"], row["class"], {name: stats.get(name, np.nan) for name in STATS})


def synthetic_trials(*, seed: int, per_class: int, subjects: int, duration_s: float = 5.0) -> Iterator[Trial]:
    """Fresh synthetic sessions (the dataset plan: its people, classes and session seeds)."""
    from etouch_tools.synth.dataset import plan_dataset
    from etouch_tools.synth.simulator import SkinSimulator

    for item in plan_dataset(seed=seed, per_class=per_class, subjects=subjects):
        sim = SkinSimulator(seed=item.seed, subject=item.subject)
        block, _ = sim.generate(item.label, duration_s)
        yield Trial(item.subject.subject_id, item.label, block_stats(block, full_scale=sim.full_scale_kpa))


def _csv_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise InvalidDataError(f"{path}: file not found")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# -- relative to each person ---------------------------------------------------------------------


def relative_table(trials: Iterable[Trial]) -> dict[str, dict[str, float]]:
    """class -> statistic -> median over the class's trials of (trial value / the person's median).

    The person's median is taken over their classes' medians (`_balanced_median`); a person
    whose median is 0 or missing for a statistic contributes nothing to it."""
    trials = list(trials)
    by_person: dict[str, list[Trial]] = {}
    for tr in trials:
        by_person.setdefault(tr.subject, []).append(tr)
    ratios: dict[str, dict[str, list[float]]] = {c: {s: [] for s in STATS} for c in wk.EMOTIONS}
    for group in by_person.values():
        for stat in STATS:
            values = np.array([tr.stats.get(stat, np.nan) for tr in group], np.float64)
            median = _balanced_median(values, [tr.label for tr in group])
            if not np.isfinite(median) or median <= 0:
                continue
            for tr, v in zip(group, values):
                if np.isfinite(v) and tr.label in ratios:
                    ratios[tr.label][stat].append(float(v / median))
    return {c: {s: float(np.median(v)) if v else np.nan for s, v in per.items()} for c, per in ratios.items()}


def _balanced_median(values: np.ndarray, labels: list[str]) -> float:
    """Median over the person's classes of the class medians: sources with other class mixes
    (the development set has twice as many neutral as comfort captures) stay comparable."""
    per_class = []
    for c in set(labels):
        v = values[[lab == c for lab in labels]]
        if np.isfinite(v).any():
            per_class.append(float(np.nanmedian(v)))
    return float(np.median(per_class)) if per_class else np.nan


def class_medians(trials: Iterable[Trial]) -> dict[str, dict[str, float]]:
    """class -> statistic -> median in the source's own units (for the dev set's punch/stroke ratios)."""
    per: dict[str, dict[str, list[float]]] = {c: {s: [] for s in STATS} for c in wk.EMOTIONS}
    for tr in trials:
        for s in STATS:
            v = tr.stats.get(s, np.nan)
            if np.isfinite(v) and tr.label in per:
                per[tr.label][s].append(v)
    return {c: {s: float(np.median(v)) if v else np.nan for s, v in d.items()} for c, d in per.items()}


def within_class_spread(trials: Iterable[Trial], *, min_trials: int = 3) -> dict[str, float]:
    """statistic -> how much one person's trials of one class vary: the median over (person,
    class) groups of at least `min_trials` trials of the interquartile ratio q75 / q25 of the
    statistic (1: every trial alike; NaN: no group has it). Units cancel, so sensors compare."""
    groups: dict[tuple[str, str], list[Trial]] = {}
    for tr in trials:
        groups.setdefault((tr.subject, tr.label), []).append(tr)
    out = {}
    for stat in STATS:
        iqr = []
        for group in groups.values():
            v = np.array([tr.stats.get(stat, np.nan) for tr in group], np.float64)
            v = v[np.isfinite(v) & (v > 0)]
            if len(v) >= min_trials:
                q25, q75 = np.quantile(np.log(v), [0.25, 0.75])
                iqr.append(q75 - q25)
        out[stat] = float(np.exp(np.median(iqr))) if iqr else np.nan
    return out


def missing_log_spread(real: dict[str, float], synthetic: dict[str, float]) -> dict[str, float]:
    """statistic -> the log interquartile range to add to synthetic touch so that it varies as
    much as real touch (`within_class_spread` of each): sqrt(ln(real)^2 - ln(synthetic)^2), as
    independent spreads add in quadrature (0 when synthetic already varies as much). A
    log-uniform jitter within +-a has interquartile log range a: a is the jitter's half-range."""
    out = {}
    for stat, r in real.items():
        s = synthetic.get(stat, np.nan)
        if np.isfinite(r) and np.isfinite(s):
            out[stat] = float(np.sqrt(max(0.0, np.log(r) ** 2 - np.log(s) ** 2)))
    return out


# -- the side-by-side report ---------------------------------------------------------------------


def compare_sources(shared_data: Path | str, *, seed: int = 1, per_class: int = 40, subjects: int = 12
                    ) -> dict[str, dict[str, dict[str, float]]]:
    """source -> relative table, for every real source present under shared_data and fresh synthetic sessions."""
    root = Path(shared_data)
    tables: dict[str, dict[str, dict[str, float]]] = {}
    for robot in CALIB_FILES:
        if (root / "real-calib" / CALIB_FILES[robot]).is_file():
            tables[f"real-calib {robot}"] = relative_table(calib_trials(root / "real-calib", robot))
    dev = root / "real-dev" / "mdethmers"
    from etouch_tools.dataset_dir import has_manifest

    if has_manifest(dev):
        tables["real-dev"] = relative_table(capture_trials(dev))
    from etouch_tools.synth.simulator import GENERATOR_VERSION

    tables[f"synthetic {GENERATOR_VERSION}"] = relative_table(
        synthetic_trials(seed=seed, per_class=per_class, subjects=subjects))
    return tables


def format_comparison(tables: dict[str, dict[str, dict[str, float]]]) -> str:
    """One markdown table per statistic: classes as rows, sources side by side (NaN: not in the source)."""
    sources = list(tables)
    lines = []
    for stat in STATS:
        if all(not np.isfinite(tables[s][c][stat]) for s in sources for c in wk.EMOTIONS):
            continue
        lines += [f"\n{stat}: {STAT_HELP[stat]}, over the same person's median", "",
                  "| class | " + " | ".join(sources) + " |", "|---|" + "---|" * len(sources)]
        for c in wk.EMOTIONS:
            cells = [f"{tables[s][c][stat]:.2f}" if np.isfinite(tables[s][c][stat]) else "-" for s in sources]
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines).lstrip("\n")
