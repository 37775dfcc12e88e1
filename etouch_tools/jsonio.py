"""The one bounded JSON reader for JSON that comes from users: model cards, label maps, behaviour
maps, layouts, capture metadata.

A file from elsewhere may be huge or nested 10^5 deep (Python's parser then raises RecursionError,
and so would any code walking the result). Here the size is checked before parsing (a file is read
at most `max_bytes` + 1 bytes) and the depth after (an iterative walk), and every failure is one
domain error naming the file: `label_map.json: JSON nested deeper than 64 levels`.
Limits (docs/session-format.md, "Limits"): 16 MiB, 64 levels; `ETOUCH_MAX_JSON_MIB` changes the size.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from collections.abc import Iterable
from typing import Any

from etouch_tools.errors import EtouchError, InvalidDataError

MAX_JSON_DEPTH = 64
DEFAULT_MAX_JSON_MIB = 16
ENV_MAX_JSON_MIB = "ETOUCH_MAX_JSON_MIB"


def max_json_bytes() -> int:
    """The size limit: `ETOUCH_MAX_JSON_MIB` (a positive number) or 16 MiB."""
    raw = os.environ.get(ENV_MAX_JSON_MIB)
    if raw is None:
        return DEFAULT_MAX_JSON_MIB << 20
    try:
        mib = float(raw)
    except ValueError:
        mib = -1.0
    if not 0 < mib <= 1 << 20:
        raise InvalidDataError(f"{ENV_MAX_JSON_MIB}={raw!r}: expected a size in MiB, e.g. 16")
    return int(mib * (1 << 20))


def loads(data: str | bytes, *, where: str, error: type[EtouchError] = InvalidDataError,
          max_bytes: int | None = None, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse `data` (from `where`, a file name or a field) within the limits; `error` on any fault."""
    limit = max_json_bytes() if max_bytes is None else max_bytes
    if len(data) > limit:
        raise error(f"{where}: JSON larger than {_mib(limit)} (the limit; {ENV_MAX_JSON_MIB} raises it)")
    try:
        value = json.loads(data)
    except RecursionError:
        raise error(f"{where}: JSON nested deeper than {max_depth} levels") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise error(f"{where}: not valid JSON ({exc})") from None
    if depth_exceeds(value, max_depth):
        raise error(f"{where}: JSON nested deeper than {max_depth} levels")
    return value


def load_file(path: Path | str, *, what: str = "JSON file", error: type[EtouchError] = InvalidDataError,
              max_bytes: int | None = None, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Read and parse a JSON file within the limits; `error` naming the file (and `what` it should
    be) when it is missing, unreadable, too large, too deep or not JSON."""
    path = Path(path)
    limit = max_json_bytes() if max_bytes is None else max_bytes
    try:
        with path.open("rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: {what} is a directory, not a file") from None
    except OSError as exc:
        raise error(f"{path}: {what} is not readable ({exc.strerror or exc})") from None
    return loads(data, where=str(path), error=error, max_bytes=limit, max_depth=max_depth)


def depth_exceeds(value: Any, max_depth: int) -> bool:
    """Whether containers nest deeper than `max_depth` (a scalar has depth 0). Iterative."""
    stack = [(value, 0)]
    while stack:
        node, depth = stack.pop()
        children: Iterable[Any]
        if isinstance(node, dict):
            children = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        if depth + 1 > max_depth:
            return True
        stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list)))
    return False


def _mib(n: int) -> str:
    return f"{n / (1 << 20):g} MiB"
