"""Make docs/screenshot.png: the Rerun viewer on a classified demo session, rendered headless.

    python scripts/make_screenshot.py [--out docs/screenshot.png] [--model MODEL_DIR] [--time-s 12]

Runs the demo chain (synthetic session -> classify with the shipped model -> .rrd), opens the .rrd
in a headless Rerun viewer (needs Vulkan; without a GPU: Debian's mesa-vulkan-drivers) and saves
the whole window. Refuses to write an image whose views did not paint (checked per view).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from etouch_tools.app.demo import DemoConfig, run_demo
from etouch_tools.view.screenshot import HeadlessViewer, painted



def firmest_touch_s(session: Path) -> float:
    """Seconds since the start of the frame with the largest total load in the middle half of the
    last labelled segment."""
    import numpy as np

    from etouch_tools.session.reader import SessionReader

    with SessionReader(session) as reader:
        block, last = reader.read_frames(), max(reader.labels(), key=lambda lb: lb.start_time_ns)
    quarter = (last.end_time_ns - last.start_time_ns) // 4
    inside = (block.log_time_ns >= last.start_time_ns + quarter) & (block.log_time_ns < last.end_time_ns - quarter)
    load = np.where(inside, block.pressure_kpa.sum(axis=(1, 2)), -np.inf)
    return float(block.log_time_ns[int(np.argmax(load))] - block.log_time_ns[0]) / 1e9


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/screenshot.png"), help="PNG to write")
    parser.add_argument("--model", type=Path, default=None, help="model directory (default: the shipped model)")
    parser.add_argument("--script", default=DemoConfig.script, help="touch script class:seconds,...")
    parser.add_argument("--seed", type=int, default=DemoConfig.seed, help="seed of the synthetic session")
    parser.add_argument("--time-s", type=float, default=None,
                        help="time cursor, seconds since the session start (default: the firmest touch mid last segment)")
    parser.add_argument("--window-size", default="1920x1080", help="viewer size in logical points")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="etouch-shot-") as tmp:
        result = run_demo(tmp, script=args.script, seed=args.seed, model_dir=args.model, progress=print)
        print(result.summary)
        time_s = args.time_s if args.time_s is not None else firmest_touch_s(result.session)
        print(f"time cursor at {time_s:.2f} s")
        with HeadlessViewer(window_size=args.window_size) as viewer:
            viewer.client.open(str(result.rrd.resolve()))
            viewer.wait_for_recording(result.view.recording_id)
            whole, views = viewer.shots(time_s=time_s)
    blank = [v.name for v in views if not painted(v)]
    if blank:
        print(f"error: views did not paint: {', '.join(blank)}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(whole)
    print(f"wrote {args.out} ({len(whole) / 1e3:.0f} kB, {len(views)} views)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
