"""Scripted sessions: "class:seconds,..." in order, one labelled segment each."""

from __future__ import annotations

import math

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.synth.simulator import SkinSimulator
from etouch_tools.synth.subject import Subject

Script = list[tuple[str, float]]


def parse_script(text: str) -> Script:
    """'neutral:5,stress:5' -> [('neutral', 5.0), ('stress', 5.0)]; InvalidDataError on bad text."""
    segments: Script = []
    for part in text.split(","):
        part = part.strip()
        name, sep, seconds = part.partition(":")
        name = name.strip().lower()
        if not sep or name not in wk.EMOTIONS:
            raise InvalidDataError(
                f"bad script segment {part!r}: expected CLASS:SECONDS with CLASS one of {', '.join(wk.EMOTIONS)}"
            )
        try:
            duration_s = float(seconds)
        except ValueError:
            raise InvalidDataError(f"bad script segment {part!r}: {seconds.strip()!r} is not a number of seconds") from None
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise InvalidDataError(f"bad script segment {part!r}: the duration must be a positive number of seconds")
        segments.append((name, duration_s))
    return segments


def synthesize_session(
    script: str | Script,
    *,
    seed: int,
    layout: SkinLayout | None = None,
    subject: Subject | None = None,
    start_time_ns: int = 0,
) -> tuple[FrameBlock, list[TouchLabel]]:
    """All frames of a scripted session and one truth label per segment."""
    segments = parse_script(script) if isinstance(script, str) else list(script)
    if not segments:
        raise InvalidDataError("the script has no segments")
    sim = SkinSimulator(seed=seed, subject=subject, layout=layout, start_time_ns=start_time_ns)
    blocks, labels = [], []
    for name, duration_s in segments:
        block, label = sim.generate(name, duration_s=duration_s)
        blocks.append(block)
        labels.append(label)
    return FrameBlock.concat(blocks), labels
