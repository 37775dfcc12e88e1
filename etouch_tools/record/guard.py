"""What a live frame must be before the recorder takes it: from the device, plausible, and in step
with the frames before it (docs/live-recording.md, "Threat model").

The wire format's CRC only tells a damaged packet from a whole one; anybody who can reach the
port can send a whole one. So, frame by frame:

- **Bounds.** Sequence and device time below 2^62, the nominal rate in [0, 100 kHz], pressure in
  [-10^3, 10^5] kPa, temperature in [-100, 500] degC, electrostatic in [-10^3, 10^3], all finite.
- **Lock-on.** Without `--layout` the layout, and without `?from=HOST` the sender, are taken from
  the first `CONFIRM_FRAMES` frames of one sender that agree (same shape, each in step with the
  previous one); a lone datagram of another shape or host before the device starts fixes
  nothing. The sender's host is then pinned: datagrams from other hosts are counted, not read.
- **In step.** A frame continues the current run when its sequence is within `STEP_FRAMES` of the
  newest frame's and its device time matches the sequence step (a quarter of a period per
  frame + 200 ms, or 1 s a frame when the rate is unknown). Anything else (a sequence 2^60, a
  device time 2^50 us, a jump back) is a candidate run: `CONFIRM_FRAMES` frames in step with one
  another confirm it (the device restarted, paused or lost a burst); a frame of the current run
  discards it. Discarded frames are counted as bad ("implausible jump"); they are never written
  and never end the recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from etouch_tools.record.wire import WireFrame

CONFIRM_FRAMES = 4  # frames of one sender that must agree: lock-on, and a confirmed jump
STEP_FRAMES = 64  # a sequence within this of the newest frame's continues the run (reordering, small losses)
MAX_DROP_GAP = 1 << 16  # a confirmed forward jump up to this counts as lost frames; beyond it, a new run
MAX_GROUPS = 16  # senders/shapes held at once before lock-on (a flood evicts the oldest)
TIME_SLACK_US = 200_000
UNKNOWN_RATE_PERIOD_US = 1_000_000
MAX_COUNTER = 1 << 62
MAX_RATE_HZ = 100_000.0
PRESSURE_KPA = (-1e3, 1e5)
TEMPERATURE_C = (-100.0, 500.0)
ELECTROSTATIC = (-1e3, 1e3)
FAST_LO, FAST_HI = -100.0, 500.0  # inside every bound above: a frame all within them needs no other check

Key = tuple[int, int, int, int]


@dataclass
class Offered:
    """A frame with its sender and arrival (what the guard holds and hands back)."""

    frame: WireFrame
    sender: str  # the host it came from ("" for a serial port)
    item: object  # the caller's own record of the arrival, handed back untouched


def static_problem(frame: WireFrame) -> str | None:
    """Why a frame is unusable on its own (None: it may be), as a malformed-reason key."""
    if not (0 <= frame.sequence < MAX_COUNTER and 0 <= frame.device_time_us < MAX_COUNTER):
        return "implausible counter"
    if not 0 <= frame.sample_rate_hz <= MAX_RATE_HZ:  # NaN fails too
        return "implausible rate"
    flat = frame.values
    if flat is not None and flat.size and FAST_LO <= flat.min() and flat.max() <= FAST_HI:
        return None  # every value within the narrowest bounds (a NaN fails the comparison): two reductions
    values = ((frame.pressure_kpa, PRESSURE_KPA), (frame.temperature_c, TEMPERATURE_C), (frame.electrostatic, ELECTROSTATIC))
    if not all(np.isfinite(v).all() for v, _ in values):
        return "non-finite values"
    if not all(v.size == 0 or (lo <= v.min() and v.max() <= hi) for v, (lo, hi) in values):
        return "implausible values"
    return None


def in_step(ref: WireFrame, frame: WireFrame) -> bool:
    """Whether `frame` plausibly follows (or, reordered, precedes) `ref` from the same device run."""
    dseq = frame.sequence - ref.sequence
    if abs(dseq) > STEP_FRAMES:
        return False
    dt_us = frame.device_time_us - ref.device_time_us
    rate = ref.sample_rate_hz if ref.sample_rate_hz > 0 else frame.sample_rate_hz
    if rate > 0:
        period_us = 1e6 / rate
        return abs(dt_us - dseq * period_us) <= 0.25 * abs(dseq) * period_us + TIME_SLACK_US
    return abs(dt_us) <= abs(dseq) * UNKNOWN_RATE_PERIOD_US + TIME_SLACK_US and dt_us * dseq >= -TIME_SLACK_US


@dataclass
class FrameGuard:
    """Frames in (`offer`), the ones to record out, with a reason for each one refused."""

    layout_key: Key | None = None  # fixed by --layout, or by lock-on
    pinned: str | None = None  # the sender's host: fixed by ?from=, or by lock-on
    notes: list[str] = field(default_factory=list)  # for the console: who was pinned
    new_run: bool = False  # set when a confirmed jump begins a new device run (the caller resets)
    confirmed_jumps: int = 0
    _ref: WireFrame | None = None  # the newest frame (by sequence) of the current run
    _groups: dict[tuple[str, Key], list[Offered]] = field(default_factory=dict)
    _candidate: list[Offered] = field(default_factory=list)

    @property
    def locked(self) -> bool:
        return self._ref is not None

    def offer(self, offered: Offered) -> tuple[list[Offered], list[str]]:
        """(frames to record now, in order; reasons of frames refused now)."""
        frame = offered.frame
        problem = static_problem(frame)
        if problem is None and self.pinned is not None and offered.sender != self.pinned:
            problem = "foreign sender"
        if problem is None and self.layout_key is not None and frame.shape_key != self.layout_key:
            problem = "layout mismatch"
        if problem is not None:
            return [], [problem]
        if self._ref is None:
            return self._lock_on(offered)
        return self._continue(offered)

    def finish(self) -> list[str]:
        """Reasons for the frames still held when the recording ends (never confirmed)."""
        held = len(self._candidate) + sum(len(g) for g in self._groups.values())
        self._candidate, self._groups = [], {}
        return ["unconfirmed frames"] * held

    def _lock_on(self, offered: Offered) -> tuple[list[Offered], list[str]]:
        key = (offered.sender, offered.frame.shape_key)
        refused: list[str] = []
        group = self._groups.pop(key, [])
        if group and not in_step(max(group, key=lambda o: o.frame.sequence).frame, offered.frame):
            refused += ["unconfirmed frames"] * len(group)
            group = []
        group.append(offered)
        self._groups[key] = group  # re-inserted: the dict's order is the groups' recency
        if len(self._groups) > MAX_GROUPS:
            oldest = next(iter(self._groups))
            refused += ["unconfirmed frames"] * len(self._groups.pop(oldest))
        if len(group) < CONFIRM_FRAMES:
            return [], refused
        del self._groups[key]
        refused += ["unconfirmed frames"] * sum(len(g) for g in self._groups.values())
        self._groups = {}
        if self.pinned is None and offered.sender:
            self.pinned = offered.sender
            self.notes.append(f"frames accepted from {offered.sender} only: the first sender whose frames agreed "
                              f"(name it with ?from=HOST to be sure)")
        self.layout_key = offered.frame.shape_key
        self._ref = max(group, key=lambda o: o.frame.sequence).frame
        return group, refused

    def _continue(self, offered: Offered) -> tuple[list[Offered], list[str]]:
        frame = offered.frame
        assert self._ref is not None
        if in_step(self._ref, frame):
            refused = ["implausible jump"] * len(self._candidate)
            self._candidate = []
            if frame.sequence > self._ref.sequence:
                self._ref = frame
            return [offered], refused
        refused = []
        if self._candidate and not in_step(self._candidate[-1].frame, frame):
            refused = ["implausible jump"] * len(self._candidate)
            self._candidate = []
        self._candidate.append(offered)
        if len(self._candidate) < CONFIRM_FRAMES:
            return [], refused
        run, self._candidate = sorted(self._candidate, key=lambda o: o.frame.sequence), []
        lowest = run[0].frame.sequence
        self.new_run = not (self._ref.sequence < lowest <= self._ref.sequence + MAX_DROP_GAP)
        self.confirmed_jumps += 1
        self._ref = run[-1].frame
        return run, refused
