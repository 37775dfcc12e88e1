"""The live fan-out: one recording, many consumers, none of which can hold it up.

The recorder writes every frame into the session file itself (the file is the record; it never
waits for anyone) and then hands the frames to the `FanOut`. The fan-out gives every other
consumer, a `Sink`, its own thread behind a bounded queue:

- a slow sink lets its queue fill; then its items are skipped and counted (`lossless` sinks, whose
  output goes into the file, are disabled with one warning instead, so they never write a partial
  stream); the recorder's thread only ever puts into queues without waiting;
- a failing sink (any exception) is disabled with one warning; the others and the recording go on.

Sinks see two kinds of items: blocks of frames (`LiveFrames`) and, from the live classifier,
decisions (`app.classifier.Decision`). The simulator run with `--fast` has no device waiting on
the recorder, so there (`wait_when_full_s` > 0) a full queue makes the producer wait instead.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from etouch_tools.record.parts import PartWriter
from etouch_tools.session.model import FrameBlock, SkinLayout

log = logging.getLogger(__name__)

QUEUE_ITEMS = 1024  # about 5 s of 200-Hz frames arriving one by one, more in larger blocks
MERGE_BLOCKS = 512  # at most this many waiting blocks are merged into one call
FINISH_TIMEOUT_S = 30.0  # a sink still busy this long after the stream ended is abandoned
_STOP = object()


@dataclass(frozen=True)
class LiveFrames:
    """Frames as written into the session, with their arrival times (None for the simulator)."""

    block: FrameBlock
    received_mono_ns: np.ndarray | None  # CLOCK_MONOTONIC ns when each frame's packet arrived
    first_index: int  # index of block[0] among the session's frames


def merge_frames(parts: list[LiveFrames]) -> LiveFrames:
    """Consecutive blocks as one (they follow each other in the session)."""
    arrivals = [p.received_mono_ns for p in parts]
    return LiveFrames(FrameBlock.concat([p.block for p in parts]),
                      None if any(a is None for a in arrivals) else np.concatenate([a for a in arrivals if a is not None]), parts[0].first_index)


class Sink:
    """One live consumer. Override what it needs; each method runs on the sink's own thread,
    in the order the recording produced the items. `summary()` is read after `close()`."""

    name = "sink"  # prefix of its summary keys
    option = "--view"  # how the user asked for it, for the one warning line
    wants_frames = True
    wants_decisions = False
    lossless = False  # True: skipping an item would make the output wrong (disable instead)
    # True: called on the producer's thread, no queue between (for a sink that cannot block, such
    # as the command sender on its non-blocking link: one thread hand-off less between touch and answer)
    inline = False

    def start(self, layout: SkinLayout) -> None:
        """The session's layout, before its first frames."""

    def frames(self, frames: LiveFrames) -> None:
        """A block of frames, already in the file."""

    def decision(self, decision: Any) -> None:
        """One decision of the live classifier."""

    def finish(self) -> None:
        """The stream ended (no more items); last words now."""

    def close(self) -> None:
        """Release what the sink holds (sockets, viewers); called once, after finish."""

    def summary(self) -> dict[str, Any]:
        return {}


class _Runner:
    """What both ways of running a sink share: its first failure disables it, said once."""

    def __init__(self, sink: Sink) -> None:
        self.sink = sink
        self.skipped = 0
        self.failed: str | None = None

    def _fail(self, reason: str) -> None:
        if self.failed is None:
            self.failed = reason
            log.warning("%s stopped (%s); the recording goes on without it", self.sink.option, reason)


class _Inline(_Runner):
    """A sink that cannot block, called where its item is produced; an error disables it."""

    def put(self, kind: str, item: Any) -> None:
        if self.failed:
            return
        try:
            getattr(self.sink, kind)(item)
        except Exception as exc:  # noqa: BLE001 - a sink never stops the recording
            self._fail(f"{type(exc).__name__}: {exc}")

    def finish(self, timeout_s: float) -> None:
        if self.failed:
            return
        try:
            self.sink.finish()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"{type(exc).__name__}: {exc}")

    def stop(self, timeout_s: float) -> None:
        try:
            self.sink.close()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"closing: {type(exc).__name__}: {exc}")


class _Worker(_Runner):
    """One sink on its own thread."""

    def __init__(self, sink: Sink, *, wait_when_full_s: float) -> None:
        super().__init__(sink)
        self.wait_when_full_s = wait_when_full_s
        self.queue: queue.Queue = queue.Queue(maxsize=QUEUE_ITEMS)
        self._held: tuple[Any, Any] | None = None  # taken from the queue while merging, not yet handled
        self.thread = threading.Thread(target=self._run, name=f"etouch-sink-{sink.name}", daemon=True)
        self.thread.start()

    def put(self, kind: str, item: Any) -> None:
        if self.failed:
            return
        try:
            if self.wait_when_full_s > 0:
                self.queue.put((kind, item), timeout=self.wait_when_full_s)
            else:
                self.queue.put_nowait((kind, item))
        except queue.Full:
            if self.sink.lossless:
                self._fail(f"fell {QUEUE_ITEMS} items behind the recording")
            else:
                self.skipped += 1

    def finish(self, timeout_s: float) -> None:
        """Tell the sink the stream ended and wait (bounded) until it is done with everything."""
        done = threading.Event()
        if self.failed:
            return
        try:
            self.queue.put(("finish", done), timeout=timeout_s)
        except queue.Full:
            self._fail("did not keep up; abandoned at the end")
            return
        if not done.wait(timeout_s):
            self._fail(f"still busy {timeout_s:g} s after the end; abandoned")

    def _next(self) -> tuple[Any, Any]:
        """The next item; consecutive blocks of frames waiting in the queue come merged into one,
        so a sink that fell behind catches up in one call instead of paying per block."""
        if self._held is not None:
            item, self._held = self._held, None
            return item
        kind, item = self.queue.get()
        if kind != "frames":
            return kind, item
        parts = [item]
        while len(parts) < MERGE_BLOCKS:
            try:
                nxt = self.queue.get_nowait()
            except queue.Empty:
                break
            if nxt[0] != "frames":
                self._held = nxt
                break
            parts.append(nxt[1])
        return kind, parts[0] if len(parts) == 1 else merge_frames(parts)

    def _run(self) -> None:
        while True:
            kind, item = self._next()
            if kind is _STOP:
                break
            if self.failed:
                if kind == "finish":
                    item.set()
                continue
            try:
                if kind == "finish":
                    try:
                        self.sink.finish()
                    finally:
                        item.set()
                else:
                    getattr(self.sink, kind)(item)
            except Exception as exc:  # noqa: BLE001 - a sink never stops the recording
                self._fail(f"{type(exc).__name__}: {exc}")
        try:
            self.sink.close()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"closing: {type(exc).__name__}: {exc}")

    def stop(self, timeout_s: float) -> None:
        try:
            self.queue.put((_STOP, None), timeout=timeout_s)
        except queue.Full:
            self._fail("did not keep up; abandoned at the end")
            return
        self.thread.join(timeout=timeout_s)
        if self.thread.is_alive():
            self._fail(f"still busy {timeout_s:g} s after the end; abandoned")


class FanOut:
    """The recorder's `LiveTap`: frames and decisions to every sink, each on its own thread.

    `part_hooks` run on the recorder's thread when a part opens (they write metadata such as the
    classifier's provenance into it, and must be quick). Sinks post into the file with `post`.
    """

    def __init__(self, sinks: Sequence[Sink] = (), *, wait_when_full_s: float = 0.0) -> None:
        self.sinks: list[Sink] = []
        self.part_hooks: list[Any] = []
        self.parts: PartWriter | None = None
        self.wait_when_full_s = wait_when_full_s
        self._workers: list[_Worker | _Inline] = []
        self.attach(list(sinks))
        self._frames_seen = 0
        self._started = False
        self._closed = False

    def attach(self, sinks: Sequence[Sink]) -> None:
        """Add sinks (before the recording starts), each on a thread of its own."""
        self.sinks += list(sinks)
        self._workers += [_Inline(s) if s.inline else _Worker(s, wait_when_full_s=self.wait_when_full_s) for s in sinks]

    # -- the recorder's side (LiveTap) --------------------------------------------------------------

    def part_open(self, parts: PartWriter) -> None:
        self.parts = parts
        if not self._started:
            self._started = True
            self._put("start", parts.layout, lambda w: True)
        for hook in self.part_hooks:
            try:
                hook(parts)
            except Exception as exc:  # noqa: BLE001 - metadata of a consumer never stops the recording
                log.warning("writing live metadata failed (%s: %s); the recording goes on", type(exc).__name__, exc)

    def frames(self, block: FrameBlock, *, received_mono_ns: np.ndarray | None) -> None:
        item = LiveFrames(block, received_mono_ns, self._frames_seen)
        self._frames_seen += len(block)
        self._put("frames", item, lambda w: w.sink.wants_frames)

    def finish(self) -> None:
        """The stream ended: every sink finishes (in the order given, so a producer such as the
        classifier posts its tail before its consumers are told), bounded in time."""
        for worker in self._workers:
            worker.finish(FINISH_TIMEOUT_S)

    # -- the producers' side -------------------------------------------------------------------------

    def decision(self, decision: Any) -> None:
        """From the live classifier's thread: one decision to every sink that wants them."""
        self._put("decision", decision, lambda w: w.sink.wants_decisions)

    def post(self, topic: str, data: bytes, *, log_time_ns: int) -> None:
        """A message for the session file (written by the recorder's thread)."""
        if self.parts is not None:
            self.parts.post(topic, data, log_time_ns=log_time_ns)

    # -- the end ---------------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop every sink (after `finish`, or at once when the recording never started)."""
        if self._closed:
            return
        self._closed = True
        for worker in self._workers:
            worker.stop(FINISH_TIMEOUT_S)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for worker in self._workers:
            out.update(worker.sink.summary())
            if worker.skipped:
                out[f"{worker.sink.name}_items_skipped"] = worker.skipped
            if worker.failed:
                out[f"{worker.sink.name}_error"] = worker.failed
        return out

    def _put(self, kind: str, item: Any, wanted: Any) -> None:
        for worker in self._workers:
            if wanted(worker):
                worker.put(kind, item)
