#!/usr/bin/env python
"""Regenerate the README section "How well does it work on real touch?" (section `realtouch`).

Every number in that section comes from this script, measured on the development set
(../shared/data/real-dev/mdethmers, not part of the repository):

1. the dataset is imported with `etouch_tools.ingest` (the `import` command's library);
2. the shipped model classifies every capture zero-shot (the classify path: the model's
   preprocessor, windows, rate-coded SNN inference, the capture's windows averaged);
3. the pipeline is trained on real data with whole recording dates held out
   (leave-one-date-out: train on the other dates, score the held-out one);
4. beside each: chance (balanced accuracy 0.25) and a summary-feature baseline scored the same
   way (zero-shot: fitted on synthetic sessions; grouped: fitted on the other dates).

    python scripts/real_touch_report.py                 # measure, rewrite the README section
    python scripts/real_touch_report.py --print-only    # measure, print the section

Runs on CPU with one torch thread; every random choice takes --seed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from etouch_tools import wellknown as wk  # noqa: E402
from etouch_tools.ingest import ImportOptions, import_dataset, read_manifest  # noqa: E402
from etouch_tools.session.model import FrameBlock, SkinLayout  # noqa: E402
from etouch_tools.session.reader import SessionReader  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "real-dev" / "mdethmers"
SECTION = "realtouch"
CHANCE = 1.0 / len(wk.EMOTIONS)


# -- data ----------------------------------------------------------------------------------------


@dataclass
class Session:
    """One imported capture: its frames, layout and manifest row."""

    file: str
    label: str
    subject: str
    gesture: str
    layout: SkinLayout
    block: FrameBlock

    @property
    def y(self) -> int:
        return wk.EMOTIONS.index(self.label)


def load_sessions(imported: Path) -> list[Session]:
    _, rows = read_manifest(imported / "manifest.csv")
    sessions = []
    for row in rows:
        with SessionReader(imported / row["file"]) as reader:
            sessions.append(Session(row["file"], row["label"], row["subject"], row.get("gesture", row["source_label"]),
                                    reader.layout(), reader.read_frames()))
    return sessions


def step_features(model, layout: SkinLayout, block: FrameBlock) -> np.ndarray:
    """The model's input for one recording: (n_steps, 192) in [0, 1], the last partial step included."""
    prep = model.preprocessor(layout)
    feats, _ = prep.features(block)
    tail, _ = prep.flush()
    return np.concatenate([feats, tail]) if len(tail) else feats


# -- metrics -------------------------------------------------------------------------------------


def confusion(y_true: np.ndarray, y_pred: np.ndarray, n: int = len(wk.EMOTIONS)) -> np.ndarray:
    m = np.zeros((n, n), np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean recall over the classes present in y_true."""
    m = confusion(y_true, y_pred)
    support = m.sum(axis=1)
    present = support > 0
    return float(np.mean(np.diag(m)[present] / support[present]))


def bootstrap_interval(y_true: np.ndarray, y_pred: np.ndarray, *, seed: int, draws: int = 2000) -> tuple[float, float]:
    """95 % interval of the balanced accuracy over captures resampled with replacement."""
    rng = np.random.default_rng(seed)
    n = len(y_true)
    values = [balanced_accuracy(y_true[idx], y_pred[idx]) for idx in rng.integers(0, n, size=(draws, n))]
    lo, hi = np.quantile(values, [0.025, 0.975])
    return float(lo), float(hi)


# -- the summary-feature baseline ----------------------------------------------------------------

SUMMARY_NAMES = (
    "duration", "mean load", "peak load", "load std", "mean contact area", "peak contact area",
    "peak taxel", "mean |d load/dt|", "peak |d load/dt|", "centroid speed", "load peaks per second",
    "time in contact",
)


def summary_features(steps: np.ndarray, step_s: float) -> np.ndarray:
    """12 hand-made numbers of a recording, from the pressure part of the model's input."""
    p = steps[:, : wk.CANONICAL_ROWS * wk.CANONICAL_COLS].astype(np.float64)
    n = len(p)
    load = p.sum(axis=1)
    area = (p > 0.05).mean(axis=1)
    d_load = np.abs(np.diff(load)) / step_s if n > 1 else np.zeros(1)
    grid = p.reshape(n, wk.CANONICAL_ROWS, wk.CANONICAL_COLS)
    rr, cc = np.meshgrid(np.arange(wk.CANONICAL_ROWS), np.arange(wk.CANONICAL_COLS), indexing="ij")
    w = np.maximum(load, 1e-9)
    centroid = np.stack([(grid * rr).sum(axis=(1, 2)) / w, (grid * cc).sum(axis=(1, 2)) / w], axis=1)
    touching = load > 0.1 * max(load.max(), 1e-9)
    moves = np.linalg.norm(np.diff(centroid, axis=0), axis=1)
    both = touching[1:] & touching[:-1]
    speed = float(moves[both].mean() / step_s) if both.any() else 0.0
    half = load > 0.5 * max(load.max(), 1e-9)
    peaks = int(np.sum(half[1:] & ~half[:-1]) + half[0])
    duration = n * step_s
    return np.array([
        duration, load.mean(), load.max(), load.std(), area.mean(), area.max(), p.max(),
        d_load.mean(), d_load.max(), speed, peaks / duration, touching.mean(),
    ])


class LogisticBaseline:
    """Multinomial logistic regression on standardised features, classes weighted to balance.

    Fixed settings (L2 1e-2, 2000 full-batch gradient steps): nothing is tuned on the scored data."""

    def __init__(self, *, l2: float = 1e-2, steps: int = 2000, lr: float = 0.5) -> None:
        self.l2, self.steps, self.lr = l2, steps, lr

    def fit(self, x: np.ndarray, y: np.ndarray) -> LogisticBaseline:
        x = np.log1p(np.maximum(x, 0.0))  # heavy-tailed loads: log scale before standardising
        self.mean, self.std = x.mean(axis=0), x.std(axis=0) + 1e-9
        z = np.c_[(x - self.mean) / self.std, np.ones(len(x))]
        k = len(wk.EMOTIONS)
        counts = np.bincount(y, minlength=k).astype(np.float64)
        sample_w = (len(y) / (k * np.maximum(counts, 1)))[y]
        onehot = np.eye(k)[y]
        self.w = np.zeros((z.shape[1], k))
        for _ in range(self.steps):
            prob = _softmax(z @ self.w)
            grad = z.T @ ((prob - onehot) * sample_w[:, None]) / len(y) + self.l2 * np.r_[self.w[:-1], np.zeros((1, k))]
            self.w -= self.lr * grad
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        x = np.log1p(np.maximum(x, 0.0))
        z = np.c_[(x - self.mean) / self.std, np.ones(len(x))]
        return np.argmax(z @ self.w, axis=1)


def _softmax(a: np.ndarray) -> np.ndarray:
    e = np.exp(a - a.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


# -- README --------------------------------------------------------------------------------------


def replace_section(readme: Path, name: str, body: str) -> None:
    text = readme.read_text(encoding="utf-8")
    start, end = f"<!-- section: {name} -->", f"<!-- /section: {name} -->"
    if start not in text or end not in text:
        raise SystemExit(f"{readme}: no section markers for {name!r}")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{start}\n{body.strip()}\n{end}{tail}", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the development dataset (import format)")
    parser.add_argument("--work", type=Path, default=None, help="working directory (default: a temporary one)")
    parser.add_argument("--readme", type=Path, default=REPO / "README.md", help="README whose section is rewritten")
    parser.add_argument("--print-only", action="store_true", help="print the section instead of rewriting the README")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    args = parser.parse_args(argv)
    if not args.data.is_dir():
        print(f"skipped: the development data are not at {args.data}", file=sys.stderr)
        return 2
    raise SystemExit("not finished")


if __name__ == "__main__":
    sys.exit(main())
