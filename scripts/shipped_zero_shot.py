#!/usr/bin/env python
"""Zero-shot of a model (default: the shipped one) on the real development sets, per class,
with its own decision and with the others given (issue 23 item 5).

Every capture of each imported set goes once through `classify` (the user's path) with the
model's decision set to the identity, and its per-window probabilities are kept; a decision is
then applied to them (`Decision.from_probabilities`: the same rule as `SNNModel.infer`, exact
because softmax ignores a per-row constant) and the capture's prediction is the class of the mean
window probabilities, as in scripts/real_touch_report.py.

- mdethmers (the four emotions through its label map): balanced accuracy, recall per class, the
  share of predictions per class, and the share of unsure windows.
- ShearSense March / August: gesture classes the model does not have, so zero-shot accuracy is
  undefined; the share of captures the model gives each emotion (does it default to one class?)
  and of unsure windows is reported.

    python scripts/shipped_zero_shot.py --imported mdethmers=DIR ... [--decision NAME=MODEL_DIR ...] --json OUT
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from etouch_tools import wellknown as wk  # noqa: E402
from etouch_tools.dataset_dir import MANIFEST_NAME, read_manifest  # noqa: E402
from etouch_tools.session.reader import SessionReader  # noqa: E402
from etouch_tools.snn.decision import Decision  # noqa: E402
from etouch_tools.study import score_predictions  # noqa: E402


def window_probabilities(model, imported: Path, work: Path, *, seed: int) -> list[dict]:
    """Each capture through classify with the identity decision: its rows and window probabilities."""
    from etouch_tools.classify.core import ClassifyOptions, classify_file

    raw = model.with_decision(Decision())
    _, rows = read_manifest(imported / MANIFEST_NAME)
    work.mkdir(parents=True, exist_ok=True)
    out = []
    for row in rows:
        src = imported / row["file"]
        dst = work / (src.stem + ".etouch.mcap")
        classify_file(src, dst, raw, ClassifyOptions(seed=seed, overwrite=True))
        with SessionReader(dst) as reader:
            probs = [np.asarray(m.probabilities, np.float64) for _, m in reader.decoded(wk.TOPIC_CLASS)]
        dst.unlink()
        out.append({"label": row["label"], "subject": row["subject"], "gesture": row.get("gesture", row.get("source_label", "")),
                    "probs": np.array(probs)})
    return out


def cached(model, imported: Path, work: Path, *, seed: int) -> list[dict]:
    """window_probabilities, kept in WORK/NAME.json for the model's weights and seed (re-scoring is then instant)."""
    path = work.with_suffix(".json")
    key = {"weights_sha256": model.weights_sha256, "seed": seed, "imported": str(imported.resolve())}
    if path.is_file():
        saved = json.loads(path.read_text())
        if saved["key"] == key:
            return [dict(c, probs=np.array(c["probs"])) for c in saved["captures"]]
    captures = window_probabilities(model, imported, work, seed=seed)
    path.write_text(json.dumps({"key": key, "captures": [dict(c, probs=c["probs"].tolist()) for c in captures]}))
    return captures


def scored(captures: list[dict], decision: Decision, class_names: list[str], *, seed: int) -> dict:
    pred, unsure, windows = [], 0, 0
    for c in captures:
        p = decision.from_probabilities(c["probs"])
        unsure += int(decision.unsure(p).sum())
        windows += len(p)
        pred.append(int(np.argmax(p.mean(axis=0))))
    pred = np.array(pred)
    out = {"captures": len(pred), "unsure_window_share": unsure / max(windows, 1),
           "predicted_share": {n: float((pred == k).mean()) for k, n in enumerate(class_names)}}
    labels = [c["label"] for c in captures]
    if set(labels) <= set(class_names):  # the model's classes: zero-shot is defined
        y = np.array([class_names.index(label) for label in labels])
        s = score_predictions(y, pred, bootstrap_seed=seed, names=tuple(class_names))
        out.update(balanced_accuracy=s["balanced_accuracy"], ci=s["ci"], accuracy=s["accuracy"], recall=s["recall"],
                   confusion=s["confusion"])
    else:
        out["per_gesture_top"] = {}
        for g in sorted(set(labels)):
            got = pred[np.array(labels) == g]
            k = int(np.bincount(got, minlength=len(class_names)).argmax())
            out["per_gesture_top"][g] = [class_names[k], float((got == k).mean())]
    return out


def main(argv: list[str] | None = None) -> int:
    from etouch_tools.snn import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="model directory (default: the shipped model)")
    ap.add_argument("--imported", action="append", required=True, help="NAME=DIR of an `etouch-tools import` output")
    ap.add_argument("--decision", action="append", default=[], help="NAME=MODEL_DIR whose card's decision is also scored")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=Path("results/zero-shot-work"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    model = load_model(args.model)
    decisions = {"identity": Decision(), "own": model.decision}
    for item in args.decision:
        name, _, path = item.partition("=")
        decisions[name] = load_model(Path(path)).decision
    results = {"model_id": model.model_id, "seed": args.seed,
               "decisions": {k: d.to_json() for k, d in decisions.items()}, "sets": {}}
    for item in args.imported:
        name, _, path = item.partition("=")
        captures = cached(model, Path(path), args.work / name, seed=args.seed)
        results["sets"][name] = {k: scored(captures, d, list(model.class_names), seed=args.seed) for k, d in decisions.items()}
        print(name, json.dumps(results["sets"][name], indent=1), file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
