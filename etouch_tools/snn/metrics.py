"""Classification metrics and the summary-feature baseline (numpy logistic regression)."""

from __future__ import annotations

from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.snn.features import PRESSURE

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


# -- summary-feature baseline --------------------------------------------------------------------

SUMMARY_FEATURES = ("mean_pressure_kpa", "peak_pressure_kpa", "contact_area_fraction", "contact_duration_s")


def summary_features(raw_steps: np.ndarray, *, step_s: float, floor_kpa: float, contact_kpa: float = 2.0) -> np.ndarray:
    """One session's raw step features -> mean and peak pressure, contact area, contact duration."""
    p = np.clip(raw_steps[:, PRESSURE] - floor_kpa, 0.0, None)
    touched = p > contact_kpa
    in_contact = touched.any(axis=1)
    return np.array([
        p.mean(),
        p.max(),
        touched.mean(axis=1)[in_contact].mean() if in_contact.any() else 0.0,
        in_contact.sum() * step_s,
    ])


class LogisticBaseline:
    """Multinomial logistic regression on standardised (log1p) summary features, full-batch GD."""

    def __init__(self, *, l2: float = 1e-3, iterations: int = 2000, lr: float = 0.5) -> None:
        self.l2, self.iterations, self.lr = l2, iterations, lr

    def fit(self, x: np.ndarray, y: np.ndarray, n_classes: int = len(wk.EMOTIONS)) -> LogisticBaseline:
        z = np.log1p(np.maximum(x, 0.0))
        self.mean, self.std = z.mean(axis=0), z.std(axis=0) + 1e-9
        z = (z - self.mean) / self.std
        onehot = np.eye(n_classes)[y]
        self.w = np.zeros((z.shape[1], n_classes))
        self.b = np.zeros(n_classes)
        for _ in range(self.iterations):
            p = _softmax(z @ self.w + self.b)
            g = p - onehot
            self.w -= self.lr * (z.T @ g / len(z) + self.l2 * self.w)
            self.b -= self.lr * g.mean(axis=0)
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        z = (np.log1p(np.maximum(x, 0.0)) - self.mean) / self.std
        return np.argmax(z @ self.w + self.b, axis=1)


def _softmax(z: np.ndarray) -> np.ndarray:
    z = np.exp(z - z.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)
