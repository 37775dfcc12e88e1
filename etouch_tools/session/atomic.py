"""The one atomic write of etouch-tools: a temporary file beside the output, renamed onto it when whole.

Every output the tool writes (session files, tables, models, images, reports, dataset folders) is
made through `atomic_path`, `atomic_open` or `atomic_directory`, so a reader never sees half a file
and a killed writer leaves only temporaries. Temporaries are named by construction
(`.NAME.<pid>-<token>.etouch-tmp`, beside NAME: `temp_path`; a scratch folder, `scratch_dir`), so
`sweep_temps`, the one sweep, removes exactly what a killed writer left and nothing else. Nothing
else in the package renames files (tests/test_layers_files.py holds it to that).

An existing output is never replaced unless the caller passes `overwrite=True` (the CLI's
`--overwrite`): without it, the existing file is left byte-identical and `OutputExistsError` names
it. The check runs before any work (`check_new_output`) and again, race-free, at the rename
(a hard link refuses to replace an existing name).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from etouch_tools.errors import InvalidDataError
from etouch_tools.outpath import glob_escape

TEMP_SUFFIX = ".etouch-tmp"


class OutputExistsError(InvalidDataError):
    """The output exists and the caller did not ask to overwrite it."""


def temp_path(final: Path | str) -> Path:
    """A fresh temporary name beside `final` (unique per process and call)."""
    final = Path(final)
    return final.with_name(f".{final.name}.{os.getpid()}-{secrets.token_hex(4)}{TEMP_SUFFIX}")


def scratch_dir(name: str, *, parent: Path | str | None = None) -> Path:
    """A fresh, empty temporary folder named for `name` in `parent` (None: the system's temp folder).
    The caller removes it; one a killed process left is swept like any temporary."""
    path = temp_path(Path(parent if parent is not None else tempfile.gettempdir()) / name)
    path.mkdir()
    return path


def is_temp_path(path: Path | str) -> bool:
    name = Path(path).name
    return name.startswith(".") and name.endswith(TEMP_SUFFIX)


def check_new_output(final: Path | str, *, overwrite: bool = False, hint: str = "pass --overwrite to replace it") -> Path:
    """`final` may be written: it does not exist (or `overwrite`), is not a directory, and its
    directory exists. Returns it as a Path; raises OutputExistsError / InvalidDataError."""
    final = Path(final)
    if final.is_dir():
        raise InvalidDataError(f"{final}: is a directory")
    if not final.parent.is_dir():
        raise InvalidDataError(f"{final.parent}: output directory does not exist")
    if (final.exists() or final.is_symlink()) and not overwrite:
        raise OutputExistsError(f"{final}: exists; {hint}")
    return final


def publish(tmp: Path | str, final: Path | str, *, overwrite: bool = False, fsync: bool = False) -> None:
    """Move the whole temporary `tmp` onto `final` in one step; without `overwrite` an existing
    `final` stays untouched (OutputExistsError). `tmp` is gone afterwards either way."""
    tmp, final = Path(tmp), Path(final)
    try:
        if fsync:
            _fsync_path(tmp)
        if overwrite:
            os.replace(tmp, final)
        else:
            _link_no_clobber(tmp, final)
        if fsync:
            _fsync_path(final.parent)
    finally:
        tmp.unlink(missing_ok=True)


def _link_no_clobber(tmp: Path, final: Path) -> None:
    try:
        os.link(tmp, final)  # atomic, and fails when `final` exists
    except FileExistsError:
        raise OutputExistsError(f"{final}: exists; pass --overwrite to replace it") from None
    except OSError:  # a file system without hard links: check, then rename (a small race window)
        if final.exists() or final.is_symlink():
            raise OutputExistsError(f"{final}: exists; pass --overwrite to replace it") from None
        os.replace(tmp, final)


@contextlib.contextmanager
def atomic_path(final: Path | str, *, overwrite: bool = False, fsync: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write; it becomes `final` when the block ends without an error
    (and is removed when it raises)."""
    final = check_new_output(final, overwrite=overwrite)
    tmp = temp_path(final)
    try:
        yield tmp
        if not tmp.exists():
            raise InvalidDataError(f"{final}: nothing was written")
        publish(tmp, final, overwrite=overwrite, fsync=fsync)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_open(final: Path | str, mode: str = "wb", *, overwrite: bool = False, fsync: bool = False,
                **open_kwargs: Any) -> Iterator[IO[Any]]:
    """`open(final, mode)` that writes a temporary file and renames it onto `final` when whole."""
    if not mode.startswith(("w", "x")):
        raise ValueError(f"atomic_open writes new files; mode {mode!r}")
    with atomic_path(final, overwrite=overwrite, fsync=fsync) as tmp:
        with open(tmp, mode.replace("x", "w"), **open_kwargs) as f:
            yield f


def write_bytes(final: Path | str, data: bytes, *, overwrite: bool = False, fsync: bool = False) -> None:
    with atomic_open(final, "wb", overwrite=overwrite, fsync=fsync) as f:
        f.write(data)


def write_text(final: Path | str, text: str, *, overwrite: bool = False, fsync: bool = False) -> None:
    with atomic_open(final, "w", overwrite=overwrite, fsync=fsync, encoding="utf-8", newline="") as f:
        f.write(text)


@contextlib.contextmanager
def atomic_directory(final: Path | str, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary directory to fill; it replaces `final` when the block ends without an error.

    Without `overwrite` an existing `final` (file or directory, even empty) is refused and left as
    it is. With it, the old directory is moved aside and removed only once the new one is in place,
    so `final` afterwards holds exactly what the block wrote."""
    final = Path(final)
    if not final.parent.is_dir():
        raise InvalidDataError(f"{final.parent}: output directory does not exist")
    if final.exists() and not final.is_dir():
        raise InvalidDataError(f"{final}: is a file, not a directory")
    if final.exists() and not overwrite:
        raise OutputExistsError(f"{final}: exists; pass --overwrite to replace it")
    tmp = temp_path(final)
    tmp.mkdir()
    try:
        yield tmp
        if final.exists():
            if not overwrite:
                raise OutputExistsError(f"{final}: exists; pass --overwrite to replace it")
            old = temp_path(final)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def sweep_temps(target: Path | str, *, inside: bool = False, recursive: bool = False) -> int:
    """Remove the temporaries earlier (killed) writers of `target` left beside it; with `inside`,
    every temporary in the folder `target` (`recursive`: at any depth), after a run whose writers
    are all done. Returns how many were removed."""
    target = Path(target)
    if not inside:
        return _remove(target.parent.glob(f".{glob_escape(target.name)}.*{TEMP_SUFFIX}"))
    pattern = f".*{TEMP_SUFFIX}"
    return _remove(target.rglob(pattern) if recursive else target.glob(pattern))


def _remove(paths: Iterator[Path]) -> int:
    removed = 0
    for path in list(paths):
        if not is_temp_path(path):
            continue
        with contextlib.suppress(FileNotFoundError):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
            removed += 1
    return removed


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


__all__ = [
    "OutputExistsError", "TEMP_SUFFIX", "atomic_directory", "atomic_open", "atomic_path", "check_new_output",
    "is_temp_path", "publish", "scratch_dir", "sweep_temps", "temp_path", "write_bytes", "write_text",
]
