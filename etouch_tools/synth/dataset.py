"""Writing synthetic sessions and whole datasets (one 5-s file per interaction + manifest)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.classes import check_class_names, label_map_of
from etouch_tools.config import option
from etouch_tools.dataset_dir import MANIFEST_NAME, SESSIONS_DIR, output_folder_overwrite, write_manifest
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.atomic import atomic_directory, atomic_path, check_new_output, write_text
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.session.writer import SessionWriter, session_metadata
from etouch_tools.synth.script import synthesize_session
from etouch_tools.synth.simulator import GENERATOR_NAME, GENERATOR_VERSION
from etouch_tools.synth.subject import Subject

SPLITS = (("train", 0.70), ("val", 0.15), ("test", 0.15))
MANIFEST_COLUMNS = ("file", "label", "subject", "seed", "split", "gesture")


@dataclass(frozen=True)
class DatasetConfig:
    """A synthetic dataset's size and seed: `write_dataset`'s defaults (and `synth dataset`'s options)."""

    per_class: int = option(300, "Interactions (session files) per class.")
    seed: int = option(0, "Dataset seed: the subjects, gestures and split follow from it.")
    subjects: int = option(24, "Number of simulated people in the dataset.")
    duration_s: float = option(5.0, "Length of each interaction, seconds.")
    jobs: int = option(1, "Worker processes (capped at the CPU count).")


@dataclass(frozen=True)
class SessionConfig:
    """One scripted session's seed (`synth session`)."""

    seed: int = option(0, "Seed: the subject and every gesture follow from it.")


@dataclass(frozen=True)
class ExamplesConfig:
    """The example sessions' seed (`write_examples`, `synth examples`)."""

    seed: int = option(7, "Seed of the examples.")


def write_session(
    path: Path | str,
    block: FrameBlock,
    labels: list[TouchLabel],
    *,
    layout: SkinLayout,
    seed: int,
    subject: Subject,
    session_id: str,
    script: str = "",
    class_names: tuple[str, ...] = wk.EMOTIONS,
    overwrite: bool = False,
) -> None:
    """One session file: layout first, metadata, truth labels, frames (atomically; an existing
    file only with `overwrite`)."""
    start_ns = int(block.log_time_ns[0]) if len(block) else 0
    with atomic_path(path, overwrite=overwrite) as tmp, SessionWriter(tmp) as w:
        w.write_layout(layout, log_time_ns=start_ns)
        w.write_metadata(
            wk.METADATA_SESSION,
            session_metadata(
                session_id=session_id,
                source="synthetic",
                layout=layout,
                generator=f"{GENERATOR_NAME} {GENERATOR_VERSION}",
                seed=seed,
                subject=subject.subject_id,
                subject_params=subject.as_dict(),
                script=script,
            ),
        )
        w.write_metadata(wk.METADATA_LABEL_MAP, label_map_of(class_names))
        for label in labels:
            w.write_label(label)
        w.write_frames(block)


def script_text(script: list[tuple[str, float]]) -> str:
    return ",".join(f"{name}:{duration_s:g}" for name, duration_s in script)


def write_scripted_session(
    path: Path | str, script: list[tuple[str, float]], *, seed: int = SessionConfig.seed, layout: SkinLayout | None = None,
    subject: Subject | None = None, start_time_ns: int = 0, classes: Classes | None = None, overwrite: bool = False,
) -> tuple[FrameBlock, list[TouchLabel]]:
    """Synthesize a scripted session and write it; returns what was written.

    `classes`: your class name -> the emotion whose touch the simulator plays for it; the script
    then names your classes, and so do the truth labels and the label map."""
    layout = layout or SkinLayout.canonical()
    subject = subject or Subject.from_seed(seed)
    played = [((classes or {}).get(name, name), seconds) for name, seconds in script]
    block, labels = synthesize_session(played, seed=seed, layout=layout, subject=subject, start_time_ns=start_time_ns)
    names = tuple(classes) if classes else wk.EMOTIONS
    if classes:
        labels = [replace(lab, class_name=name, class_id=names.index(name)) for lab, (name, _) in zip(labels, script)]
    write_session(path, block, labels, layout=layout, seed=seed, subject=subject,
                  session_id=Path(path).stem, script=script_text(script), class_names=names, overwrite=overwrite)
    return block, labels


Classes = dict[str, str]  # your class name -> the emotion the simulator plays for it


def parse_classes(text: str) -> Classes:
    """'tap=neutral,stroke=comfort' -> {'tap': 'neutral', 'stroke': 'comfort'} (2-16 classes)."""
    out: Classes = {}
    for part in text.split(","):
        name, sep, emotion = (x.strip() for x in part.partition("="))
        if not sep or emotion.lower() not in wk.EMOTIONS:
            raise InvalidDataError(f"--classes: bad entry {part.strip()!r}: expected NAME=EMOTION with EMOTION one of "
                                   f"{', '.join(wk.EMOTIONS)}")
        if name in out:
            raise InvalidDataError(f"--classes: class {name!r} is named twice")
        out[name] = emotion.lower()
    check_class_names(out, where="--classes")
    return out


# -- datasets -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Item:
    """One interaction of a dataset."""

    file: str  # relative to the dataset directory
    label: str
    subject: Subject
    seed: int
    split: str


def subjects_for(seed: int, count: int) -> list[Subject]:
    """The dataset's people: derived from the dataset seed, so another seed means other people."""
    states = np.random.SeedSequence([int(seed), 0x5AB7EC75]).generate_state(count, dtype=np.uint32)
    return [Subject.from_seed(int(s), subject_id=f"d{seed}-s{i:02d}") for i, s in enumerate(states)]


def plan_dataset(*, seed: int, per_class: int, subjects: int, classes: Classes | None = None) -> list[Item]:
    """Every interaction with its class, subject, session seed and stratified split."""
    if per_class < 1 or subjects < 1:
        raise InvalidDataError("a dataset needs at least one interaction per class and one subject")
    people = subjects_for(seed, subjects)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDA7A]))
    items = []
    for class_id, name in enumerate(classes or wk.EMOTIONS):
        order = rng.permutation(per_class)
        n_train = int(round(per_class * SPLITS[0][1]))
        n_val = int(round(per_class * SPLITS[1][1]))
        who = rng.integers(0, subjects, per_class)
        session_seeds = np.random.SeedSequence([int(seed), 1 + class_id]).generate_state(per_class, dtype=np.uint32)
        for j in range(per_class):
            rank = int(np.flatnonzero(order == j)[0])
            split = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"
            items.append(Item(f"sessions/{name}_{j:04d}.mcap", name, people[int(who[j])], int(session_seeds[j]), split))
    return items


def _make_item(args: tuple[str, Item, float, SkinLayout, Classes | None]) -> tuple[str, str]:
    out_dir, item, duration_s, layout, classes = args
    _block, labels = write_scripted_session(
        Path(out_dir) / item.file, [(item.label, duration_s)], seed=item.seed, layout=layout, subject=item.subject,
        classes=classes,
    )
    return item.file, labels[0].gesture


def write_dataset(
    out_dir: Path | str,
    *,
    seed: int = DatasetConfig.seed,
    per_class: int = DatasetConfig.per_class,
    subjects: int = DatasetConfig.subjects,
    duration_s: float = DatasetConfig.duration_s,
    layout: SkinLayout | None = None,
    jobs: int = DatasetConfig.jobs,
    progress: Callable[[int, int], None] | None = None,
    classes: Classes | None = None,
    overwrite: bool = False,
) -> dict:
    """Write OUT_DIR/sessions/*.mcap, manifest.csv and dataset.json; returns dataset.json's content.

    `classes` (name -> emotion played) makes a dataset of your own classes (default: the emotions).
    The folder is made whole under a temporary name and renamed into place: an existing, non-empty
    OUT_DIR is refused (OutputExistsError) unless `overwrite`, and then replaced."""
    if not duration_s > 0:
        raise InvalidDataError("--duration-s must be positive")
    replace_dir = output_folder_overwrite(out_dir, overwrite=overwrite)
    with atomic_directory(out_dir, overwrite=replace_dir) as tmp:
        return _write_dataset(tmp, seed=seed, per_class=per_class, subjects=subjects, duration_s=duration_s,
                              layout=layout, jobs=jobs, progress=progress, classes=classes)


def _write_dataset(out: Path, *, seed: int, per_class: int, subjects: int, duration_s: float,
                   layout: SkinLayout | None, jobs: int, progress: Callable[[int, int], None] | None,
                   classes: Classes | None) -> dict:
    layout = layout or SkinLayout.canonical()
    items = plan_dataset(seed=seed, per_class=per_class, subjects=subjects, classes=classes)
    names = tuple(classes) if classes else wk.EMOTIONS
    (out / SESSIONS_DIR).mkdir(parents=True, exist_ok=True)
    gestures: dict[str, str] = {}
    for i, (file, gesture) in enumerate(_run(items, str(out), duration_s, layout, jobs, classes)):
        gestures[file] = gesture
        if progress:
            progress(i + 1, len(items))
    rows = [{"file": it.file, "label": it.label, "subject": it.subject.subject_id, "seed": str(it.seed),
             "split": it.split, "gesture": gestures[it.file]} for it in items]
    write_manifest(out / MANIFEST_NAME, rows, MANIFEST_COLUMNS)
    counts = {name: {s: 0 for s, _ in SPLITS} for name in names}
    for it in items:
        counts[it.label][it.split] += 1
    info = {
        "generator": GENERATOR_NAME,
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "per_class": per_class,
        "sessions": len(items),
        "duration_s": duration_s,
        "sample_rate_hz": layout.sample_rate_hz,
        "skin_model": layout.sensor_model,
        "layout": {"rows": layout.rows, "cols": layout.cols, "temperature": layout.temperature_count,
                   "electrostatic": layout.electrostatic_count, "taxel_pitch_mm": layout.taxel_pitch_mm},
        "label_map": label_map_of(names),
        **({"classes_played_as": dict(classes)} if classes else {}),
        "splits": {s: f for s, f in SPLITS},
        "counts": counts,
        "subjects": [s.as_dict() for s in subjects_for(seed, subjects)],
    }
    write_text(out / "dataset.json", json.dumps(info, indent=2) + "\n")
    return info


def _run(items: list[Item], out_dir: str, duration_s: float, layout: SkinLayout, jobs: int,
         classes: Classes | None = None) -> Iterator[tuple[str, str]]:
    tasks = [(out_dir, it, duration_s, layout, classes) for it in items]
    jobs = max(1, min(jobs, os.cpu_count() or 1, len(tasks)))
    if jobs == 1:
        yield from map(_make_item, tasks)
        return
    # Workers ignore Ctrl-C: the parent stops handing out work and reports once.
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    try:
        yield from pool.map(_make_item, tasks, chunksize=8)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ignore_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


EXAMPLE_SCRIPT = [("neutral", 5.0), ("stress", 5.0), ("comfort", 5.0), ("affection", 5.0)]


def write_examples(out_dir: Path | str, *, seed: int = ExamplesConfig.seed, overwrite: bool = False) -> list[Path]:
    """recordings/: one 5-s session per class (<class>.mcap) and one mixed scripted session (mixed.mcap)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.mcap" for name in wk.EMOTIONS]
    mixed = out / "mixed.mcap"
    for path in [*paths, mixed]:  # all refused before any is written
        check_new_output(path, overwrite=overwrite)
    for i, (name, path) in enumerate(zip(wk.EMOTIONS, paths)):
        write_scripted_session(path, [(name, 5.0)], seed=seed + i, overwrite=overwrite)
    write_scripted_session(mixed, EXAMPLE_SCRIPT, seed=seed + len(wk.EMOTIONS), overwrite=overwrite)
    return paths + [mixed]
