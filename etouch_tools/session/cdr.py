"""Little-endian CDR by hand, for the messages read or written often enough that the rosbags
typestore (0.15 s to build, objects per message) shows up in classify's wall time.

`CdrWriter`/`CdrReader` give the same bytes/values as the typestore (tests compare them); the
schema text (`own_msgdef`) is built from the `.msg` file when its only non-primitive field type is
std_msgs/Header, whose ros2msg dependency text is fixed. Anything else goes through the typestore.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

CDR_LE_HEADER = b"\x00\x01\x00\x00"
# the range of each primitive written here (CDR, and MCAP's uint64 times)
RANGES = {"B": (0, 2**8 - 1), "H": (0, 2**16 - 1), "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1),
          "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}
_F32_MAX = float(np.finfo(np.float32).max)
TYPE_NAMES = {"B": "uint8", "H": "uint16", "I": "uint32", "i": "int32", "Q": "uint64", "q": "int64"}


def check_fits(name: str, value: Any, fmt: str) -> None:
    """InvalidDataError (one line naming the field) when `value` does not fit the field's type."""
    from etouch_tools.errors import InvalidDataError

    lo, hi = RANGES[fmt]
    if not lo <= value <= hi:
        raise InvalidDataError(f"{name} {value} does not fit its field ({TYPE_NAMES[fmt]}, {lo}..{hi})")


def check_stamp(name: str, stamp_ns: Any) -> None:
    """A time in ns must be >= 0 (MCAP log times are uint64) and its seconds fit builtin_interfaces/Time (int32)."""
    check_fits(f"{name} (s)", int(stamp_ns) // 1_000_000_000, "i")
    check_fits(f"{name} (ns)", int(stamp_ns), "Q")
_SEP = "=" * 80 + "\n"
# the dependency section ros2msg embeds after a message whose only nested type is std_msgs/Header
HEADER_DEPS = (f"{_SEP}MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
               f"{_SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
_PRIMITIVES = frozenset(
    "bool byte char int8 uint8 int16 uint16 int32 uint32 int64 uint64 float32 float64 string".split()
)


def own_msgdef(msg_text: str) -> str | None:
    """The full ros2msg text of a message using only primitives and std_msgs/Header; else None."""
    header = False
    for line in msg_text.splitlines():
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        base = words[0].split("[", 1)[0].split("<=", 1)[0]
        if base in ("std_msgs/Header", "Header"):
            header = True
        elif base not in _PRIMITIVES:
            return None
    return msg_text.rstrip("\n") + "\n" + (HEADER_DEPS if header else "")


class CdrWriter:
    """A CDR writer starting with the std_msgs/Header fields (stamp, frame_id)."""

    def __init__(self, stamp_ns: int, frame_id: str) -> None:
        self.out = bytearray(CDR_LE_HEADER)
        check_stamp("header.stamp", stamp_ns)
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self.out += struct.pack("<iI", sec, nanosec)
        self.string(frame_id)

    def align(self, n: int) -> CdrWriter:
        self.out += bytes(-(len(self.out) - 4) % n)  # alignment counts from after the encapsulation header
        return self

    def pack(self, fmt: str, *values: Any, align: int) -> CdrWriter:
        for code, value in zip(fmt, values):
            if code in RANGES:
                check_fits("a message field", value, code)
            elif code == "f" and abs(value) > _F32_MAX and abs(value) != float("inf"):
                from etouch_tools.errors import InvalidDataError

                raise InvalidDataError(f"a message field {value} does not fit its field (float32)")
        self.align(align).out += struct.pack("<" + fmt, *values)
        return self

    def string(self, text: str) -> CdrWriter:
        raw = text.encode() + b"\x00"
        self.pack("I", len(raw), align=4).out += raw
        return self

    def strings(self, texts: list[str]) -> CdrWriter:
        self.pack("I", len(texts), align=4)
        for text in texts:
            self.string(text)
        return self

    def f32s(self, values: np.ndarray) -> CdrWriter:
        arr = np.ascontiguousarray(values, "<f4")
        self.pack("I", len(arr), align=4).out += arr.tobytes()
        return self

    def octets(self, data: bytes) -> CdrWriter:
        self.pack("I", len(data), align=4).out += data
        return self

    def bytes(self) -> bytes:
        return bytes(self.out)


class CdrReader:
    """Reads a little-endian CDR message field by field; raises ValueError on a short or foreign buffer."""

    def __init__(self, raw: bytes | memoryview) -> None:
        self.buf = bytes(raw)
        if self.buf[:4] != CDR_LE_HEADER:
            raise ValueError("not little-endian CDR")
        self.pos = 4

    def _take(self, fmt: str, align: int) -> tuple[Any, ...]:
        self.pos += -(self.pos - 4) % align
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.buf):
            raise ValueError("message cut short")
        values = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return values

    def one(self, fmt: str) -> Any:
        return self._take(fmt, struct.calcsize(fmt))[0]

    def header(self) -> tuple[int, str]:
        sec, nanosec = self._take("iI", 4)
        return sec * 1_000_000_000 + nanosec, self.string()

    def string(self) -> str:
        (n,) = self._take("I", 4)
        if n < 1 or self.pos + n > len(self.buf) or self.buf[self.pos + n - 1] != 0:
            raise ValueError("bad string")
        text = self.buf[self.pos : self.pos + n - 1].decode()
        self.pos += n
        return text

    def strings(self) -> list[str]:
        (n,) = self._take("I", 4)
        if n > len(self.buf):
            raise ValueError("bad sequence length")
        return [self.string() for _ in range(n)]

    def f32s(self) -> tuple[float, ...]:
        (n,) = self._take("I", 4)
        return self._take(f"{n}f", 4) if n else ()
