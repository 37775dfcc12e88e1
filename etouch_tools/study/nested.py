"""Nested selection (`study --nested`): a choice made on the training groups only.

In each outer fold (one group held out), every candidate (a recipe, or a reference's
hyper-parameters) is scored by inner folds over the outer fold's training groups alone: leave one
of them out at a time, or, with `--inner-folds K`, K grouped folds. The candidate with the best
pooled inner balanced accuracy (the first on ties) is then fitted on the whole outer training
part and scores the held-out group once. That refit is the same training as the candidate's
fixed row on that fold, so the harness reuses it (`FitCache`) instead of repeating it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from etouch_tools.errors import InvalidDataError
from etouch_tools.learn import metrics
from etouch_tools.learn.dataset import Dataset
from etouch_tools.study.folds import Fold, group_folds, group_of

MIN_GROUPS = 3  # an outer fold's training part must hold 2 groups to be split by group


def inner_folds(ds: Dataset, column: str, outer: list[Fold], *, k: int = 0, seed: int = 0) -> list[list[Fold]]:
    """For each outer fold, the inner folds over its training groups (train + val sessions only:
    never the outer test part). k = 0: leave one training group out; k >= 2: k grouped folds.
    Refuses, in one line, what cannot be split so."""
    groups = group_of(ds, column)
    n_values = len(set(groups))
    if n_values < MIN_GROUPS:
        raise InvalidDataError(f"{ds.root}: --nested needs at least {MIN_GROUPS} values of column {column!r} (each outer "
                               f"fold's training groups are split again by group); it has {n_values}")
    if k == 1:
        raise InvalidDataError("--inner-folds 1: one fold has nothing to fit on; use 0 (leave one group out) or >= 2")
    out = []
    for fold in outer:
        training = sorted({groups[i] for i in fold.fit})
        if k > len(training):
            raise InvalidDataError(f"{ds.root}: --inner-folds {k}: holding out {fold.held_out!r} leaves {len(training)} "
                                   f"groups of column {column!r} to split into {k} inner folds")
        out.append(group_folds(ds, column, seed=seed, within=fold.fit, blocks=k))
    return out


def choose(candidates: dict[str, Callable[[Fold], np.ndarray]], inner: list[Fold], y: np.ndarray,
           say: Callable[[str], None] = lambda line: None) -> tuple[str, dict[str, float]]:
    """(the chosen candidate, each candidate's pooled balanced accuracy over the inner folds)."""
    test = np.concatenate([np.asarray(f.test, int) for f in inner])
    scored: dict[str, float] = {}
    for label, fit in candidates.items():
        pred = np.concatenate([np.asarray(fit(f), int) for f in inner])
        scored[label] = metrics.balanced_accuracy(y[test], pred)
        say(f"  inner folds, {label}: balanced accuracy {scored[label]:.3f}")
    return max(scored, key=lambda label: scored[label]), scored


class FitCache:
    """Each (candidate, fold, seed) fitted once: fixed rows and nested refits share the run."""

    def __init__(self) -> None:
        self._done: dict[tuple, np.ndarray] = {}

    def wrap(self, label: str, fit: Callable[[Fold, int], np.ndarray]) -> Callable[[Fold, int], np.ndarray]:
        def cached(fold: Fold, seed: int) -> np.ndarray:
            key = (label, fold.train, fold.val, fold.test, seed)
            if key not in self._done:
                self._done[key] = np.asarray(fit(fold, seed), int)
            return self._done[key]
        return cached


def nested_predictions(candidates: dict[str, Callable[[Fold, int], np.ndarray]], outer: list[Fold],
                       inner: list[list[Fold]], y: np.ndarray, seed: int, *, name: str,
                       say: Callable[[str], None]) -> tuple[np.ndarray, list[dict]]:
    """Held-out predictions of the nested procedure for one seed, and each outer fold's choice."""
    pred = np.full(len(y), -1)
    chosen = []
    for fold, folds_in in zip(outer, inner, strict=True):
        say(f"{name}, seed {seed}, held out {fold.held_out}: choosing on {len(folds_in)} inner folds")
        label, scored = choose({c: _at_seed(fit, seed) for c, fit in candidates.items()}, folds_in, y, say)
        pred[list(fold.test)] = candidates[label](fold, seed)
        chosen.append({"held_out": fold.held_out, "chosen": label, "inner_balanced_accuracy": scored})
    return pred, chosen


def _at_seed(fit: Callable[[Fold, int], np.ndarray], seed: int) -> Callable[[Fold], np.ndarray]:
    """A candidate's fit at one seed, bound now (not to the loop's last candidate)."""
    return lambda fold: fit(fold, seed)
