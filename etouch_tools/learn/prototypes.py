"""Prototype readout for few-shot adaptation: the K shots of a new person define a direction per
class in the frozen hidden layer's spike counts, mixed into the model's readout. No gradient.

The readout's output neuron c integrates the current W2[c] . h(t) + b2[c]; summed over a window's
T steps that is W2[c] . H + T b2[c], linear in the window's hidden spike counts H (128). The
prototype of class c is the mean H of its shots (per session, then over the class's sessions),
made a unit vector u_c; its score H . u_c is the cosine similarity to the prototype times |H|,
which is linear too, so prototype and readout mix into one new readout that is still the
network's LIF layer (classify, live, NIR export and the latency stay what they were):

    W_new[c] = mean_c W2 + (1 - m) (W2[c] - mean_c W2) + m a (u_c - mean_c u)
    b_new[c] = mean_c b2 + (1 - m) (b2[c] - mean_c b2)

The class mean of the base readout is kept (the output neurons' level, where their spike counts
are not saturated or silent); only the part that tells classes apart is mixed. `a` puts both
parts on one scale: the spread over classes of the base readout's current sums on the shots'
windows (at least MIN_SPREAD), over the prototype scores'. `m` (the mix) is chosen on the shots alone by leave one shot
out (each shot scored by the prototypes of the others) when every class with shots has at least
two; else (K = 1) it is DEFAULT_MIX. A class without shots keeps the base's part times (1 - m).
The mix is exact in currents; the LIF output makes spike counts a saturating function of them,
so the adapted network's own answers are what is scored (`study --shots`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etouch_tools.learn import metrics
from etouch_tools.snn import lif

MIX_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)  # 0: the base readout alone; 1: the prototypes alone
DEFAULT_MIX = 0.5  # K = 1 (no shot to spare for the choice): equal parts after the scale match
# the prototypes' spread over classes is at least this (current summed over a window, in thresholds:
# two output spikes' worth), so a base readout that tells nothing apart (spread 0) still gets one
MIN_SPREAD = 2.0 * lif.THRESHOLD


@dataclass(frozen=True)
class PrototypeFit:
    weight: np.ndarray  # (classes, 128) the new readout's weights, quantised
    bias: np.ndarray  # (classes,)
    mix: float  # m
    scale: float  # a
    mix_scores: dict[float, float] | None  # m -> leave-one-shot-out balanced accuracy (None: K = 1, DEFAULT_MIX)
    classes_with_shots: tuple[int, ...]


def class_directions(hidden: np.ndarray, session: np.ndarray, labels: np.ndarray, n_classes: int) -> np.ndarray:
    """(classes, 128) unit prototype directions: the mean hidden counts of each class's sessions
    (each session's windows averaged first, so a long session weighs as one shot); zeros for a
    class without sessions (or whose hidden layer never fired)."""
    sessions = np.unique(session)
    per_session = np.stack([hidden[session == s].mean(0) for s in sessions]) if len(sessions) else np.zeros((0, hidden.shape[1]))
    session_label = np.array([labels[session == s][0] for s in sessions], int)
    out = np.zeros((n_classes, hidden.shape[1]))
    for c in range(n_classes):
        mine = per_session[session_label == c]
        if len(mine):
            mu = mine.mean(0)
            norm = float(np.linalg.norm(mu))
            out[c] = mu / norm if norm > 0 else 0.0
    return out


def _centred(d: np.ndarray, have: np.ndarray) -> np.ndarray:
    """Directions minus their mean over the classes with shots; zero for the others."""
    out = np.zeros_like(d)
    if have.any():
        out[have] = d[have] - d[have].mean(0)
    return out


def _class_spread(sums: np.ndarray) -> float:
    """Std over classes of (windows, classes) current sums, around each window's class mean."""
    return float((sums - sums.mean(1, keepdims=True)).std()) if sums.size else 0.0


def mixed_readout(w2: np.ndarray, b2: np.ndarray, directions: np.ndarray, have: np.ndarray, *, mix: float,
                  scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The mixed readout (float64, not quantised) of the module's formula."""
    w_mean, b_mean = w2.mean(0), b2.mean()
    w = w_mean + (1 - mix) * (w2 - w_mean) + mix * scale * _centred(directions, have)
    b = b_mean + (1 - mix) * (b2 - b_mean)
    return w, b


def fit_prototype_readout(w2: np.ndarray, b2: np.ndarray, hidden: np.ndarray, session: np.ndarray, labels: np.ndarray, *,
                          steps: int, mix: float | None = None) -> PrototypeFit:
    """The readout mixed with the shots' prototypes. hidden: (windows, 128) hidden spike counts of
    the shots' windows; session, labels: (windows,) each window's shot and class; steps: T, steps
    a window. `mix` None: chosen by leave one shot out (DEFAULT_MIX when a class has one shot)."""
    w2, b2 = np.asarray(w2, np.float64), np.asarray(b2, np.float64)
    hidden = np.asarray(hidden, np.float64)
    n_classes = len(w2)
    directions = class_directions(hidden, session, labels, n_classes)
    have = np.linalg.norm(directions, axis=1) > 0
    base_sums = hidden @ w2.T + steps * b2
    proto = hidden @ _centred(directions, have).T
    spread = _class_spread(proto)
    scale = max(_class_spread(base_sums), MIN_SPREAD) / spread if spread > 0 else 0.0
    scores = None
    if mix is None:
        scores = _leave_one_shot_out(w2, b2, hidden, session, labels, steps=steps, scale=scale)
        mix = DEFAULT_MIX if scores is None else _best_mix(scores)
    w, b = mixed_readout(w2, b2, directions, have, mix=mix, scale=scale)
    return PrototypeFit(lif.quantise(w), lif.quantise(b), float(mix), float(scale), scores,
                        tuple(int(c) for c in np.flatnonzero(have)))


def _best_mix(scores: dict[float, float]) -> float:
    """The best-scoring mix; ties go to the one nearest DEFAULT_MIX (then the smaller)."""
    top = max(scores.values())
    return min((m for m, s in scores.items() if s >= top - 1e-12), key=lambda m: (abs(m - DEFAULT_MIX), m))


def _leave_one_shot_out(w2: np.ndarray, b2: np.ndarray, hidden: np.ndarray, session: np.ndarray, labels: np.ndarray, *,
                        steps: int, scale: float) -> dict[float, float] | None:
    """m -> balanced accuracy of the shots, each predicted (argmax of its windows' mean mixed current
    sums) with its own class's prototype made of the other shots; None when a class has one shot.
    Every other class leaves one shot out too (the one of the same rank in its class): with cosine
    prototypes an average of more shots lies nearer any touch, so prototypes of K against one of
    K - 1 would bias the choice against the prototypes."""
    sessions = np.unique(session)
    session_label = np.array([labels[session == s][0] for s in sessions], int)
    counts = np.bincount(session_label, minlength=len(w2))
    if (counts[counts > 0] < 2).any():
        return None
    n_classes = len(w2)
    truth: list[int] = []
    predicted: dict[float, list[int]] = {m: [] for m in MIX_GRID}
    members = {c: sessions[session_label == c] for c in np.flatnonzero(counts)}
    for s, c in zip(sessions, session_label, strict=True):
        rank = int(np.flatnonzero(members[c] == s)[0])
        out = [own[rank % len(own)] for own in members.values()]  # s itself, and one of each other class
        rest = ~np.isin(session, out)
        d = class_directions(hidden[rest], session[rest], labels[rest], n_classes)
        have = np.linalg.norm(d, axis=1) > 0
        h = hidden[session == s]
        truth.append(int(c))
        for m in MIX_GRID:
            w, b = mixed_readout(w2, b2, d, have, mix=m, scale=scale)
            predicted[m].append(int((h @ w.T + steps * b).mean(0).argmax()))
    return {m: metrics.balanced_accuracy(np.array(truth), np.array(p)) for m, p in predicted.items()}
