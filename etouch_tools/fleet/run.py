"""`classify_many`: classify many session files on an engine chosen by argument, the library call
behind `etouch-tools classify`.

The order of a run, so that a fault costs nothing and says so in one line:

1. inputs expanded, outputs named; outputs already up to date skipped (`--skip-existing`), here,
   before any engine starts (a run with nothing to do starts none);
2. the engine started or joined (a failed connect leaves no output directory behind);
3. output directories created, then checked writable from every worker's point of view;
4. files handed out largest first, one at a time per worker; a worker that dies gives its file
   back, to be tried again (up to `work.MAX_ATTEMPTS`), and the report says so;
5. temp files of killed attempts swept; `sessions.parquet` written (`--decisions`).

Ctrl-C stops the engine and raises `InterruptedRun`, whose line counts what was finished and
what was in progress.
"""

from __future__ import annotations

import dataclasses

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from etouch_tools.classify.core import ClassifyOptions
from etouch_tools.classify.report import FileReport
from etouch_tools.config import option
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.fleet.work import (
    MAX_ATTEMPTS, RunKey, WorkerLost, check_engine_options, file_size, output_dirs, retried_note, tables_for,
)
from etouch_tools.session.atomic import sweep_temps

SKIPPED_NOTE = "output up to date: skipped"


@dataclass(frozen=True)
class FleetConfig:
    """Where and how many files are classified: `classify_many`'s defaults (and `classify`'s options)."""

    jobs: int = option(1, "Worker processes for many files.", min=1)
    engine: str = option("local", "local (a process pool, --jobs) or ray (a Ray cluster; extra [fleet]).")
    address: str | None = option(None, "With --engine ray: join this cluster (auto, HOST:PORT or ray://HOST:PORT); "
                                       "default: start a local Ray instance.")
    workers: int | None = option(None, "With --engine ray: actors (one model each); default: the cluster's CPUs.", min=1)
    skip_existing: bool = option(False, "Skip files whose output is up to date (same input size and mtime, model and "
                                        "options in its provenance).")


class InterruptedRun(EtouchError):
    """Ctrl-C during a run: finished outputs are kept, the ones in progress were not written."""

    exit_code = 130


@dataclass(frozen=True)
class RunStart:
    """What a run is about to do, once its engine is up (for a progress display)."""

    files: int  # inputs
    skipped: int  # of these, up to date (--skip-existing)
    where: str  # "this process", "2 worker processes", "2 Ray worker(s) on 1 node(s)"
    engine: str
    frames: int | None  # frames to classify (local engine: `on_progress` counts them), from the files' summaries
    log: Path | None  # where Ray's own messages go (Ray engine)


def classify_many(inputs: Sequence[Path | str], *, model, options: ClassifyOptions | None = None,
                  model_dir: Path | None = None, output: Path | str | None = None, out_dir: Path | None = None,
                  engine: str = FleetConfig.engine, jobs: int = FleetConfig.jobs, address: str | None = FleetConfig.address,
                  workers: int | None = FleetConfig.workers, skip_existing: bool = FleetConfig.skip_existing,
                  decisions: Path | None = None,
                  on_start: Callable[[RunStart], None] | None = None,
                  on_done: Callable[[FileReport], None] | None = None,
                  on_progress: Callable[[int], None] | None = None) -> list[FileReport]:
    """Classify session files (or directories of them) into NAME.etouch.mcap files; reports in
    input order. `engine` "local" (`jobs` processes on this machine) or "ray" (`workers` actors on
    the cluster at `address`, else a local Ray instance). `model` is the loaded model, `model_dir`
    where workers load it from (None: the shipped one). `on_progress` gets frame counts as files
    are classified (local engine), `on_done` every report (skipped files too)."""
    from etouch_tools.classify.batch import expand_inputs, output_paths
    from etouch_tools.outpath import output_directory

    options = options or ClassifyOptions()
    check_engine_options(engine=engine, address=address, workers=workers, jobs=jobs)
    files = expand_inputs([Path(p) for p in inputs])
    pairs = list(zip(files, output_paths(files, out=output, out_dir=out_dir)))
    new_dir = output_directory(out=output, out_dir=out_dir)
    decisions = None if decisions is None else Path(decisions)
    if decisions is not None:
        from etouch_tools.tables.writers import require_pyarrow

        require_pyarrow()  # the extra's hint before any work
    reports: list[FileReport | None] = [None] * len(pairs)
    rows: dict[int, Any] = {}
    todo: list[int] = []
    run, eng = _Scheduler(pairs, reports, rows, on_done), None
    try:
        key = RunKey(model, options) if skip_existing else None
        todo = [i for i in range(len(pairs)) if key is None or not key.up_to_date(*pairs[i])]
        if skip_existing:  # asked to bring outputs up to date: an outdated one is replaced
            options = dataclasses.replace(options, overwrite=True)
        if todo:
            eng = _start(engine, jobs=jobs, address=address, workers=workers, files=len(todo), model=model,
                         model_dir=model_dir, options=options, decisions=decisions, on_progress=on_progress)
        for d in [new_dir, decisions]:
            if d is not None:
                d.mkdir(parents=True, exist_ok=True)
        dirs = output_dirs([pairs[i] for i in todo], decisions)
        problem = (eng.check_writable(dirs) if eng else None) or _driver_check(decisions)
        if problem:
            raise InvalidDataError(problem)
        if on_start:
            frames = _frames([pairs[i][0] for i in todo]) if engine == "local" else None
            on_start(RunStart(len(pairs), len(pairs) - len(todo), eng.where if eng else "nothing to do", engine, frames,
                              eng.log_path if eng else None))
        _skipped(pairs, set(range(len(pairs))) - set(todo), run, decisions)
        if eng:
            run.run(eng, sorted(todo, key=lambda i: (-file_size(pairs[i][0]), i)))
    except KeyboardInterrupt:
        raise InterruptedRun(run.interrupted_line()) from None
    finally:
        if eng:
            eng.close()
        for i in todo:
            sweep_temps(pairs[i][1])  # temp files of attempts whose process was killed
        if decisions is not None:
            sweep_temps(decisions, inside=True, recursive=True)  # killed workers' fragments: all work is done
    if decisions is not None and rows:
        from etouch_tools.tables import write_sessions

        write_sessions(decisions, [rows[i] for i in sorted(rows)])
    return reports  # type: ignore[return-value]


def _start(engine: str, *, jobs: int, address, workers, files: int, model, model_dir, options, decisions, on_progress):
    if engine == "ray":
        from etouch_tools.fleet.ray_engine import RayEngine

        return RayEngine(address=address, workers=workers, files=files, model_dir=model_dir, options=options,
                         decisions=None if decisions is None else decisions.absolute())
    from etouch_tools.fleet.local import InlineEngine, ProcessEngine

    if min(jobs, files) <= 1:
        return InlineEngine(model, options, decisions=decisions, on_progress=on_progress)
    return ProcessEngine(min(jobs, files), model_dir=model_dir, options=options, decisions=decisions, on_progress=on_progress)


def _frames(files: list[Path]) -> int | None:
    """Frames in the files, from their summaries only (None when one has none)."""
    from etouch_tools import wellknown as wk
    from etouch_tools.session.mcap_scan import summary_topic_counts

    total = 0
    for f in files:
        try:
            counts = summary_topic_counts(f)
        except OSError:
            continue  # reported when the file's turn comes
        if counts is None:
            return None
        total += counts.get(wk.TOPIC_FRAME, 0)
    return total


def _driver_check(decisions: Path | None) -> str | None:
    """This process writes sessions.parquet: it must be able to write the decisions directory too."""
    from etouch_tools.fleet.work import probe_writable

    return None if decisions is None else probe_writable([str(decisions)])


def _skipped(pairs, skipped: set[int], run: _Scheduler, decisions: Path | None) -> None:
    """Reports for up-to-date outputs; with --decisions their session rows come from the last
    run's sessions.parquet when it has them (and their fragments are there), else from the output."""
    previous = _previous_rows(decisions) if decisions is not None and skipped else {}
    for i in sorted(skipped):
        src, dst = pairs[i]
        report = FileReport(input=str(src), output=str(dst), skipped=True, notes=[SKIPPED_NOTE])
        if decisions is not None:
            from etouch_tools.tables.writers import has_fragment

            row = previous.get(dst.name) if has_fragment(decisions, output=dst) else None
            if row is None:
                row, problem = tables_for(dst, decisions)
                if problem:
                    report.notes.append(problem)
            if row is not None:
                run.rows[i] = row
        run.finish(i, report)


def _previous_rows(decisions: Path) -> dict[str, Any]:
    from etouch_tools.tables.writers import read_sessions

    try:
        return read_sessions(decisions)
    except (EtouchError, OSError):
        return {}


class _Scheduler:
    """Hands files to an engine's workers, largest first, one at a time each; collects reports."""

    def __init__(self, pairs, reports: list[FileReport | None], rows: dict[int, Any], on_done) -> None:
        self.pairs, self.reports, self.rows, self.on_done = pairs, reports, rows, on_done
        self.pending: dict[Any, int] = {}

    def finish(self, i: int, report: FileReport) -> None:
        self.reports[i] = report
        if self.on_done:
            self.on_done(report)

    def run(self, eng, order: list[int]) -> None:
        queue, attempts, lost = deque(order), dict.fromkeys(order, 1), {}
        while queue or self.pending:
            while queue and eng.idle():
                i = queue.popleft()
                self.pending[eng.submit(*self.pairs[i])] = i
            for handle, outcome in eng.wait(list(self.pending), 1.0):
                i = self.pending.pop(handle)
                src = self.pairs[i][0]
                if isinstance(outcome, WorkerLost):
                    lost[i] = str(outcome)
                    if attempts[i] < MAX_ATTEMPTS:
                        attempts[i] += 1
                        queue.appendleft(i)  # first in line for the next free worker
                        continue
                    report, row = FileReport(input=str(src), output=None, ok=False, exit_code=1,
                                             error=f"{src}: its worker process died on all {MAX_ATTEMPTS} attempts ({outcome})"), None
                elif isinstance(outcome, BaseException):
                    first = (str(outcome).strip().splitlines() or [type(outcome).__name__])[0]
                    report, row = FileReport(input=str(src), output=None, ok=False, exit_code=1,
                                             error=f"{src}: worker failed ({first})"), None
                else:
                    report, row = outcome
                    if attempts[i] > 1:
                        report.notes.append(retried_note(attempts[i], lost[i]))
                if report.error:  # Ray's workers were given absolute paths: name files as the user did
                    report.error = report.error.replace(str(Path(src).absolute()), str(src))
                report.input, report.output = str(src), report.output and str(self.pairs[i][1])
                if row is not None:
                    self.rows[i] = row
                self.finish(i, report)

    def interrupted_line(self) -> str:
        done = sum(r is not None for r in self.reports)
        skipped = sum(r is not None and r.skipped for r in self.reports)
        left = len(self.reports) - done - len(self.pending)
        kept = f"{done} of {len(self.reports)} file(s) finished" + (f" ({skipped} skipped, up to date)" if skipped else "")
        return (f"interrupted: {kept}, their outputs kept; {len(self.pending)} in progress, not written; {left} not started "
                f"(run again with --skip-existing to go on)")
