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


def output_paths(inputs: list[Path], *, out: Path | str | None, out_dir: Path | None) -> list[Path]:
    """Where each input's output goes (the one rule, `etouch_tools.outpath`). The directory is not
    created here: the run creates it once its engine is up (`etouch_tools.fleet.classify_many`)."""
    from etouch_tools.outpath import output_paths as rule

    return rule(inputs, out=out, out_dir=out_dir, default=default_output)
