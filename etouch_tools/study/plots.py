"""Figures of the study harness and of `train --plot` (matplotlib, in the `study` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from etouch_tools.study.references import require


KIND_COLOURS = {"reference": "tab:blue", "recipe": "tab:orange", "nested": "tab:green"}  # nested: chosen on training groups


def _pyplot() -> Any:
    matplotlib = require("matplotlib", "--plot")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def confusion_axes(ax: Any, confusion: list[list[int]], names: list[str], title: str) -> None:
    """Row-normalised confusion matrix with the counts written in."""
    m = np.array(confusion, float)
    share = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
    ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=30)
    ax.set_yticks(range(len(names)), names)
    for i in range(len(names)):
        for j in range(len(names)):
            ax.text(j, i, f"{int(m[i, j])}", ha="center", va="center", color="white" if share[i, j] > 0.5 else "black")
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=9)


def _save(fig: Any, plt: Any, path: Path) -> None:
    from etouch_tools.session.atomic import atomic_path

    path = Path(path)
    fig.tight_layout()
    try:
        with atomic_path(path, overwrite=True) as tmp:  # a figure of a run is replaced, as before
            fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")  # the temp's name says no format
    finally:
        plt.close(fig)


def confusion_figure(confusion: list[list[int]], names: list[str], path: Path, *, title: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 4.2), dpi=120)
    confusion_axes(ax, confusion, names, title)
    _save(fig, plt, path)


def training_figure(history: list[dict[str, Any]], scores: dict[str, Any] | None, path: Path, *, title: str) -> None:
    """Loss and accuracies per epoch beside the confusion matrix of the chosen model."""
    plt = _pyplot()
    fig, (ax, cx) = plt.subplots(1, 2, figsize=(10, 4.2), dpi=110)
    epochs = [r["epoch"] for r in history]
    ax.plot(epochs, [r["train_acc"] for r in history], label="train accuracy")
    ax.plot(epochs, [r["val_acc"] for r in history], label="validation accuracy")
    ax.set_xlabel("epoch")
    ax.set_ylim(0, 1)
    loss_ax = ax.twinx()
    loss_ax.plot(epochs, [r["loss"] for r in history], color="grey", linestyle="--", label="training loss")
    loss_ax.set_ylabel("loss")
    best = max(history, key=lambda r: (r["val_acc"], -r["val_loss"]), default=None)
    if best:
        ax.axvline(best["epoch"], color="black", linewidth=0.8)
    lines = [ln for ln in ax.get_lines() + loss_ax.get_lines() if not ln.get_label().startswith("_")]
    ax.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=9)
    if scores:
        confusion_axes(cx, scores["confusion"], scores["class_names"],
                       f"{scores.get('part', 'test')}: balanced accuracy {scores['balanced_accuracy']:.2f}")
    else:
        cx.axis("off")
    _save(fig, plt, path)


def study_figure(result: dict[str, Any], path: Path) -> None:
    """Pooled balanced accuracy per method (median over seeds, its bootstrap interval) and each
    held-out group's score as points."""
    plt = _pyplot()
    methods = result["methods"]
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(methods)), 4.2), dpi=110)
    for k, m in enumerate(methods):
        run = m["runs"][m["median_run"]]
        lo, hi = run["pooled"]["ci"]
        ba = run["pooled"]["balanced_accuracy"]
        ax.bar(k, ba, color=KIND_COLOURS.get(m["kind"], "tab:blue"), alpha=0.8)
        ax.errorbar(k, ba, yerr=[[ba - lo], [hi - ba]], color="black", capsize=4)
        for f in run["folds"]:
            ax.plot(k + 0.25, f["balanced_accuracy"], "k.", alpha=0.6)
    ax.axhline(result.get("chance", 0.25), color="grey", linestyle=":", label="chance")
    ax.set_xticks(range(len(methods)), [m["name"] for m in methods], rotation=20)
    ax.set_ylim(0, 1)
    ax.set_ylabel("balanced accuracy (pooled; dots: held-out groups)")
    ax.set_title(f"leave one {result['group_column']} out, {result['sessions']} sessions, seeds {result['seeds']}", fontsize=9)
    _save(fig, plt, path)
