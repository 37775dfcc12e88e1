"""The local engine (`--jobs N`): this process (`jobs 1`), or N worker processes on this machine.

Each worker process loads the model once and classifies one file at a time (`work.process_file`,
the same call Ray's actors make), sending its frame progress and then its result over its own
pipe. A worker that dies is replaced, and its file goes back to the run (`run._Scheduler`).
Workers ignore Ctrl-C: the run handles it and ends them.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import threading
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any

from etouch_tools.classify.core import ClassifyOptions
from etouch_tools.fleet.work import WorkerLost, probe_writable, process_file
from etouch_tools.threads import one_thread


class InlineEngine:
    """`--jobs 1`: every file in this process, one after the other."""

    where = "this process"
    log_path = None

    def __init__(self, model, options: ClassifyOptions, *, decisions: Path | None, on_progress=None) -> None:
        self.model, self.options, self.decisions, self.on_progress = model, options, decisions, on_progress
        self._todo: dict[int, tuple[Path, Path]] = {}

    def check_writable(self, dirs: list[str]) -> str | None:
        return probe_writable(dirs)

    def idle(self) -> int:
        return 1 - len(self._todo)

    def submit(self, src: Path, dst: Path) -> int:
        handle = len(self._todo)
        self._todo[handle] = (src, dst)
        return handle

    def wait(self, handles: list[int], timeout_s: float) -> list[tuple[int, Any]]:
        handle = handles[0]
        src, dst = self._todo.pop(handle)
        return [(handle, process_file(src, dst, self.model, self.options, decisions=self.decisions,
                                      progress=self.on_progress))]

    def close(self) -> None:
        pass


class _Worker:
    def __init__(self, ctx: Any, args: tuple) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child, *args), daemon=True)
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None  # inherited: Ctrl-C is the run's
        try:
            self.process.start()
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
        child.close()


class ProcessEngine:
    """`--jobs N`: N worker processes (spawned: no fork of a process holding threads)."""

    log_path = None

    def __init__(self, jobs: int, *, model_dir: Path | None, options: ClassifyOptions, decisions: Path | None,
                 on_progress=None) -> None:
        one_thread()  # the workers inherit the environment: one thread each, the workers are the parallelism
        self._ctx = mp.get_context("spawn")
        self._args = (None if model_dir is None else str(model_dir), options, None if decisions is None else str(decisions))
        self.on_progress = on_progress
        self.where = f"{jobs} worker processes"
        self._idle = [_Worker(self._ctx, self._args) for _ in range(jobs)]
        self._busy: dict[int, _Worker] = {}
        self._next = 0

    def check_writable(self, dirs: list[str]) -> str | None:
        return probe_writable(dirs)  # the workers run on this machine: they see what this process sees

    def idle(self) -> int:
        return len(self._idle)

    def submit(self, src: Path, dst: Path) -> int:
        worker, handle = self._idle.pop(), self._next
        self._next += 1
        worker.conn.send((str(src), str(dst)))
        self._busy[handle] = worker
        return handle

    def wait(self, handles: list[int], timeout_s: float) -> list[tuple[int, Any]]:
        workers = [self._busy[h] for h in handles]
        wait_ready([w.conn for w in workers] + [w.process.sentinel for w in workers], timeout_s)
        out = []
        for handle, worker in zip(handles, workers):
            outcome = self._read(worker)
            if outcome is None:
                continue  # still working (progress only)
            del self._busy[handle]
            if isinstance(outcome, WorkerLost):
                worker.conn.close()
                worker = _Worker(self._ctx, self._args)  # a fresh process takes its place
            self._idle.append(worker)
            out.append((handle, outcome))
        return out

    def _read(self, worker: _Worker) -> Any:
        """The worker's result, WorkerLost when it died, or None while it works."""
        try:
            while worker.conn.poll():
                kind, value = worker.conn.recv()
                if kind != "frames":
                    return value
                if self.on_progress:
                    self.on_progress(value)
        except (EOFError, OSError):
            pass
        if worker.process.is_alive():
            return None
        worker.process.join()
        code = worker.process.exitcode
        how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        return WorkerLost(f"worker process {worker.process.pid} {how}")

    def close(self) -> None:
        """Idle workers are told to stop; busy ones (an interrupted run) are ended."""
        for worker in self._idle:
            with contextlib.suppress(OSError):
                worker.conn.send(None)
        for worker in self._busy.values():
            worker.process.terminate()
        for worker in [*self._idle, *self._busy.values()]:
            worker.process.join(timeout=10)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()


def _worker_main(conn: Any, model_dir: str | None, options: ClassifyOptions, decisions: str | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (already ignored from birth when started from the main thread)
    one_thread()
    from etouch_tools.snn import load_model  # numpy inference: no torch in the workers

    model = load_model(model_dir)
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        src, dst = job
        result: Any  # (report, decisions) or the exception the file raised
        try:
            result = process_file(Path(src), Path(dst), model, options, decisions=None if decisions is None else Path(decisions),
                                  progress=lambda n: conn.send(("frames", n)))
        except Exception as exc:  # noqa: BLE001 - a bug in one file's work fails that file, not the worker
            result = exc
        conn.send(("done", result))
