"""Run recipes and references leave-one-group-out on the same folds; score per fold and pooled."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.config import option
from etouch_tools.errors import InvalidDataError
from etouch_tools.learn import metrics, person_norm, touch_features
from etouch_tools.dataset_dir import MANIFEST_NAME, write_manifest
from etouch_tools.learn.dataset import Dataset, index_map, load_dataset
from etouch_tools.learn.recipes import DESCRIPTIONS, RECIPES, recipe_config
from etouch_tools.learn.training import TrainConfig, make_windows, session_predictions
from etouch_tools.study import nested as nested_mod
from etouch_tools.study import references
from etouch_tools.study.folds import Fold, group_folds

REFERENCES: dict[str, tuple[Callable[..., np.ndarray], str]] = {
    "summary": (references.summary_baseline, "summary-feature baseline (class-weighted logistic regression, 12 touch features)"),
    "forest": (references.forest, f"random forest on the {len(touch_features.NAMES)} touch features "
                                  f"({references.FOREST_TREES} trees, classes balanced)"),
    "boost": (references.boost, f"gradient-boosted trees on the {len(touch_features.NAMES)} touch features "
                                f"(scikit-learn HistGradientBoosting, {references.BOOST_ITERATIONS} iterations, classes balanced)"),
    "cnn": (references.cnn, "non-spiking CNN-1D on the SNN's normalised windows"),
}


@dataclass(frozen=True)
class StudyConfig:
    """What a study runs: `run_study`'s defaults (and `study`'s options; a tuple is a comma-separated option)."""

    column: str = option("subject", "Manifest column whose values are held out one at a time (subject, date, ...).")
    recipes: tuple[str, ...] = option(("default", "paper"), "Training recipes, comma-separated (default, paper, shipped, ...).")
    refs: tuple[str, ...] = option(tuple(REFERENCES), "References, comma-separated: summary, forest, boost, cnn; 'none' for none.")
    seeds: tuple[int, ...] = option((0,), "Training seeds, comma-separated; tables show the median over them.")
    epochs: int | None = option(None, "Cap the recipes' epochs (quick looks; default: the recipe's).", min=1)
    bootstrap_seed: int = option(0, "Seed of the bootstrap intervals.")
    nested: bool = option(False, "Also choose the recipe (and the references' hyper-parameters) inside each outer fold on "
                                 "its training groups only, and score that choice.")
    inner_folds: int = option(0, "--nested: inner folds per outer fold; 0 = leave one training group out, K >= 2 = the "
                                 "training groups merged into K grouped folds.", min=0)


def run_study(data_dir: Path | str, *, column: str = StudyConfig.column,
              recipes: list[str] | tuple[str, ...] = StudyConfig.recipes, refs: list[str] | tuple[str, ...] = StudyConfig.refs,
              seeds: list[int] | tuple[int, ...] = StudyConfig.seeds, epochs: int | None = StudyConfig.epochs,
              bootstrap_seed: int = StudyConfig.bootstrap_seed, progress: Callable[[str], None] | None = None,
              nested: bool = StudyConfig.nested, inner_folds: int = StudyConfig.inner_folds) -> dict[str, Any]:
    """Every recipe and reference, every seed, on one set of leave-one-`column`-out folds.
    `nested`: besides, the recipe (among `recipes`) and the references' hyper-parameters
    (`references.GRIDS`) chosen inside each outer fold on its training groups alone
    (`study.nested`; `inner_folds` 0 = leave one group out, K >= 2 = K grouped folds)."""
    for name in recipes:
        if name not in RECIPES:
            raise InvalidDataError(f"unknown recipe {name!r} (known: {', '.join(RECIPES)})")
    for name in refs:
        if name not in REFERENCES:
            raise InvalidDataError(f"unknown reference {name!r} (known: {', '.join(REFERENCES)})")
    base_cfg = TrainConfig()
    ds = load_dataset(data_dir, step_ns=base_cfg.step_ns, sub_steps=base_cfg.sub_steps)
    folds = group_folds(ds, column)
    inner = nested_mod.inner_folds(ds, column, folds, k=inner_folds) if nested else []
    y = ds.labels()
    say = progress or (lambda line: None)
    cache = nested_mod.FitCache()
    methods = []
    grids: dict[str, dict[str, Callable[[Fold, int], np.ndarray]]] = {}
    for name in refs:
        fn, description = REFERENCES[name]
        grid = references.GRIDS.get(name, ({},))
        grids[name] = {_label(name, params, first=k == 0): cache.wrap(_label(name, params, first=k == 0),
                                                                      _reference_fit(fn, ds, base_cfg, params))
                       for k, params in enumerate(grid)}
        methods.append(_run_method(name, "reference", description, seeds, folds, y, bootstrap_seed, say,
                                   grids[name][name], names=ds.class_names))
    at_step = step_loader(data_dir, ds, base_cfg)

    snn_fits = {}
    for name in recipes:
        extra = {"epochs": epochs} if epochs else {}

        def fit(fold: Fold, seed: int, name: str = name, extra: dict = extra) -> np.ndarray:
            return _snn_fold(ds, fold, recipe_config(name, seed=seed, encoder_seed=seed, **extra), at_step)
        snn_fits[f"SNN {name}"] = cache.wrap(f"SNN {name}", fit)
        methods.append(_run_method(f"SNN {name}", "recipe", DESCRIPTIONS.get(name, name), seeds, folds, y,
                                   bootstrap_seed, say, snn_fits[f"SNN {name}"], names=ds.class_names, recipe=name))
    if nested:
        chosen_among = [(f"{name} nested", grid) for name, grid in grids.items() if len(grid) > 1]
        chosen_among += [("SNN nested", snn_fits)] if snn_fits else []
        for name, candidates in chosen_among:
            methods.append(_nested_method(name, candidates, seeds, folds, inner, y, bootstrap_seed, say, methods,
                                          names=ds.class_names))
    return {
        "data_dir": str(data_dir), "group_column": column, "sessions": len(ds.items), "skipped": ds.skipped,
        "class_names": list(ds.class_names), "chance": 1.0 / len(ds.class_names),
        "classes": {c: int((y == k).sum()) for k, c in enumerate(ds.class_names)}, "seeds": list(seeds),
        "bootstrap_seed": bootstrap_seed, "ci_percent": metrics.CI_PERCENT, "epochs": epochs,
        "files": [it.file for it in ds.items], "y": y.tolist(), "groups": [_group(ds, i, column) for i in range(len(ds.items))],
        "folds": [{"held_out": f.held_out, "n_train": len(f.train), "n_val": len(f.val), "n_test": len(f.test),
                   "train": list(f.train), "val": list(f.val), "test": list(f.test)} for f in folds],
        "touch_features": list(touch_features.NAMES),
        "methods": methods,
        **({"nested": {"inner_folds": inner_folds, "folds": [
            {"held_out": f.held_out, "inner": [{"held_out": g.held_out, "train": list(g.train), "val": list(g.val),
                                                "test": list(g.test)} for g in folds_in]}
            for f, folds_in in zip(folds, inner, strict=True)]}} if nested else {}),
    }


def _label(name: str, params: dict[str, Any], *, first: bool) -> str:
    """A candidate's name: the reference's own for its fixed (first) settings."""
    return name if first else f"{name} " + " ".join(f"{k}={v}" for k, v in params.items())


def _nested_method(name: str, candidates: dict[str, Callable[[Fold, int], np.ndarray]], seeds: Any, folds: list[Fold],
                   inner: list[list[Fold]], y: np.ndarray, bootstrap_seed: int, say: Callable[[str], None],
                   fixed: list[dict[str, Any]], *, names: tuple[str, ...]) -> dict[str, Any]:
    runs = []
    for seed in seeds:
        started = time.monotonic()
        pred, chosen = nested_mod.nested_predictions(candidates, folds, inner, y, seed, name=name, say=say)
        runs.append({**_scored(seed, y, pred, folds, bootstrap_seed, time.monotonic() - started, names), "chosen": chosen})
    pooled = [r["pooled"]["balanced_accuracy"] for r in runs]
    rows = [m for m in fixed if m["name"] in candidates]
    best = max(rows, key=lambda m: m["median_balanced_accuracy"])["name"] if rows else None
    return {"name": name, "kind": "nested", "candidates": list(candidates), "best_fixed": best,
            "description": f"chosen per held-out group among {', '.join(candidates)} on its training groups only "
                           "(inner folds by group), then scored once", "runs": runs,
            "median_balanced_accuracy": float(np.median(pooled)), "median_run": int(np.argsort(pooled)[len(pooled) // 2])}


def step_loader(data_dir: Path | str, ds: Dataset, cfg: TrainConfig) -> Callable[[int, int], tuple[Dataset, np.ndarray]]:
    """at_step(step_ns, sub_steps): the data at a model's step (loaded once per step; `ds` is the data
    at `cfg`'s) and where each session of `ds` landed in it."""
    loaded: dict[tuple[int, int], tuple[Dataset, np.ndarray]] = {(cfg.step_ns, cfg.sub_steps): (ds, np.arange(len(ds.items)))}

    def at_step(step_ns: int, sub_steps: int) -> tuple[Dataset, np.ndarray]:
        if (step_ns, sub_steps) not in loaded:
            other = load_dataset(data_dir, step_ns=step_ns, sub_steps=sub_steps)
            loaded[step_ns, sub_steps] = (other, index_map(ds, other))
        return loaded[step_ns, sub_steps]
    return at_step


def _group(ds: Dataset, i: int, column: str) -> str:
    it = ds.items[i]
    return it.subject if column == "subject" else it.columns.get(column, "").strip()


def _reference_fit(fn: Callable[..., np.ndarray], ds: Dataset, cfg: TrainConfig,
                   params: dict[str, Any]) -> Callable[[Fold, int], np.ndarray]:
    """A reference's fit on one fold and seed, bound to `fn` and `params` now (not to the loop's last ones)."""
    return lambda fold, seed: fn(ds, fold, seed=seed, cfg=cfg, **params)


def _run_method(name: str, kind: str, description: str, seeds: Any, folds: list[Fold], y: np.ndarray, bootstrap_seed: int,
                say: Callable[[str], None], fit: Callable[[Fold, int], np.ndarray], *, names: tuple[str, ...],
                **extra: Any) -> dict[str, Any]:
    runs = []
    for seed in seeds:
        pred = np.full(len(y), -1)
        started = time.monotonic()
        for fold in folds:
            test = list(fold.test)
            pred[test] = fit(fold, seed)
            say(f"{name}, seed {seed}, held out {fold.held_out}: balanced accuracy "
                f"{metrics.balanced_accuracy(y[test], pred[test]):.3f}")
        runs.append(_scored(seed, y, pred, folds, bootstrap_seed, time.monotonic() - started, names))
    pooled = [r["pooled"]["balanced_accuracy"] for r in runs]
    return {"name": name, "kind": kind, "description": description, **extra, "runs": runs,
            "median_balanced_accuracy": float(np.median(pooled)), "median_run": int(np.argsort(pooled)[len(pooled) // 2])}


def score_predictions(y: np.ndarray, pred: np.ndarray, *, bootstrap_seed: int,
                      names: tuple[str, ...] = wk.EMOTIONS) -> dict[str, Any]:
    """Balanced accuracy with its bootstrap interval, accuracy, macro-F1, recalls, confusion."""
    y, pred = np.asarray(y), np.asarray(pred)
    s = metrics.scores(y, pred, names)
    lo, hi = metrics.bootstrap_interval(y, pred, seed=bootstrap_seed, n_classes=len(names))
    return {"n": len(y), "balanced_accuracy": s["balanced_accuracy"], "ci": [lo, hi], "accuracy": s["accuracy"],
            "macro_f1": s["macro_f1"], "recall": {k: v["recall"] for k, v in s["per_class"].items() if v["support"]},
            "confusion": s["confusion"]}


def _scored(seed: int, y: np.ndarray, pred: np.ndarray, folds: list[Fold], bootstrap_seed: int, seconds: float,
            names: tuple[str, ...]) -> dict[str, Any]:
    def one(idx: list[int]) -> dict[str, Any]:
        return score_predictions(y[idx], pred[idx], bootstrap_seed=bootstrap_seed, names=names)
    return {"seed": seed, "seconds": round(seconds, 2), "pred": pred.tolist(), "pooled": one(list(range(len(y)))),
            "folds": [{"held_out": f.held_out, **one(list(f.test))} for f in folds]}


def _mapped(fold: Fold, remap: np.ndarray) -> Fold:
    def m(idx: tuple[int, ...]) -> tuple[int, ...]:
        return tuple(int(remap[i]) for i in idx)
    return Fold(fold.held_out, m(fold.train), m(fold.val), m(fold.test))


def _snn_fold(ds: Dataset, fold: Fold, cfg: TrainConfig,
              at_step: Callable[[int, int], tuple[Dataset, np.ndarray]], *, model_dir: Path | None = None) -> np.ndarray:
    """Train a recipe on the fold, as `train` would for a user: a manifest whose split column is
    the fold's parts, every session in the dataset's order; classes of the test sessions, read at
    the step the model chose (train may fit the window to the fold's training sessions).
    `model_dir`: where the model is written and kept (else a temporary folder)."""
    from etouch_tools.learn.training import train

    part = {**{i: "train" for i in fold.train}, **{i: "val" for i in fold.val}, **{i: "test" for i in fold.test}}
    members = sorted(part)  # only the fold's sessions: a nested study's inner fold never lists the outer test part
    with tempfile.TemporaryDirectory(prefix="etouch-study-") as tmp:
        root = Path(tmp)
        extra = (cfg.norm_per,) if cfg.norm_per not in ("", "file", "label", "subject", "split") else ()  # its groups
        rows = [{"file": ds.items[i].file, "label": ds.items[i].label, "subject": ds.items[i].subject, "split": part[i],
                 **{c: ds.items[i].columns.get(c, "") for c in extra}} for i in members]
        write_manifest(root / MANIFEST_NAME, rows, ("file", "label", "subject", "split", *extra))
        # The fold decides the parts, whatever split the recipe names; its files stay inside the dataset.
        model, report = train(ds.root, dataclasses.replace(cfg, split="manifest"), out_dir=model_dir or root / "model",
                              manifest=root / MANIFEST_NAME, every_class_trains=False)
    mds, remap = at_step(model.step_ns, model.sub_steps)
    read = {k: sorted(members[j] for j in v) for k, v in report["split"].items()}
    if read != {k: sorted(v) for k, v in fold.splits().items()} or tuple(model.class_names) != tuple(ds.class_names):
        raise InvalidDataError(f"{ds.root}: train read the fold's manifest differently (a session unusable at this step?)")
    fold = _mapped(fold, remap)
    if cfg.norm_per:  # the held-out group's own fit, on its own touch alone (labels unused: transductive)
        mds, _ = person_norm.per_group(mds, fold.test, cfg.norm_per, model.normalisation,
                                       scale_quantile=cfg.pressure_scale_quantile, typical=cfg.norm_per_typical)
    w = make_windows(mds, list(fold.test), model.normalisation, model.steps_per_window, modalities=model.modalities)
    return session_predictions(model, w, len(fold.test), seed=cfg.encoder_seed).argmax(1)
