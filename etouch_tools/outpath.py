"""The one output-naming rule of the package: default names, `-o`, `--out-dir`, never onto the input.

- A session's stem is its name without ".mcap" (any other name: without its last suffix); derived
  files are `STEM.TAG.mcap` beside the input (`NAME.etouch.mcap`, `NAME.recovered.mcap`).
- `-o PATH` names the output file, unless PATH is a directory: an existing one, or a path written
  with a trailing `/` (created). Then the output goes into it under its default name. So a file
  is never created with a directory's name, and `-o DIR` means the same as `--out-dir DIR`.
- Many inputs: `--out-dir DIR` (or `-o DIR`) puts each under its default name, else beside its input.
- An output is never its input (a hard link to it neither).
- An output split into parts (`record --split-s/--max-size`, `import LOG --split-s`) writes
  NAME-001.mcap, NAME-002.mcap, ... in place of NAME.mcap (`part_output`; `existing_parts` finds them).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from etouch_tools.errors import InvalidDataError

SESSION_SUFFIX = ".mcap"
RECORDING_NAME = "session-%Y%m%d-%H%M%S.mcap"  # record -o DIR/: named by the local time it starts (strftime)
CLASSIFIED_TAG = "etouch"  # classify: NAME.etouch.mcap
RECOVERED_TAG = "recovered"  # recover: NAME.recovered.mcap (a ROS 1 bag: NAME.recovered.bag)
PART_DIGITS = 3  # NAME-001.mcap


def stem_of(path: str | os.PathLike) -> str:
    """NAME.mcap -> NAME; any other name without its last suffix (Path.stem)."""
    name = Path(path).name
    return name[: -len(SESSION_SUFFIX)] if name.endswith(SESSION_SUFFIX) else Path(name).stem


def derived_output(src: str | os.PathLike, tag: str, *, suffix: str = SESSION_SUFFIX, once: bool = False) -> Path:
    """STEM.TAG.mcap beside `src`. `once`: a stem already ending in `.TAG` is not tagged again
    (classify: NAME.etouch.mcap maps onto itself, and is refused as the input)."""
    src = Path(src)
    stem = stem_of(src)
    stem = stem[: -len(tag) - 1] if once and stem.endswith(f".{tag}") else stem
    return src.with_name(f"{stem}.{tag}{suffix}")


def names_directory(arg: str | os.PathLike) -> bool:
    """Does `-o arg` name a directory (existing, or spelt with a trailing separator)?"""
    text = os.fspath(arg)
    return text.endswith(("/", os.sep)) or Path(text).is_dir()


def output_file(arg: str | os.PathLike, default_name: str) -> Path:
    """The file `-o arg` writes: `arg` itself, or `arg/default_name` when `arg` names a directory."""
    if not names_directory(arg):
        return Path(arg)
    directory = Path(arg)
    if directory.exists() and not directory.is_dir():
        raise InvalidDataError(f"{directory}: is a file, not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    return directory / default_name


def output_directory(*, out: Path | str | None, out_dir: Path | None) -> Path | None:
    """The directory many outputs go into (`--out-dir`, or `-o` naming a directory); None: beside
    each input, or `-o` names the one file."""
    if out is not None and out_dir is not None:
        raise InvalidDataError("give either -o/--output or --out-dir, not both")
    return Path(out) if out is not None and names_directory(out) else out_dir


def output_paths(inputs: list[Path], *, out: Path | str | None, out_dir: Path | None,
                 default: Callable[[Path], Path]) -> list[Path]:
    """Where each input's output goes (`default(input)`: its default output beside it). The
    directory is not created here: a run creates it once it is sure to start."""
    directory = output_directory(out=out, out_dir=out_dir)
    if directory is None and out is not None:
        if len(inputs) != 1:
            raise InvalidDataError(f"-o/--output names one file but {len(inputs)} inputs were given; use --out-dir")
        return [Path(out)]
    if directory is None:
        return [default(p) for p in inputs]
    names = [default(p).name for p in inputs]
    dupes = {n for n in names if names.count(n) > 1}
    if dupes:
        raise InvalidDataError(f"--out-dir: several inputs map to {sorted(dupes)[0]}; classify them into separate directories")
    return [directory / n for n in names]


def recording_output(arg: str | os.PathLike) -> Path:
    """The file `record -o arg` writes: `arg`, or DIR/session-YYYYMMDD-HHMMSS.mcap (now) when it names a directory."""
    import time

    return output_file(arg, time.strftime(RECORDING_NAME))


def part_output(path: str | os.PathLike, index: int) -> Path:
    """Part `index` (from 1) of a split output whose unsplit name is `path`: NAME.mcap -> NAME-001.mcap."""
    if index < 1:
        raise ValueError(f"parts are numbered from 1, not {index}")
    path = Path(path)
    return path.with_name(f"{path.stem}-{index:0{PART_DIGITS}d}{path.suffix}")


def existing_parts(path: str | os.PathLike) -> list[Path]:
    """The parts of a split output `path` already on disk (`part_output`'s names beside it), in order."""
    path = Path(path)
    pattern = f"{glob_escape(path.stem)}-{'[0-9]' * PART_DIGITS}{path.suffix}"
    return sorted(p for p in path.parent.glob(pattern) if p.is_file())


def glob_escape(name: str) -> str:
    """`name` as a glob pattern that matches only itself."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def first_output(path: str | os.PathLike, *, split: bool) -> Path:
    """The file a recording writes first: `path`, or its first part when it is split."""
    return part_output(path, 1) if split else Path(path)


def is_input(src: Path, dst: Path) -> bool:
    """Would writing `dst` write over `src` (the same path, or a hard link to it)?"""
    src, dst = Path(src), Path(dst)
    return dst.resolve() == src.resolve() or (dst.exists() and src.exists() and os.path.samefile(dst, src))


__all__ = [
    "CLASSIFIED_TAG", "PART_DIGITS", "RECOVERED_TAG", "SESSION_SUFFIX", "derived_output", "existing_parts", "first_output",
    "glob_escape", "is_input", "names_directory", "RECORDING_NAME", "output_directory", "output_file", "output_paths",
    "part_output", "recording_output", "stem_of",
]
