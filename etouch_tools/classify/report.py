"""Per-file numbers: share of decision time per class, agreement with the truth labels."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from etouch_tools.classes import label_key
from etouch_tools.notes import FILE, Note
from etouch_tools.session.model import TouchLabel


@dataclass
class FileReport:
    input: str
    output: str | None
    ok: bool = True
    error: str | None = None
    exit_code: int = 0
    truncated: bool = False
    skipped: bool = False  # --skip-existing: the output was already up to date, nothing done
    one_pass: bool = False  # frames classified as the copy read them (else a second read)
    frames: int = 0
    windows: int = 0
    duration_s: float = 0.0
    class_share: dict[str, float] = field(default_factory=dict)
    dominant_class: str | None = None
    truth_agreement: float | None = None
    truth_time_s: float = 0.0  # decision time the agreement was measured over
    # truth labels that are no class of the model (so not in the agreement): label -> labelled seconds
    truth_left_out: dict[str, float] = field(default_factory=dict)
    truth_left_out_share: float = 0.0  # their share of the file's labelled time
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0  # wall time spent on the file

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def class_share(decision_ns: np.ndarray, class_ids: np.ndarray, hop_ns: int, class_names: Sequence[str]) -> dict[str, float]:
    """class -> fraction of decision time; each decision holds for one hop."""
    if len(class_ids) == 0:
        return {name: 0.0 for name in class_names}
    counts = np.bincount(np.asarray(class_ids, np.int64), minlength=len(class_names))
    return {name: float(c) / len(class_ids) for name, c in zip(class_names, counts)}


def truth_agreement(
    decision_ns: np.ndarray,
    class_ids: np.ndarray,
    *,
    hop_ns: int,
    window_ns: int,
    labels: Sequence[TouchLabel],
    class_names: Sequence[str],
) -> tuple[float | None, float]:
    """(fraction of decision time whose estimate equals the truth, seconds measured).

    Decision k holds over [t_k, t_k + hop). Time without a truth label does not count, and
    neither does one window after each truth change (the windows there straddle two classes).
    Exact interval arithmetic over the breakpoints of all three sets of intervals.
    """
    labels = sorted(labels, key=lambda lab: lab.start_time_ns)
    if not labels or len(decision_ns) == 0:
        return None, 0.0
    t = np.asarray(decision_ns, np.int64)
    lab_start = np.array([lab.start_time_ns for lab in labels], np.int64)
    lab_end = np.array([lab.end_time_ns for lab in labels], np.int64)
    lab_class = np.array([class_index(lab.class_name, class_names) for lab in labels])
    changes = [
        int(lab_start[i]) for i in range(len(labels))
        if i == 0 or lab_class[i] != lab_class[i - 1] or lab_start[i] != lab_end[i - 1]
    ]
    cuts = np.unique(np.concatenate([t, t + hop_ns, lab_start, lab_end, changes, np.array(changes, np.int64) + window_ns]))
    lo, hi = cuts[:-1], cuts[1:]
    mid = lo + (hi - lo) // 2
    # decision holding at mid
    k = np.searchsorted(t, mid, side="right") - 1
    decided = (k >= 0) & (mid < t[np.clip(k, 0, None)] + hop_ns)
    # truth at mid (labels may not overlap; the latest start wins)
    j = np.searchsorted(lab_start, mid, side="right") - 1
    labelled = (j >= 0) & (mid < lab_end[np.clip(j, 0, None)]) & (lab_class[np.clip(j, 0, None)] >= 0)
    ch = np.asarray(changes, np.int64)
    c = np.searchsorted(ch, mid, side="right") - 1
    settling = (c >= 0) & (mid < ch[np.clip(c, 0, None)] + window_ns)
    use = decided & labelled & ~settling
    length = (hi - lo).astype(np.float64)
    total = float(length[use].sum())
    if total <= 0:
        return None, 0.0
    est = np.asarray(class_ids)[np.clip(k, 0, None)]
    agree = use & (est == lab_class[np.clip(j, 0, None)])
    return float(length[agree].sum()) / total, total / 1e9


def class_index(label: str, class_names: Sequence[str]) -> int:
    """The model class a truth label names (case and spaces ignored, as `label`/`dataset` compare
    them), or -1."""
    keys = [label_key(name) for name in class_names]
    key = label_key(label)
    return keys.index(key) if key in keys else -1


def truth_left_out(labels: Sequence[TouchLabel], class_names: Sequence[str]) -> tuple[dict[str, float], float]:
    """(truth label -> labelled seconds, share of all labelled time) of the labels that are no
    class of the model: the agreement cannot count them, so a user must see what it left out."""
    total = sum(max(0, lab.end_time_ns - lab.start_time_ns) for lab in labels)
    out: dict[str, float] = {}
    for lab in labels:
        if class_index(lab.class_name, class_names) < 0:
            out[lab.class_name] = out.get(lab.class_name, 0.0) + max(0, lab.end_time_ns - lab.start_time_ns) / 1e9
    share = sum(out.values()) * 1e9 / total if total else 0.0
    return out, share


def left_out_note(left_out: dict[str, float], share: float) -> Note:
    shown = ", ".join(f"{name!r} ({seconds:.1f} s)" for name, seconds in sorted(left_out.items(), key=lambda kv: -kv[1])[:8])
    more = f" and {len(left_out) - 8} more" if len(left_out) > 8 else ""
    return Note(f"truth: agreement measured without the labels {shown}{more}, {100 * share:.1f} % of the labelled time "
                "(they are no class of the model)", kind=FILE)
