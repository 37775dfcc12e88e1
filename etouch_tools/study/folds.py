"""Leave-one-group-out folds over any manifest column, with a validation part for early stopping.

A fold holds one group's sessions out as its test part; of the other groups' sessions a
stratified share is the validation part (early stopping of the networks), the rest training.
Every method of a study is fitted and scored on the same folds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.learn.dataset import Dataset, group_blocks

VAL_FRACTION = 0.15
MIN_PER_CLASS = 2  # per class in a fold's training groups: one to fit, one to validate on


@dataclass(frozen=True)
class Fold:
    held_out: str  # the group value scored in this fold
    train: tuple[int, ...]  # dataset indices
    val: tuple[int, ...]
    test: tuple[int, ...]

    @property
    def fit(self) -> list[int]:
        """Training plus validation sessions: what a method without early stopping is fitted on."""
        return sorted(self.train + self.val)

    def splits(self) -> dict[str, list[int]]:
        return {"train": list(self.train), "val": list(self.val), "test": list(self.test)}


def group_of(ds: Dataset, column: str) -> list[str]:
    """Each session's value of a manifest column (`subject` also for a directory without a manifest)."""
    if column not in ds.columns:
        raise InvalidDataError(f"{ds.root}: the manifest has no column {column!r} (columns: {', '.join(ds.columns)})")
    return [it.subject if column == "subject" else it.columns.get(column, "").strip() for it in ds.items]


def group_folds(ds: Dataset, column: str, *, seed: int = 0, within: Sequence[int] | None = None,
                blocks: int = 0) -> list[Fold]:
    """One fold per value of `column`; refuses (one line) folds no method could be fitted on.
    `within`: only these sessions (a nested study's inner folds, inside an outer fold's training
    part); `blocks` > 0: the values merged into that many grouped folds (`group_blocks`)."""
    groups = np.array(group_of(ds, column))
    idx_all = np.arange(len(groups)) if within is None else np.array(sorted(within), int)
    values = sorted(set(groups[idx_all].tolist()))
    where = f"{ds.root}: column {column!r}"
    if len(values) < 2:
        raise InvalidDataError(f"{where} has one value ({values[0]!r}); leave-one-group-out needs at least 2")
    block_of = group_blocks(values, blocks, seed=seed) if blocks > 0 else {v: k for k, v in enumerate(values)}
    y = ds.labels()
    present = sorted(set(y[idx_all].tolist()))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF01D]))
    folds = []
    for b in sorted(set(block_of.values())):
        value = "+".join(v for v in values if block_of[v] == b)
        held = np.array([block_of[g] == b for g in groups[idx_all]], bool)
        test, rest = idx_all[held], idx_all[~held]
        train, val = [], []
        for c in present:
            idx = rest[y[rest] == c]
            if len(idx) < MIN_PER_CLASS:
                have = "no session" if len(idx) == 0 else f"only {len(idx)} session"
                raise InvalidDataError(f"{where}: holding out {value!r} leaves {have} of class {ds.class_names[c]!r} in the "
                                       f"other groups; each fold needs at least {MIN_PER_CLASS} per class (fit + validation)")
            idx = rng.permutation(idx)
            n_val = max(1, int(round(len(idx) * VAL_FRACTION)))
            val += idx[:n_val].tolist()
            train += idx[n_val:].tolist()
        folds.append(Fold(value, tuple(sorted(train)), tuple(sorted(val)), tuple(test.tolist())))
    return folds
