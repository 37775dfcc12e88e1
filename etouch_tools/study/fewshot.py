"""Few-shot adaptation measured leave one person out (`study --shots K[,K...]`).

For each held-out person (a value of the fold column): the base model is trained on the other
people exactly as `study` trains a recipe (`harness._snn_fold`, the same folds); then for each K
and each draw, `learn.adapt` adapts its readout to K of that person's touches per class (drawn
with the draw's seed; fine-tuned, or mixed with the shots' prototypes in mode `prototype`) and the adapted model scores the rest of that person's touches, never the
shots. K = 0 is the base model on all of the person's touches (the `study` row of the recipe).

A person takes part in a K only when every class they performed has more than K touches (K shots
and at least one to score); the others are listed as excluded for that K, so a row's people can
differ between K. Each K > 0 row also scores the base model on exactly the touches the adapted
models scored (`base_same_touches`): the paired gain. Scores are pooled over the people of the
row: the median over draws, with the 95 % bootstrap interval of the median draw and the range
over draws. With `readout+norm` the normalisation is refitted on all of the held-out person's
touches, the scored ones included, labels unused (transductive: the unlabelled touch of the first
minute a robot spends with someone).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.config import option
from etouch_tools.errors import InvalidDataError
from etouch_tools.learn import metrics
from etouch_tools.learn.adapt import MODES, AdaptConfig, adapt
from etouch_tools.learn.dataset import Dataset, load_dataset
from etouch_tools.snn.model import load_model
from etouch_tools.learn.recipes import RECIPES, recipe_config
from etouch_tools.learn.training import TrainConfig, make_windows, session_predictions
from etouch_tools.study.folds import Fold, group_folds
from etouch_tools.study.harness import StudyConfig, _snn_fold, score_predictions, step_loader


# adapt's modes that use the shots; `norm` reads no labels (measured by `study --recipe person-norm`)
SHOT_MODES = tuple(m for m in MODES if m != "norm")


@dataclass(frozen=True)
class FewShotConfig:
    """How the held-out person's shots are drawn and used: `run_fewshot`'s defaults (and `study --shots`' options)."""

    draws: int = option(5, "--shots: draws of the K touches per held-out person.", min=1)
    mode: str = option(SHOT_MODES[0], "--shots: readout, readout+norm (normalisation refitted on the person's touches, labels "
                                   "unused) or prototype (no training: the shots' hidden spike counts mixed into the readout).")


def run_fewshot(data_dir: Path | str, *, shots: list[int] | tuple[int, ...] = (0, 1, 3, 5), draws: int = FewShotConfig.draws,
                column: str = StudyConfig.column, recipe: str = "default", seed: int = 0, epochs: int | None = StudyConfig.epochs,
                adapt_epochs: int = AdaptConfig.epochs, mode: str = FewShotConfig.mode,
                bootstrap_seed: int = StudyConfig.bootstrap_seed,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Base model per held-out group, adapted with K shots per class over `draws` draws."""
    ks = sorted(set(shots))
    if not ks or ks[0] < 0 or draws < 1:
        raise InvalidDataError(f"--shots {','.join(map(str, shots))} --draws {draws}: shots >= 0, at least one draw")
    if mode == "norm":
        raise InvalidDataError("few-shot study: mode norm uses no shots (it refits the normalisation on the person's "
                               "unlabelled touches); measure it with `study --recipe person-norm`")
    if recipe not in RECIPES or mode not in SHOT_MODES:
        raise InvalidDataError(f"few-shot study: unknown recipe {recipe!r} or mode {mode!r} "
                               f"(recipes: {', '.join(RECIPES)}; modes: {', '.join(SHOT_MODES)})")
    say = progress or (lambda line: None)
    base_cfg = TrainConfig()
    ds = load_dataset(data_dir, step_ns=base_cfg.step_ns, sub_steps=base_cfg.sub_steps)
    folds = group_folds(ds, column)
    y = ds.labels()
    cfg = recipe_config(recipe, seed=seed, encoder_seed=seed, **({"epochs": epochs} if epochs else {}))
    at_step = step_loader(data_dir, ds, base_cfg)

    base_pred = np.full(len(y), -1)
    adapted: dict[int, list[dict[int, int]]] = {k: [{} for _ in range(draws)] for k in ks if k > 0}
    shot_files: dict[int, list[list[str]]] = {k: [[] for _ in range(draws)] for k in adapted}
    excluded: dict[int, list[str]] = {k: [] for k in adapted}
    seconds = {k: 0.0 for k in ks}  # per K, over the folds
    for fold in folds:
        with tempfile.TemporaryDirectory(prefix="etouch-fewshot-") as tmp:
            started = time.monotonic()
            base_pred[list(fold.test)] = _snn_fold(ds, fold, cfg, at_step, model_dir=Path(tmp) / "base")
            seconds[0] = seconds.get(0, 0.0) + time.monotonic() - started  # K = 0: training the base model
            base = load_model(Path(tmp) / "base")
            say(f"held out {fold.held_out}: K=0 balanced accuracy "
                f"{metrics.balanced_accuracy(y[list(fold.test)], base_pred[list(fold.test)]):.3f}")
            for k in adapted:
                short = _too_few(ds, fold, k)
                if short:
                    excluded[k].append(f"{fold.held_out}: {short}")
                    continue
                started = time.monotonic()
                for d in range(draws):
                    scored, pred, used = _adapted_predictions(ds, fold, base, k, d, mode=mode, column=column,
                                                        epochs=adapt_epochs, at_step=at_step, out=Path(tmp) / f"k{k}-d{d}",
                                                        encoder_seed=cfg.encoder_seed)
                    adapted[k][d].update(zip(scored, pred.tolist()))
                    shot_files[k][d] += used
                    say(f"held out {fold.held_out}: K={k} draw {d}: balanced accuracy "
                        f"{metrics.balanced_accuracy(y[scored], pred):.3f} on {len(scored)} touches "
                        f"(base {metrics.balanced_accuracy(y[scored], base_pred[scored]):.3f} on the same)")
                seconds[k] += time.monotonic() - started
    names = ds.class_names
    rows = []
    runs: list[dict[str, Any]]
    for k in ks:
        if k == 0:
            every = list(range(len(y)))
            runs = [{"draw": None, "pred": {str(i): int(base_pred[i]) for i in every},
                     "pooled": score_predictions(y, base_pred, bootstrap_seed=bootstrap_seed, names=names)}]
            rows.append(_row(0, runs, seconds[0], people=[f.held_out for f in folds], excluded=[]))
            continue
        runs = []
        for d, preds in enumerate(adapted[k]):
            if not preds:
                continue
            idx = sorted(preds)
            p = np.array([preds[i] for i in idx])
            runs.append({"draw": d, "pred": {str(i): int(preds[i]) for i in idx}, "shot_files": shot_files[k][d],
                         "pooled": score_predictions(y[idx], p, bootstrap_seed=bootstrap_seed, names=names),
                         "base_same_touches": score_predictions(y[idx], base_pred[idx], bootstrap_seed=bootstrap_seed, names=names)})
        people = [f.held_out for f in folds if not any(e.startswith(f"{f.held_out}: ") for e in excluded[k])]
        rows.append(_row(k, runs, seconds[k], people=people, excluded=excluded[k]))
    return {
        "data_dir": str(data_dir), "group_column": column, "sessions": len(ds.items), "skipped": ds.skipped,
        "class_names": list(names), "chance": 1.0 / len(names), "recipe": recipe, "seed": seed, "epochs": epochs,
        "adapt_epochs": adapt_epochs, "mode": mode, "draws": draws, "bootstrap_seed": bootstrap_seed,
        "base_seconds": round(seconds[0], 1), "ci_percent": metrics.CI_PERCENT, "files": [it.file for it in ds.items], "y": y.tolist(),
        "folds": [{"held_out": f.held_out, "n_test": len(f.test), "test": list(f.test)} for f in folds],
        "shots": rows,
    }


def _too_few(ds: Dataset, fold: Fold, k: int) -> str:
    """Why the held-out group cannot give K shots per class and still have touch to score ('' if it can)."""
    counts = np.bincount(ds.labels()[list(fold.test)], minlength=len(ds.class_names))
    short = [f"{ds.class_names[c]} {n}" for c, n in enumerate(counts) if 0 < n <= k]
    return f"{len(short)} class(es) with {k} or fewer touches ({', '.join(short[:3])}{', ...' if len(short) > 3 else ''})" if short else ""


def _adapted_predictions(ds: Dataset, fold: Fold, base: Any, k: int, draw: int, *, mode: str, column: str, epochs: int,
                         at_step: Callable[[int, int], tuple[Dataset, np.ndarray]], out: Path,
                         encoder_seed: int) -> tuple[list[int], np.ndarray, list[str]]:
    """(dataset indices scored: the held-out touches that were not shots, their predicted classes, the shots' files)."""
    new, report = adapt(base, ds.root, shots_per_class=k, seed=draw, mode=mode, subject=fold.held_out, column=column,
                        out_dir=out, epochs=epochs)
    shot_files = set(report["files"])
    scored = [i for i in fold.test if ds.items[i].file not in shot_files]
    mds, remap = at_step(new.step_ns, new.sub_steps)
    w = make_windows(mds, [int(remap[i]) for i in scored], new.normalisation, new.steps_per_window, modalities=new.modalities)
    return scored, session_predictions(new, w, len(scored), seed=encoder_seed).argmax(1), report["files"]


def _row(k: int, runs: list[dict[str, Any]], seconds: float, *, people: list[str], excluded: list[str]) -> dict[str, Any]:
    scores = [r["pooled"]["balanced_accuracy"] for r in runs]
    median = int(np.argsort(scores)[len(scores) // 2]) if runs else None
    return {"shots": k, "runs": runs, "median_run": median, "people": people, "excluded": excluded,
            "median_balanced_accuracy": float(np.median(scores)) if runs else None,
            "range": [float(min(scores)), float(max(scores))] if runs else None, "seconds": round(seconds, 1)}
