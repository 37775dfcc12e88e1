"""Many files: input expansion and output names. (Running them: `etouch_tools.fleet.classify_many`.)"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from etouch_tools.classify.core import default_output
from etouch_tools.errors import InvalidDataError


def expand_inputs(paths: Iterable[Path]) -> list[Path]:
    """Files as given; directories -> their *.mcap files (recursive, sorted), outputs of an
    earlier run (*.etouch.mcap) skipped so re-running on a directory does not classify them."""
    out: list[Path] = []
    for path in paths:
        path = Path(path)
        if path.is_dir():
            found = sorted(p for p in path.rglob("*.mcap") if not p.name.endswith(".etouch.mcap") and not p.name.startswith("."))
            if not found:
                raise InvalidDataError(f"{path}: directory holds no .mcap session files")
            out.extend(found)
        else:
            out.append(path)
    return list(dict.fromkeys(out))


def output_directory(*, out: Path | str | None, out_dir: Path | None) -> Path | None:
    """The directory the outputs go into (`--out-dir`, or `-o` naming a directory: existing, or with
    a trailing `/`, see `etouch_tools.outpath`); None: beside each input, or `-o` names the file."""
    from etouch_tools.outpath import names_directory

    if out is not None and out_dir is not None:
        raise InvalidDataError("give either -o/--output or --out-dir, not both")
    return Path(out) if out is not None and names_directory(out) else out_dir


def output_paths(inputs: list[Path], *, out: Path | str | None, out_dir: Path | None) -> list[Path]:
    """Where each input's output goes. The directory is not created here: the run creates it once
    its engine is up (`etouch_tools.fleet.classify_many`)."""
    out_dir = output_directory(out=out, out_dir=out_dir)
    if out_dir is not None:
        out = None
    if out is not None:
        out = Path(out)
        if len(inputs) != 1:
            raise InvalidDataError(f"-o/--output names one file but {len(inputs)} inputs were given; use --out-dir")
        return [out]
    if out_dir is not None:
        names = [default_output(p).name for p in inputs]
        dupes = {n for n in names if names.count(n) > 1}
        if dupes:
            raise InvalidDataError(f"--out-dir: several inputs map to {sorted(dupes)[0]}; classify them into separate directories")
        return [out_dir / n for n in names]
    return [default_output(p) for p in inputs]
