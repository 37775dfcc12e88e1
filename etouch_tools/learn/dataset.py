"""Labelled sessions for training and evaluation: a manifest (file,label,subject,...) or a directory.

The manifest format is shared by `synth dataset` and `import`: `file` relative to the
manifest's directory, `label` a class name, `subject` who touched; more columns are kept
(`split`, `gesture`, ...). A directory without a manifest is read as labelled sessions: each
file's truth label (`/etouch/label/truth`) is its label.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.classes import check_class_names, class_set, label_key, names_of_label_map, union_of_label_maps, unify_labels
from etouch_tools.dataset_dir import MANIFEST_NAME, has_manifest, member_path
from etouch_tools.dataset_dir import read_manifest as _read_manifest
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.session.model import step_held_peaks
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn.features import N_FEATURES, Preprocessor

SPLIT_NAMES = ("train", "val", "test")
SPLIT_FRACTIONS = (0.70, 0.15, 0.15)


@dataclass
class Item:
    """One labelled session and its raw step features."""

    file: str  # as the manifest names it
    path: Path
    label: str
    subject: str
    columns: dict[str, str]
    raw: np.ndarray = field(default_factory=lambda: np.zeros((0, N_FEATURES)))  # (n_steps, 192) float64
    has_temperature: bool = True
    has_electrostatic: bool = True
    notes: tuple[str, ...] = ()
    label_map: tuple[str, ...] = ()  # the session's `label_map` metadata, id order (empty: none)
    # per step, the peak `import` would record for frames from that step on (`step_held_peaks`, kPa);
    # empty for recordings not in kPa (their steps are scaled already)
    step_peaks_kpa: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass
class Dataset:
    root: Path
    items: list[Item]
    manifest_sha256: str
    columns: list[str]
    skipped: list[str] = field(default_factory=list)  # one line per session that could not be used
    class_names: tuple[str, ...] = wk.EMOTIONS  # the class set: label id = index
    notes: list[str] = field(default_factory=list)  # labels spelt several ways, made one class

    def labels(self) -> np.ndarray:
        return np.array([self.class_names.index(it.label) for it in self.items], dtype=np.int64)

    def class_id(self, label: str) -> int:
        return self.class_names.index(label)


def read_manifest(root: Path, manifest: Path | None = None) -> tuple[list[str], list[dict[str, str]], str, list[int]]:
    """(columns, rows, sha256 of the manifest, file line of each row): the dataset folder's one
    reader, needing the columns file and label (subject is optional here). `manifest`: another
    manifest over the folder's files (a study's fold), else ROOT/manifest.csv."""
    path = manifest or root / MANIFEST_NAME
    lines: list[int] = []
    columns, rows = _read_manifest(path, lines=lines, required=("file", "label"))
    return columns, rows, hashlib.sha256(path.read_bytes()).hexdigest(), lines


def load_dataset(root: Path | str, *, step_ns: int, sub_steps: int, uncalibrated_peak_kpa: float = 0.0,
                 progress: Callable[[int, int], None] | None = None,
                 class_names: tuple[str, ...] | None = None, manifest: Path | None = None) -> Dataset:
    """Read every labelled session of a dataset directory into raw step features (kPa; sessions
    in uncalibrated units are scaled per recording so their peak is `uncalibrated_peak_kpa`).

    The class set is `class_names` when given (a model's, for evaluation; sessions whose label
    is not in it are skipped); else the sessions' `label_map` metadata (`_class_set`); else the
    four emotions when every label is one, else the sorted labels. Every file the manifest names
    must lie inside ROOT (`dataset_dir.member_path`); `manifest` names another manifest of ROOT's
    files (a study's fold) instead of ROOT/manifest.csv."""
    root = Path(root)
    if not root.is_dir():
        raise InvalidDataError(f"{root}: not a directory")
    if manifest is not None or has_manifest(root):
        columns, rows, digest, lines = read_manifest(root, manifest)
    else:
        columns, rows, digest = ["file", "label", "subject"], _rows_from_sessions(root), ""
        lines = [i + 2 for i in range(len(rows))]
        if not rows:
            raise InvalidDataError(f"{root}: no {MANIFEST_NAME} and no labelled .mcap sessions")
    loaded, skipped = [], []
    for i, row in enumerate(rows):
        file, label = (row.get("file") or "").strip(), (row.get("label") or "").strip()
        where = f"{manifest or root / MANIFEST_NAME}: line {lines[i]} ({file or 'no file'})"
        if not label:
            skipped.append(f"{where}: no label")
            continue
        path = member_path(root, file, where=f"{manifest or root / MANIFEST_NAME}: line {lines[i]}")  # outside: refused
        try:
            item = _load_item(path, step_ns=step_ns, sub_steps=sub_steps, peak_kpa=uncalibrated_peak_kpa)
        except (EtouchError, OSError) as exc:
            skipped.append(f"{where}: {exc}")
            continue
        item.file, item.label = file, label
        item.subject = (row.get("subject") or "").strip() or f"?{i}"
        item.columns = {k: (v or "") for k, v in row.items() if k is not None}
        loaded.append((where, item))
        if progress:
            progress(i + 1, len(rows))
    notes = _unify(root, [it for _, it in loaded], class_names)
    names, source = _class_set(root, [it for _, it in loaded], class_names)
    items = []
    for where, item in loaded:
        if item.label in names:
            items.append(item)
        else:
            skipped.append(f"{where}: label {item.label!r} is not one of {', '.join(names)} ({source})")
    if not items:
        raise InvalidDataError(f"{root}: no usable labelled session" + (f" ({skipped[0]})" if skipped else ""))
    return Dataset(root, items, digest, columns, skipped, names, notes)


def _unify(root: Path, items: list[Item], given: tuple[str, ...] | None) -> list[str]:
    """One spelling per class: labels (and session label maps) are compared ignoring case and
    spaces ('Rest', 'REST', 'rest'); a model's class names, when given, are the spellings."""
    spelling, notes = unify_labels(it.label for it in items)
    by_key = {label_key(name): name for name in given or ()}
    for it in items:
        it.label = by_key.get(label_key(it.label), spelling[it.label])
        if it.label_map:
            it.label_map = tuple(by_key.get(label_key(n), spelling.get(n, n)) for n in it.label_map)
    return [f"{root}: {note}" for note in notes]


def _class_set(root: Path, items: list[Item], given: tuple[str, ...] | None) -> tuple[tuple[str, ...], str]:
    """(class names, where they came from) for a dataset.

    A session's label map counts when it names the session's label (a recorder writes the
    emotions' map into every recording; labelling it with gestures later leaves that map stale).
    Labels no counted map names are added after the maps' classes, sorted."""
    if given is not None:
        return tuple(given), "the model's classes"
    names = union_of_label_maps(it.label_map for it in items if it.label in it.label_map)
    rest = sorted({it.label for it in items} - set(names))
    if names:
        source = "the sessions' label_map" + (" and the manifest's labels" if rest else "")
        names = names + tuple(rest)
    else:
        names = class_set(rest)
        source = "the manifest's labels"
    return check_class_names(names, where=f"{root}: {source}"), source


def _rows_from_sessions(root: Path) -> list[dict[str, str]]:
    rows = []
    for path in sorted(root.rglob("*.mcap")):
        try:
            member_path(root, str(path.relative_to(root)))  # a symlink out of the folder is refused
        except InvalidDataError:
            continue
        try:
            with SessionReader(path) as reader:
                labels = reader.labels()
        except EtouchError:
            labels = []
        name = labels[0].class_name if labels else ""
        rows.append({"file": str(path.relative_to(root)), "label": name, "subject": ""})
    return rows


def _load_item(path: Path, *, step_ns: int, sub_steps: int, peak_kpa: float) -> Item:
    if not path.is_file():
        raise InvalidDataError(f"{path}: no such session file")
    with SessionReader(path) as reader:
        layout = reader.layout()
        block = reader.read_frames()
        mapping = reader.metadata().get(wk.METADATA_LABEL_MAP) or {}
    label_map = names_of_label_map(mapping, where=f"{path}: label_map") if mapping else ()
    prep = Preprocessor(layout, step_ns, sub_steps, None, uncalibrated_peak_kpa=peak_kpa)
    raw, _ = prep.raw_features(block)
    last, _ = prep.flush()
    raw = np.concatenate([raw, last.astype(np.float64)]) if len(last) else raw
    if len(raw) == 0:
        raise InvalidDataError(f"{path}: shorter than one model step")
    peaks = np.zeros(0)
    if layout.pressure_unit.strip().lower() in ("kpa", "") and len(block):
        peaks = step_held_peaks(block.pressure_kpa.reshape(len(block), -1).max(axis=1), block.log_time_ns,
                                origin_ns=int(block.log_time_ns[0]), step_ns=step_ns, n_steps=len(raw),
                                rate_hz=layout.sample_rate_hz)
    return Item(str(path), path, "", "", {}, raw, prep.has_temperature, prep.has_electrostatic, tuple(prep.notes), label_map,
                step_peaks_kpa=peaks)


def index_map(ds: Dataset, other: Dataset) -> np.ndarray:
    """Index in `other` (the same sessions loaded at another step) of each session of `ds`."""
    where = {it.file: k for k, it in enumerate(other.items)}
    missing = [it.file for it in ds.items if it.file not in where]
    if missing:
        raise InvalidDataError(f"{ds.root}: {missing[0]} is unusable at another step (shorter than one step?)")
    return np.array([where[it.file] for it in ds.items])


def assign_splits(ds: Dataset, *, mode: str, seed: int, val_subjects: tuple[str, ...] = (),
                  test_subjects: tuple[str, ...] = ()) -> dict[str, list[int]]:
    """Indices per split. mode: manifest (the manifest's split column, else stratified),
    stratified (70/15/15 per class), subject (whole subjects held out, 70/15/15 of sessions).
    Named val/test subjects go to that split (the mode becomes subject); a part not named is
    filled with whole subjects by the subject rule."""
    n = len(ds.items)
    if val_subjects or test_subjects:
        mode = "subject"
    if mode == "manifest":
        if "split" in ds.columns and all(it.columns.get("split") in SPLIT_NAMES for it in ds.items):
            return {s: [i for i, it in enumerate(ds.items) if it.columns["split"] == s] for s in SPLIT_NAMES}
        mode = "stratified"
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5B11]))
    out: dict[str, list[int]] = {s: [] for s in SPLIT_NAMES}
    if mode == "stratified":
        labels = ds.labels()
        for c in range(len(ds.class_names)):
            idx = rng.permutation(np.flatnonzero(labels == c))
            n_train = int(round(len(idx) * SPLIT_FRACTIONS[0]))
            n_val = int(round(len(idx) * SPLIT_FRACTIONS[1]))
            out["train"] += idx[:n_train].tolist()
            out["val"] += idx[n_train:n_train + n_val].tolist()
            out["test"] += idx[n_train + n_val:].tolist()
    elif mode == "subject":
        subjects = sorted({it.subject for it in ds.items})
        if len(subjects) < 3:
            raise InvalidDataError(f"{ds.root}: --split subject needs at least 3 subjects; the manifest has {len(subjects)}")
        order = [subjects[i] for i in rng.permutation(len(subjects))]
        sizes = {s: sum(1 for it in ds.items if it.subject == s) for s in subjects}
        chosen = _named_subjects(ds, subjects, val_subjects, test_subjects)
        # val and test each take whole subjects until they hold about 15 % of the sessions.
        for split, frac in (("test", SPLIT_FRACTIONS[2]), ("val", SPLIT_FRACTIONS[1])):
            if split in chosen.values():
                continue
            total = 0
            for s in order:
                if s in chosen:
                    continue
                if total and total + sizes[s] / 2 > frac * n:
                    break
                chosen[s] = split
                total += sizes[s]
                if total >= frac * n:
                    break
        for i, it in enumerate(ds.items):
            out[chosen.get(it.subject, "train")].append(i)
        if not out["train"] or not out["val"]:
            raise InvalidDataError(f"{ds.root}: too few subjects for a train/val/test split by subject "
                                   f"(subjects: {', '.join(subjects)})")
    else:
        raise InvalidDataError(f"unknown split mode {mode!r} (manifest, stratified or subject)")
    return {s: sorted(v) for s, v in out.items()}


def group_blocks(values: list[str] | set[str], k: int, *, seed: int) -> dict[str, int]:
    """Grouped k-fold: each group value -> one of k blocks (values sorted, then shuffled with
    `seed`, dealt out in turn), so that a group's sessions are never on both sides of a fold.
    The one grouped fold assignment: `evaluate`'s baseline and `study --nested --inner-folds`."""
    order = np.random.default_rng(seed).permutation(sorted(values))
    return {str(v): j % k for j, v in enumerate(order)}


def _named_subjects(ds: Dataset, subjects: list[str], val: tuple[str, ...], test: tuple[str, ...]) -> dict[str, str]:
    """subject -> split for the subjects named on the command line; unknown or doubly named ones refused."""
    chosen: dict[str, str] = {}
    for split, names in (("val", val), ("test", test)):
        for name in names:
            if name not in subjects:
                raise InvalidDataError(f"{ds.root}: no subject {name!r} in the manifest (subjects: {', '.join(subjects)})")
            if chosen.get(name, split) != split:
                raise InvalidDataError(f"{ds.root}: subject {name!r} named for both validation and test")
            chosen[name] = split
    return chosen
