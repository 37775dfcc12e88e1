#!/usr/bin/env python
"""How well models follow continuous sessions: agreement with the truth on scripted sessions.

The dataset's 5-s sessions all start from a skin at rest; a long session does not: a segment
follows another, and what the last touch left (warm pads, above all) is still there. Each
session here plays every class twice, in a seeded random order, for --segment-s each; every
decision whose window lies inside one segment is scored against that segment's truth.

    python scripts/continuous_agreement.py                         # the shipped model
    python scripts/continuous_agreement.py MODEL_DIR [MODEL_DIR ...]

Prints one row per model: agreement overall, per class, and in the stress and neutral segments
that follow a warm class (comfort or affection). Every random choice takes --seed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from etouch_tools import wellknown as wk  # noqa: E402
from etouch_tools.session.reader import SessionReader  # noqa: E402

WARM = ("comfort", "affection")
COOL = ("stress", "neutral")


def scripts(n_sessions: int, segment_s: float, seed: int) -> list[list[tuple[str, float]]]:
    rng = np.random.default_rng(seed)
    return [[(wk.EMOTIONS[c], segment_s) for c in [*rng.permutation(4), *rng.permutation(4)]] for _ in range(n_sessions)]


def score(path: Path, window_s: float) -> dict[str, list[int]]:
    """(agreeing, decisions) overall, per class, and for cool segments after a warm one."""
    tally = {key: [0, 0] for key in ("all", "after warm", *wk.EMOTIONS)}
    with SessionReader(path) as reader:
        decisions = [(t, msg.class_name) for t, msg in reader.decoded(wk.TOPIC_CLASS)]
        labels = reader.labels()
    for k, label in enumerate(labels):
        after_warm = k > 0 and labels[k - 1].class_name in WARM and label.class_name in COOL
        for t, name in decisions:
            if label.start_time_ns + window_s * 1e9 <= t <= label.end_time_ns:
                for key in ("all", label.class_name, *(["after warm"] if after_warm else [])):
                    tally[key][0] += name == label.class_name
                    tally[key][1] += 1
    return tally


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("models", nargs="*", type=Path, help="model directories (default: the shipped model)")
    parser.add_argument("--sessions", type=int, default=12, help="scripted sessions")
    parser.add_argument("--segment-s", type=float, default=10.0, help="seconds per segment")
    parser.add_argument("--seed", type=int, default=77, help="seed of the scripts and sessions")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from etouch_tools.classify.core import ClassifyOptions, classify_file
    from etouch_tools.snn import default_model_dir, load_model
    from etouch_tools.synth.dataset import write_scripted_session

    models = [load_model(m) for m in (args.models or [default_model_dir()])]
    with tempfile.TemporaryDirectory(prefix="continuous-") as tmp:
        sessions = []
        for k, script in enumerate(scripts(args.sessions, args.segment_s, args.seed)):
            path = Path(tmp) / f"s{k}.mcap"
            write_scripted_session(path, script, seed=int(np.random.SeedSequence([args.seed, k]).generate_state(1)[0]))
            sessions.append(path)
        print(f"{args.sessions} scripted sessions, every class twice in a random order, {args.segment_s:g} s per segment "
              f"(seed {args.seed}); agreement with the truth over the decisions whose window lies inside a segment\n")
        print("| model | all | " + " | ".join(wk.EMOTIONS) + " | stress/neutral after comfort/affection |")
        print("|---|---|" + "---|" * len(wk.EMOTIONS) + "---|")
        for model in models:
            total = {key: [0, 0] for key in ("all", "after warm", *wk.EMOTIONS)}
            for path in sessions:
                out = path.with_suffix(".etouch.mcap")
                classify_file(path, out, model, ClassifyOptions())
                for key, (agree, n) in score(out, model.window_s).items():
                    total[key][0] += agree
                    total[key][1] += n
                out.unlink()
            cells = [f"{a / n:.3f} ({n})" if n else "-" for a, n in (total[k] for k in ("all", *wk.EMOTIONS, "after warm"))]
            print(f"| `{model.model_id}` | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
