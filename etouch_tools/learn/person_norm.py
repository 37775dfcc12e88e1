"""Input normalisation fitted per person (or per sensor) on that group's own, unlabelled touch.

A model's `snn.features.Normalisation` is fitted on its training part; people press harder or
softer and sensors differ in gain and offset, so with `TrainConfig.norm_per = COLUMN` each value of
a manifest column (`subject`: a person) gets a normalisation refitted on its own sessions. Only
the sessions' raw steps are read, never their labels: for a new person that is the unlabelled
touch of the first minute a robot spends with them, and for a held-out person in a study it is a
transductive fit on the touches that are then scored (their labels unused).

One normalisation stays the model's (its card's): the fit on the training part. Each group's
sessions are expressed in that normalisation's units (`map_into`), so the training code, the
augmentation and the card keep a single normalisation, and `target.apply(mapped)` equals what
the group's own fit would give.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.learn.dataset import Dataset, Item
from etouch_tools.snn.features import ELECTROSTATIC, PRESSURE, TEMPERATURE, Normalisation


def refit_like(base: Normalisation, raw_steps: list[np.ndarray], *, scale_quantile: float = 0.99,
               typical: bool = False) -> Normalisation:
    """`base` refitted on `raw_steps` (one (n, 192) array per session; labels play no part), keeping
    its pressure knee, present floor and the typical peak uncalibrated recordings are scaled to.
    `typical`: the pressure scale is `base`'s times the group's median session peak over `base`'s
    (each above its floor), not the quantile of the steps' peaks: on a sensor that saturates, the
    quantile is the full scale for everyone and only a typical touch tells people apart."""
    fitted = Normalisation.fit(raw_steps, present_floor=base.present_floor, knee_kpa=base.pressure_knee_kpa,
                               scale_quantile=scale_quantile)
    if typical and base.pressure_typical_peak_kpa > base.pressure_floor_kpa:
        ratio = (fitted.pressure_typical_peak_kpa - fitted.pressure_floor_kpa) / (base.pressure_typical_peak_kpa
                                                                                 - base.pressure_floor_kpa)
        fitted = dataclasses.replace(fitted, pressure_scale_kpa=max(base.pressure_scale_kpa * ratio, 1e-3))
    return dataclasses.replace(fitted, pressure_typical_peak_kpa=base.pressure_typical_peak_kpa)


def map_into(raw: np.ndarray, own: Normalisation, target: Normalisation) -> np.ndarray:
    """(..., 192) raw features expressed in `target`'s units: target.apply(result) equals
    own.apply(raw). Both must share the pressure knee and the present floor (`refit_like`)."""
    if own.pressure_knee_kpa != target.pressure_knee_kpa or own.present_floor != target.present_floor:
        raise InvalidDataError("a group's normalisation must keep the model's pressure knee and present floor")
    out = np.array(raw, np.float64, copy=True)
    p = raw[..., PRESSURE] - own.pressure_floor_kpa
    knee = own.pressure_knee_kpa
    if knee > 0:  # log1p compression: equal compressed values
        ratio = np.log1p(target.pressure_scale_kpa / knee) / np.log1p(own.pressure_scale_kpa / knee)
        out[..., PRESSURE] = target.pressure_floor_kpa + knee * np.expm1(np.log1p(np.maximum(p, 0.0) / knee) * ratio)
    else:  # linear: affine, so nothing below the floor is lost (noise, shifts' fill)
        out[..., PRESSURE] = target.pressure_floor_kpa + p * (target.pressure_scale_kpa / own.pressure_scale_kpa)
    for block, (lo, hi), (t_lo, t_hi) in (
            (TEMPERATURE, (own.temperature_lo_c, own.temperature_hi_c), (target.temperature_lo_c, target.temperature_hi_c)),
            (ELECTROSTATIC, (own.electrostatic_lo, own.electrostatic_hi), (target.electrostatic_lo, target.electrostatic_hi))):
        out[..., block] = t_lo + (raw[..., block] - lo) * ((t_hi - t_lo) / (hi - lo))
    return out


def group_value(item: Item, column: str) -> str:
    """The item's value of a manifest column (`subject` as the dataset read it)."""
    return item.subject if column == "subject" else item.columns.get(column, "").strip()


def group_fits(ds: Dataset, indices: Iterable[int], column: str, base: Normalisation, *,
               scale_quantile: float = 0.99, typical: bool = False) -> dict[str, Normalisation]:
    """group value -> `base` refitted on that group's sessions among `indices` (labels unread)."""
    if column != "subject" and column not in ds.columns:
        raise InvalidDataError(f"{ds.root}: normalisation per {column!r}: the manifest has no such column "
                               f"(columns: {', '.join(ds.columns)})")
    members: dict[str, list[int]] = {}
    for i in indices:
        members.setdefault(group_value(ds.items[i], column), []).append(int(i))
    return {g: refit_like(base, [ds.items[i].raw for i in idx], scale_quantile=scale_quantile, typical=typical)
            for g, idx in sorted(members.items())}


def per_group(ds: Dataset, indices: Iterable[int], column: str, target: Normalisation, *,
              scale_quantile: float = 0.99, typical: bool = False) -> tuple[Dataset, dict[str, Normalisation]]:
    """(a copy of `ds` whose sessions at `indices` are each normalised with their group's own fit,
    expressed in `target`'s units (`map_into`), the fits). The other sessions and `ds` are unchanged;
    each group's fit reads only that group's sessions among `indices`."""
    idx = sorted(set(int(i) for i in indices))
    fits = group_fits(ds, idx, column, target, scale_quantile=scale_quantile, typical=typical)
    items = list(ds.items)
    for i in idx:
        it = items[i]
        # the frames' peaks were in the old units: the crops then take their peak from the mapped steps
        items[i] = dataclasses.replace(it, raw=map_into(it.raw, fits[group_value(it, column)], target),
                                       step_peaks_kpa=np.zeros(0))
    return dataclasses.replace(ds, items=items), fits
