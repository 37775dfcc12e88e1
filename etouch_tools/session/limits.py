"""The largest records the file layer decompresses or decodes: one set of limits for every reader.

Sizes a file declares (a chunk's uncompressed size, a record's length, an array's shape) are
checked against these *before* anything is allocated, and decompression is capped at the
declared size, so a few hundred KB of hostile file can never make the tool allocate gigabytes.
A record over a limit is damage (a note naming it, the rest of the file still read, exit 3).

Defaults fit every real file seen (etouch writes 256 KiB chunks; ROS bags use 1-64 MiB); each
can be changed with an environment variable (inherited by worker processes) and, for chunks,
the global `--max-chunk-mib` option. docs/session-format.md lists them.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

from etouch_tools.errors import InvalidDataError

MIB = 1 << 20
# kind -> (environment variable, default MiB)
_SETTINGS = {
    "chunk": ("ETOUCH_MAX_CHUNK_MIB", 256),  # a chunk's uncompressed records
    "message": ("ETOUCH_MAX_MESSAGE_MIB", 256),  # one message's data
    "schema": ("ETOUCH_MAX_SCHEMA_MIB", 16),  # one schema's text (etouch's are ~2 KB)
    "attachment": ("ETOUCH_MAX_ATTACHMENT_MIB", 256),  # one attachment's data
    "array": ("ETOUCH_MAX_ARRAY_MIB", 512),  # one array of a capture (.npz member, CSV table)
}
CSV_FIELD_BYTES = 1 << 20  # one CSV cell (numbers and names are short; a 10 MB cell is hostile)
CSV_COLUMNS = 65_536  # columns of a capture CSV (a 19x27 skin has 513)


@dataclass(frozen=True)
class Limits:
    chunk_bytes: int
    message_bytes: int
    schema_bytes: int
    attachment_bytes: int
    array_bytes: int


def current() -> Limits:
    """The limits in force (looked up in the environment each time, so the CLI can set them)."""
    return _from_env(tuple(os.environ.get(name) for name, _default in _SETTINGS.values()))


@functools.lru_cache(maxsize=8)
def _from_env(_values: tuple[str | None, ...]) -> Limits:  # keyed on the variables' values: a lookup per chunk, not a parse
    return Limits(**{f"{kind}_bytes": int(_mib(kind) * MIB) for kind in _SETTINGS})


def env_name(kind: str) -> str:
    return _SETTINGS[kind][0]


def set_mib(kind: str, mib: float) -> None:
    """Set one limit for this process and the processes it starts (`--max-chunk-mib`)."""
    if not mib > 0:
        raise InvalidDataError(f"--max-{kind}-mib {mib}: must be a positive number of MiB")
    os.environ[env_name(kind)] = repr(float(mib))


def _mib(kind: str) -> float:
    name, default = _SETTINGS[kind]
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0 < value < 1 << 40:
        raise InvalidDataError(f"{name}={raw!r}: must be a positive number of MiB (default {default})")
    return value


def over(kind: str, size: int, limit: int) -> str:
    """How a record over a limit is named in a note (`where` comes first, from the caller)."""
    return (f"declares {_size(size)}, over the {_size(limit)} {kind} limit "
            f"(raise it with {env_name(kind)}" + (" or --max-chunk-mib)" if kind == "chunk" else ")"))


def _size(n: int) -> str:
    return f"{n / MIB:.0f} MiB" if n >= 10 * MIB else f"{n / MIB:.1f} MiB" if n >= MIB // 10 else f"{n} bytes"
