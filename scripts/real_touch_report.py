#!/usr/bin/env python
"""Regenerate the page docs/real-touch.md (its generated region, between the `realtouch` markers).

Every number on that page comes from this script, measured on the development set
(../shared/data/real-dev/mdethmers, not part of the repository):

1. the dataset is imported with `etouch_tools.ingest` (the `import` command's library);
2. the shipped model classifies every capture zero-shot (the classify path: the model's
   preprocessor, windows, rate-coded SNN inference, the capture's windows averaged);
3. the study harness (`etouch_tools.study`, the `study` command) trains the recipes and the
   references with whole recording dates held out, on the same folds;
4. beside each: chance (balanced accuracy 0.25) and the package's summary-feature baseline
   (zero-shot: fitted on synthetic sessions; grouped: fitted on the other dates).

    python scripts/real_touch_report.py                 # measure, rewrite the page's region
    python scripts/real_touch_report.py --print-only    # measure, print the region
    python scripts/real_touch_report.py --from-json R.json   # re-render a saved run

Metrics, baseline and intervals are the package's (`etouch_tools.learn.metrics`,
`etouch_tools.study`); rendering is in real_touch_page.py. CPU, one torch thread; every random
choice takes --seed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from etouch_tools.ingest import ImportOptions, import_dataset  # noqa: E402
from etouch_tools.learn import metrics  # noqa: E402
from etouch_tools.study import run_study  # noqa: E402
from real_touch_zero_shot import (  # noqa: E402
    capture_duration_s, classify_predictions, first_frame_load_share, gap_analysis, generator_check, load_sessions,
    scored, synthetic_reference, windowed_baseline_predictions,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "real-dev" / "mdethmers"
DEFAULT_PAGE = REPO / "docs" / "real-touch.md"
SECTION = "realtouch"
RECIPES = ("default", "paper", "shipped", "5s-window", "rate")
PER_RECORDING_RECIPES = ("default", "shipped")  # also studied on the import without a full scale


# -- the page ------------------------------------------------------------------------------------

def measure(args: argparse.Namespace, work: Path) -> dict:
    import shutil

    from etouch_tools.snn import default_model_dir, load_model
    from etouch_tools.snn.features import CANONICAL_FULL_SCALE_KPA

    started = time.monotonic()
    # A private copy: the shipped model may be replaced while this runs.
    shipped = work / "shipped-model"
    shutil.rmtree(shipped, ignore_errors=True)
    shutil.copytree(args.model or default_model_dir(), shipped)
    model = load_model(shipped)
    # Two imports: as `import` writes it by default (raw counts, no full scale: the model
    # normalises per recording) and with the counts' full scale (255) given.
    variants = {}
    for key, full_scale in (("per-recording", None), ("full-scale", args.full_scale)):
        report = import_dataset(args.data, work / f"imported-{key}", options=ImportOptions(pressure_full_scale=full_scale),
                                overwrite=True)
        if report.problems:
            raise SystemExit("import problems: " + "; ".join(report.problems))
        variants[key] = (report, load_sessions(work / f"imported-{key}"))
    report, sessions = variants["full-scale"]
    y = np.array([s.y for s in sessions])
    values = np.concatenate([s.block.pressure_kpa.ravel() for s in sessions])
    facts = {
        "grid": " / ".join(g.replace("x", " x ") for g in report.grids),
        "rate_hz": float(np.median([s.layout.sample_rate_hz for s in sessions])),
        "min_value": float(values.min()), "max_value": float(values.max()),
        "temperature_channels": max(s.layout.temperature_count for s in sessions),
        "electrostatic_channels": max(s.layout.electrostatic_count for s in sessions),
        "window_s": model.window_s, "cpus": os.cpu_count(),
    }
    map_path = args.data / "label_map.json"
    results: dict = {"facts": facts, "import": report.as_dict(), "seed": args.seed, "full_scale": args.full_scale,
                     "model": {"model_id": model.model_id, "weights_sha256": model.weights_sha256},
                     "captures": [{"subject": s.subject, "gesture": s.gesture, "label": s.label} for s in sessions],
                     "label_map": json.loads(map_path.read_text()) if map_path.is_file() else {},
                     "gap_per_class": args.gap_per_class, "synthetic_per_class": args.synthetic_per_class}

    # 1. zero-shot: the shipped model, and the summary-feature baseline fitted on synthetic
    #    sessions; both see the model's input (resampled, normalised).
    syn_x, syn_y = synthetic_reference(model, per_class=args.synthetic_per_class, seed=args.seed)
    synthetic_baseline = metrics.LogisticBaseline().fit(syn_x, syn_y)
    results["zero_shot"] = []
    for key, how in (("per-recording", "pressure normalised per recording"),
                     ("full-scale", f"full scale {args.full_scale:g} counts = {CANONICAL_FULL_SCALE_KPA:g} kPa")):
        vs = variants[key][1]
        zs = classify_predictions(model, vs, work / "classified", seed=args.seed)
        results["zero_shot"].append(scored(f"shipped model ({how})", y, zs, seed=args.seed, variant=key))
        results["zero_shot"].append(scored(f"summary-feature baseline fitted on synthetic sessions ({how})", y,
                                           windowed_baseline_predictions(model, synthetic_baseline, vs),
                                           seed=args.seed, variant=key))

    # 1b. where the synthetic -> real gap opens, on fresh synthetic sessions.
    median_s = float(np.median([capture_duration_s(s) for s in sessions]))
    facts["median_capture_s"] = median_s
    facts["shorter_than_window"] = float(np.mean([capture_duration_s(s) < model.window_s for s in sessions]))
    first_share = float(np.median([first_frame_load_share(s.block) for s in sessions]))
    facts["first_frame_load_share"] = first_share
    grid = (sessions[0].layout.rows, sessions[0].layout.cols)
    if args.gap_per_class:
        results["gap"] = gap_analysis(model, per_class=args.gap_per_class, seed=args.seed, grid=grid,
                                      rate_hz=facts["rate_hz"], cut_s=median_s, first_share=first_share)
        results["generator_check"] = generator_check(model, variants["per-recording"][1], per_class=args.synthetic_per_class,
                                                     seed=args.seed, grid=grid, rate_hz=facts["rate_hz"], cut_s=median_s)

    # 2. dates held out: the study harness on each import (the pressure scale changes what the
    #    networks and the references see), recipes and references on the same folds.
    seeds = [args.seed + k for k in range(args.train_seeds)]
    per_recording = [r for r in args.recipes if r in PER_RECORDING_RECIPES]
    for key, variant, recipes in (("study", "full-scale", list(args.recipes)),
                                  ("study_per_recording", "per-recording", per_recording)):
        results[key] = run_study(work / f"imported-{variant}", column="subject", recipes=recipes, seeds=seeds,
                                 epochs=args.epochs or None, bootstrap_seed=args.seed,
                                 progress=lambda line: print(line, file=sys.stderr))
        if results[key]["files"] != [s.file for s in sessions]:
            raise SystemExit("the study read the captures in another order than the import wrote them")
    results["epochs"] = args.epochs
    results["elapsed_s"] = time.monotonic() - started
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the development dataset (import format)")
    parser.add_argument("--work", type=Path, default=None, help="working directory (default: a temporary one)")
    parser.add_argument("--page", type=Path, default=DEFAULT_PAGE, help="docs page whose generated region is rewritten")
    parser.add_argument("--print-only", action="store_true", help="print the region instead of rewriting the page")
    parser.add_argument("--json", type=Path, default=None, help="also write every measurement as JSON here")
    parser.add_argument("--from-json", type=Path, default=None, help="render a saved --json run instead of measuring")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument("--model", type=Path, default=None, help="model directory for zero-shot (default: the shipped model)")
    parser.add_argument("--full-scale", type=float, default=255.0,
                        help="pressure full scale of the raw 0-255 counts (0: normalise per recording)")
    parser.add_argument("--recipes", type=lambda s: s.split(","), default=list(RECIPES), help="study recipes, comma-separated")
    parser.add_argument("--train-seeds", type=int, default=3, help="training seeds (--seed, --seed+1, ...) per recipe")
    parser.add_argument("--epochs", type=int, default=0, help="cap the recipes' epochs (0: the recipe's, early stopping)")
    parser.add_argument("--gap-per-class", type=int, default=50, help="synthetic sessions per class per step of the gap "
                        "analysis (0: skip it and the generator check)")
    parser.add_argument("--synthetic-per-class", type=int, default=100, help="synthetic sessions per class for the zero-shot baseline")
    args = parser.parse_args(argv)
    from real_touch_page import render, replace_section

    if args.from_json:
        results = json.loads(args.from_json.read_text())
    else:
        if not args.data.is_dir():
            print(f"skipped: the development data are not at {args.data}", file=sys.stderr)
            return 2
        import torch

        torch.set_num_threads(1)
        with tempfile.TemporaryDirectory(prefix="realtouch-") as tmp:
            results = measure(args, args.work or Path(tmp))
        if args.json:
            args.json.write_text(json.dumps(results, indent=1) + "\n")
    section = render(results)
    if args.print_only:
        print(section)
    else:
        replace_section(args.page, SECTION, section)
        print(f"rewrote the {SECTION!r} region of {args.page}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
