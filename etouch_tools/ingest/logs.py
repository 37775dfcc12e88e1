"""Foreign logs as import sources: which paths are logs (bags, MCAP of other tools) rather than a
capture dataset, the logs a folder holds, and one log imported with the `import` options.

    from etouch_tools.ingest.logs import import_log, log_sources
    logs = log_sources([Path("bags/")])          # None: a capture dataset (manifest.csv), not logs
    report = import_log(logs[0], "sessions/", topic="/skin/pressure")
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from etouch_tools.dataset_dir import has_manifest
from etouch_tools.errors import InvalidDataError
from etouch_tools.ingest.bagimport import BagImportOptions, BagImportReport, import_bag, output_stem


def is_log(path: Path) -> bool:
    """A bag or MCAP, not a dataset directory (those hold a manifest.csv)."""
    from etouch_tools.ingest.bags import is_foreign_path

    return not (path.is_dir() and has_manifest(path)) and is_foreign_path(path)


def find_logs(source: Path) -> list[Path]:
    """The logs a source names: itself, or the bags in a folder (bag folders whole, sessions skipped)."""
    from etouch_tools.ingest.inspect import is_foreign_log

    if is_log(source):
        return [source]
    if not source.is_dir() or has_manifest(source):
        return []
    found: list[Path] = []
    for path in sorted(source.iterdir()):
        if path.is_dir():
            found += [path] if (path / "metadata.yaml").is_file() else find_logs(path)
        elif path.suffix.lower() in (".bag", ".db3") or (path.suffix.lower() == ".mcap" and is_foreign_log(path)):
            found.append(path)
    return found


def log_sources(sources: Sequence[Path | str]) -> list[Path] | None:
    """The logs `import` reads from SOURCES, or None when they name one capture dataset (a folder
    with manifest.csv, imported by `import_dataset`). Several sources are always logs; two logs
    that would write the same NAME.mcap are refused before any is read."""
    paths = [Path(s) for s in sources]
    if len(paths) == 1 and not find_logs(paths[0]):
        return None
    logs = [log for source in paths for log in (find_logs(source) or [source])]
    by_stem: dict[str, Path] = {}
    for log in logs:
        other = by_stem.setdefault(output_stem(log), log)
        if other != log:
            raise InvalidDataError(f"{other} and {log} would both be written as {output_stem(log)}.mcap; "
                                   "import them with separate calls and output folders")
    return logs


def import_log(source: Path | str, out_dir: Path | str, *, topic: str | None = None, field: str | None = None,
               shape: str | tuple[int, int] | None = None, overwrite: bool = False, **options: Any) -> BagImportReport:
    """One log -> OUT_DIR/NAME.mcap (NAME-001.mcap, ... with `split_s`), unlabelled. `options` are
    BagImportOptions' fields (temperature_topic, proximity_topic, time_base, split_s, pressure_unit,
    pressure_full_scale, tare_s, invert). Without `topic`, InvalidDataError says which to try."""
    from etouch_tools.ingest.captures import parse_grid
    from etouch_tools.ingest.inspect import describe, import_commands

    source = Path(source)
    if topic is None:
        commands = import_commands(describe(source), out_dir=str(out_dir))
        hint = f"; for example: {commands[0]}" if commands else "; this log has no importable topic"
        raise InvalidDataError(f"{source}: a log needs --topic{hint}")
    grid = parse_grid(shape) if isinstance(shape, str) else shape
    return import_bag(source, out_dir, BagImportOptions(topic=topic, field=field, shape=grid, **options), overwrite=overwrite)
