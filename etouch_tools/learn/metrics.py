"""Classification metrics and the summary-feature baseline (numpy logistic regression on touch features)."""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.learn import touch_features

# The paper's reported figures, shown beside ours (per-class accuracy; F1 range).
PAPER_ACCURACY = {"stress": 0.92, "neutral": 0.90, "comfort": 0.88, "affection": 0.85}
PAPER_F1_RANGE = (0.84, 0.92)


def confusion(y_true: np.ndarray, y_pred: np.ndarray, n: int = len(wk.EMOTIONS)) -> np.ndarray:
    """(n, n) counts: rows = true class, columns = predicted class."""
    m = np.zeros((n, n), np.int64)
    np.add.at(m, (np.asarray(y_true, int), np.asarray(y_pred, int)), 1)
    return m


def scores(y_true: np.ndarray, y_pred: np.ndarray, names: tuple[str, ...] = wk.EMOTIONS) -> dict[str, Any]:
    """Per-class precision/recall/F1/accuracy (= recall: the share of that class classified right),
    macro-F1, accuracy, balanced accuracy (mean recall over classes present) and the confusion matrix."""
    m = confusion(y_true, y_pred, len(names))
    tp = np.diag(m).astype(float)
    support = m.sum(axis=1)
    predicted = m.sum(axis=0)
    precision = np.divide(tp, predicted, out=np.zeros_like(tp), where=predicted > 0)
    recall = np.divide(tp, support, out=np.zeros_like(tp), where=support > 0)
    f1 = np.divide(2 * precision * recall, precision + recall, out=np.zeros_like(tp), where=(precision + recall) > 0)
    present = support > 0
    per_class = {
        name: {"precision": float(precision[i]), "recall": float(recall[i]), "f1": float(f1[i]),
               "accuracy": float(recall[i]), "support": int(support[i])}
        for i, name in enumerate(names)
    }
    total = int(m.sum())
    return {
        "n": total,
        "accuracy": float(tp.sum() / total) if total else 0.0,
        "balanced_accuracy": float(recall[present].mean()) if present.any() else 0.0,
        "macro_f1": float(f1[present].mean()) if present.any() else 0.0,
        "per_class": per_class,
        "confusion": m.tolist(),
        "class_names": list(names),
    }


# -- summary-feature baseline (the one reference every report uses: evaluate, train, study) ----


def baseline_predict(x_train: np.ndarray, y_train: np.ndarray, x_eval: np.ndarray, *,
                     n_classes: int = len(wk.EMOTIONS)) -> np.ndarray:
    """The summary-feature baseline: a LogisticBaseline on the 12 `touch_features.SUMMARY_FEATURES`
    of the rows of `touch_features.feature_matrix` (all features; the subset is taken here),
    fitted on the training recordings, predicting the evaluated ones."""
    cols = touch_features.SUMMARY_INDEX
    clf = LogisticBaseline().fit(np.asarray(x_train)[:, cols], np.asarray(y_train), n_classes)
    return clf.predict(np.asarray(x_eval)[:, cols])


class LogisticBaseline:
    """Multinomial logistic regression on standardised log1p features, classes weighted to balance.

    Fixed settings (L2 1e-2, 2000 full-batch gradient steps): nothing is tuned on the scored data."""

    def __init__(self, *, l2: float = 1e-2, iterations: int = 2000, lr: float = 0.5) -> None:
        self.l2, self.iterations, self.lr = l2, iterations, lr

    def fit(self, x: np.ndarray, y: np.ndarray, n_classes: int = len(wk.EMOTIONS)) -> LogisticBaseline:
        z = np.log1p(np.maximum(x, 0.0))  # heavy-tailed loads: log scale before standardising
        self.mean, std = z.mean(axis=0), z.std(axis=0)
        # A feature constant in training (synthetic sessions all last 5 s) carries nothing: its
        # weight stays 0, and a unit scale keeps unseen values from blowing up.
        self.std = np.where(std > 1e-6, std, 1.0)
        z = np.c_[(z - self.mean) / self.std, np.ones(len(z))]
        counts = np.bincount(y, minlength=n_classes).astype(np.float64)
        sample_w = (len(y) / (n_classes * np.maximum(counts, 1)))[y]
        onehot = np.eye(n_classes)[y]
        self.w = np.zeros((z.shape[1], n_classes))
        for _ in range(self.iterations):
            grad = z.T @ ((_softmax(z @ self.w) - onehot) * sample_w[:, None]) / len(y)
            grad[:-1] += self.l2 * self.w[:-1]
            self.w -= self.lr * grad
        return self

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        z = (np.log1p(np.maximum(x, 0.0)) - self.mean) / self.std
        return _softmax(np.c_[z, np.ones(len(z))] @ self.w)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return np.argmax(self.predict_proba(x), axis=1)


def _softmax(z: np.ndarray) -> np.ndarray:
    z = np.exp(z - z.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


# -- intervals -------------------------------------------------------------------------------------

CI_PERCENT = 95.0


def balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean recall over the classes present in y_true."""
    y_true, y_pred = np.asarray(y_true, int), np.asarray(y_pred, int)
    n = max(len(wk.EMOTIONS), int(max(y_true.max(initial=0), y_pred.max(initial=0))) + 1)
    return scores(y_true, y_pred, tuple(str(k) for k in range(n)))["balanced_accuracy"]


def bootstrap_interval(y_true: np.ndarray, y_pred: np.ndarray, *, seed: int, draws: int = 2000,
                       n_classes: int = len(wk.EMOTIONS)) -> tuple[float, float]:
    """CI_PERCENT interval of the balanced accuracy over sessions resampled with replacement (seeded)."""
    y_true, y_pred = np.asarray(y_true, int), np.asarray(y_pred, int)
    n = len(y_true)
    if n == 0:
        return 0.0, 0.0
    idx = np.random.default_rng(seed).integers(0, n, size=(draws, n))
    k = max(n_classes, int(max(y_true.max(), y_pred.max())) + 1)
    # Confusion counts of every draw at once: the loop over draws costs more than the scoring.
    m = np.zeros((draws, k, k))
    np.add.at(m, (np.repeat(np.arange(draws), n), y_true[idx].ravel(), y_pred[idx].ravel()), 1)
    support = m.sum(axis=2)
    recall = np.divide(np.diagonal(m, axis1=1, axis2=2), support, out=np.full_like(support, np.nan), where=support > 0)
    values = np.nanmean(recall, axis=1)
    tail = (1.0 - CI_PERCENT / 100.0) / 2.0
    lo, hi = np.quantile(values, [tail, 1.0 - tail])
    return float(lo), float(hi)
