"""The one exception hierarchy of etouch-tools.

Library code raises these; the CLI turns them into one line and an exit code.
"""

from __future__ import annotations


class EtouchError(Exception):
    """Base of every error etouch-tools raises on bad input or state."""

    exit_code = 1


class CorruptRecordingError(EtouchError):
    """A file is not MCAP, is empty, truncated or damaged."""


class SchemaMismatchError(EtouchError):
    """A file's channels do not carry the etouch message types."""


class LayoutMismatchError(EtouchError):
    """Frames do not fit the skin layout, or a layout cannot be mapped."""


class InvalidDataError(EtouchError):
    """Values that cannot be used: NaN, wrong shapes, non-monotonic times."""


class ModelError(EtouchError):
    """A model directory is missing, unreadable or inconsistent."""


class DeviceError(EtouchError):
    """A live source (socket, serial port) cannot be opened or read."""


class UsageError(EtouchError):
    """Options that cannot go together, or one that is missing: the call itself is wrong."""

    exit_code = 2
