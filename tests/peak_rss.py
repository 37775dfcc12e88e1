"""The peak RSS of a CLI child, measured in the child: /proc/self/status VmHWM at its exit.

Not getrusage: on Linux a forked child's ru_maxrss starts at its parent's RSS (the high-water mark
of the copied address space is kept across exec), so under a test runner that has grown to 1 GB
every child would report at least 1 GB whatever it did itself. VmHWM belongs to the address space
the child's exec made."""

from __future__ import annotations

import sys

# python -c RUNNER ARGS... runs `etouch-tools ARGS...` and prints one `peak-rss-kib N` line last on stderr
RUNNER = """
import runpy, sys
sys.argv = ["etouch-tools", *sys.argv[1:]]
try:
    runpy.run_module("etouch_tools", run_name="__main__")
finally:
    with open("/proc/self/status") as f:
        hwm = next(line.split()[1] for line in f if line.startswith("VmHWM:"))
    print(f"peak-rss-kib {hwm}", file=sys.stderr)
"""
CLI = [sys.executable, "-c", RUNNER]


def split_peak(stderr: str) -> tuple[str, float]:
    """(stderr without the peak line, peak RSS in MiB; inf when the child died before printing it)."""
    lines = stderr.splitlines(keepends=True)
    peaks = [int(line.split()[1]) for line in lines if line.startswith("peak-rss-kib ")]
    rest = "".join(line for line in lines if not line.startswith("peak-rss-kib "))
    return rest, (peaks[-1] / 1024 if peaks else float("inf"))
