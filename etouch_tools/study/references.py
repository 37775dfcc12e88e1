"""The references a recipe is measured against, each fitted on a fold exactly as the SNN is.

- `summary`: the package's summary-feature baseline (`learn.metrics.baseline_predict`, the one
  `evaluate` and `train` print: 12 of the touch features), fitted on the fold's training groups.
- `forest`: a random forest (scikit-learn) on all the touch features (`learn.touch_features`).
- `boost`: gradient-boosted trees (scikit-learn's HistGradientBoostingClassifier) on the same.
- `cnn`: a non-spiking network (`snn.network.CNN1D`) on the SNN's own input, the normalised
  windows, analog instead of rate-coded; early stopping on the fold's validation part.

Each returns the predicted class of every test session of the fold. `forest` and `boost` take
keyword hyper-parameters; `GRIDS` is the tiny grid `study --nested` chooses them from.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

from etouch_tools.errors import EtouchError
from etouch_tools.learn import metrics, touch_features
from etouch_tools.learn.dataset import Dataset
from etouch_tools.snn.features import Normalisation
from etouch_tools.learn.training import TrainConfig, make_windows, session_means
from etouch_tools.study.folds import Fold

FOREST_TREES = 300
BOOST_ITERATIONS = 100  # scikit-learn's defaults (100 at 0.1)
BOOST_LEARNING_RATE = 0.1
# Hyper-parameters `study --nested` chooses among on the training groups (the first: the fixed row's).
GRIDS: dict[str, tuple[dict[str, Any], ...]] = {
    "forest": ({"min_samples_leaf": 1}, {"min_samples_leaf": 5}),
    "boost": ({"min_samples_leaf": 5}, {"min_samples_leaf": 20}),
}
CNN_EPOCHS = 60
CNN_PATIENCE = 10


class MissingExtraError(EtouchError):
    """An optional dependency of the study harness is not installed."""


def require(module: str, what: str) -> Any:
    """Import an optional dependency or say which extra installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(f"{what} needs {module.split('.')[0]}: pip install 'etouch-tools[study]'") from None


def features(ds: Dataset, cfg: TrainConfig) -> np.ndarray:
    """The touch features of every session of `ds` (nothing fitted: computed once per dataset and step)."""
    key = (id(ds), cfg.step_ns)
    held = _FEATURES.get(key)
    if held is None or held[0]() is not ds:
        held = (weakref.ref(ds), touch_features.feature_matrix([it.raw for it in ds.items], step_s=cfg.step_ns / 1e9))
        _FEATURES[key] = held
        weakref.finalize(ds, _FEATURES.pop, key, None)
    return held[1]


_FEATURES: dict[tuple[int, int], tuple[weakref.ref, np.ndarray]] = {}


def summary_baseline(ds: Dataset, fold: Fold, *, seed: int, cfg: TrainConfig) -> np.ndarray:
    x, y = features(ds, cfg), ds.labels()
    return metrics.baseline_predict(x[fold.fit], y[fold.fit], x[list(fold.test)], n_classes=len(ds.class_names))


def forest(ds: Dataset, fold: Fold, *, seed: int, cfg: TrainConfig, min_samples_leaf: int = 1) -> np.ndarray:
    ensemble = require("sklearn.ensemble", "the random-forest reference")
    x = features(ds, cfg)
    clf = ensemble.RandomForestClassifier(n_estimators=FOREST_TREES, class_weight="balanced", random_state=seed, n_jobs=1,
                                          min_samples_leaf=min_samples_leaf)
    clf.fit(x[fold.fit], ds.labels()[fold.fit])
    return clf.predict(x[list(fold.test)]).astype(int)


def boost(ds: Dataset, fold: Fold, *, seed: int, cfg: TrainConfig, min_samples_leaf: int = 5) -> np.ndarray:
    """Histogram gradient boosting, classes balanced by sample weights, a fixed number of
    iterations (no early stopping: its internal split would not be grouped by person)."""
    ensemble = require("sklearn.ensemble", "the gradient-boosting reference")
    x, y = features(ds, cfg), ds.labels()[fold.fit]
    counts = np.bincount(y, minlength=len(ds.class_names)).astype(np.float64)
    weight = (len(y) / (len(ds.class_names) * np.maximum(counts, 1.0)))[y]
    clf = ensemble.HistGradientBoostingClassifier(max_iter=BOOST_ITERATIONS, learning_rate=BOOST_LEARNING_RATE,
                                                  min_samples_leaf=min_samples_leaf, early_stopping=False,
                                                  random_state=seed)
    # One OpenMP thread: on a shared 2-core box its default (every core, spinning) is many times slower.
    with require("threadpoolctl", "the gradient-boosting reference").threadpool_limits(limits=1):
        clf.fit(x[fold.fit], y, sample_weight=weight)
        return clf.predict(x[list(fold.test)]).astype(int)


def cnn(ds: Dataset, fold: Fold, *, seed: int, cfg: TrainConfig) -> np.ndarray:
    """CNN1D trained like the SNN (Adam, cross-entropy, windows with half-window hop, selection on
    validation session accuracy) but without augmentation or rate coding."""
    import torch
    import torch.nn.functional as F

    from etouch_tools.snn.network import CNN1D

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC11]))
    norm = Normalisation.fit([ds.items[i].raw for i in fold.train], scale_quantile=cfg.pressure_scale_quantile)
    T = cfg.steps_per_window
    tr = make_windows(ds, list(fold.train), norm, T, hop=max(1, T // 2))
    va = make_windows(ds, list(fold.val), norm, T)
    te = make_windows(ds, list(fold.test), norm, T)
    y_val = ds.labels()[list(fold.val)]
    net = CNN1D(n_out=len(ds.class_names))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    best, best_score, stale = {k: v.clone() for k, v in net.state_dict().items()}, -1.0, 0
    for _ in range(CNN_EPOCHS):
        net.train()
        order = rng.permutation(len(tr.x))
        for start in range(0, len(order), cfg.batch_size):
            idx = order[start:start + cfg.batch_size]
            loss = F.cross_entropy(net(torch.from_numpy(tr.x[idx])), torch.from_numpy(tr.y[idx]))
            opt.zero_grad()
            loss.backward()
            opt.step()
        score = float((_session_probs(net, va, len(fold.val), len(ds.class_names)).argmax(1) == y_val).mean())
        if score > best_score:
            best, best_score, stale = {k: v.clone() for k, v in net.state_dict().items()}, score, 0
        else:
            stale += 1
            if stale >= CNN_PATIENCE:
                break
    net.load_state_dict(best)
    return _session_probs(net, te, len(fold.test), len(ds.class_names)).argmax(1)


def _session_probs(net: Any, w: Any, n_sessions: int, n_classes: int) -> np.ndarray:
    """Mean window softmax per session: the SNN's session prediction rule (`session_means`)."""
    import torch

    net.eval()

    def softmax(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return torch.softmax(net(torch.from_numpy(x)), dim=1).numpy()
    return session_means(w.session, n_sessions, softmax, w.x, n_classes=n_classes)
