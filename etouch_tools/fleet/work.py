"""One file's work, the same on every engine (`process_file`), and what a run decides before and
after it: which outputs are up to date (`RunKey`), whether the output directories can be
written, and the clean-up after killed attempts (their temp files).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any

from etouch_tools import jsonio
from etouch_tools import wellknown as wk
from etouch_tools.classify.core import ClassifyOptions, plan, safe_classify
from etouch_tools.classify.provenance import encode, identity
from etouch_tools.classify.report import FileReport
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.notes import FILE, Note
from etouch_tools.session.atomic import sweep_temps

MAX_ATTEMPTS = 3  # per file, when its worker process dies (killed, out of memory, node lost)


class WorkerLost(Exception):
    """The worker process holding a file died (killed, out of memory, node lost): the file goes
    back to the run, up to MAX_ATTEMPTS attempts."""


def check_engine_options(*, engine: str, address: str | None, workers: int | None, jobs: int) -> None:
    if engine not in ("local", "ray"):
        raise InvalidDataError(f"--engine must be local or ray, not {engine!r}")
    if engine == "local" and (address is not None or workers is not None):
        raise InvalidDataError("--address and --workers need --engine ray")
    if engine == "ray" and jobs != 1:
        raise InvalidDataError("--jobs is for --engine local; with --engine ray use --workers N")


class RunKey:
    """What makes an output up to date for this run: the provenance `classify` would write for
    the same input (`classify.provenance.identity`), resolved once per run (model, options and
    behaviour map); only the input's size and mtime are read per file."""

    def __init__(self, model, options: ClassifyOptions) -> None:
        from etouch_tools.classify.behaviour import BehaviourGenerator

        table = BehaviourGenerator(options.behaviour, class_names=model.class_names, behaviour_map=options.behaviour_map).table_json()
        self._wanted = _normalised(identity(model, plan(model, options), options, behaviour_table=table))

    def up_to_date(self, src: Path, dst: Path) -> bool:
        """True when `dst` is a whole classified file whose provenance names this input (size and
        mtime), model and options. A key missing from the provenance means "not up to date"."""
        if not dst.is_file() or not src.is_file():
            return False
        from etouch_tools.session.reader import SessionReader

        try:
            with SessionReader(dst) as reader:
                if reader.truncated:
                    return False
                found = reader.metadata().get(wk.METADATA_PROVENANCE, {})
        except (EtouchError, OSError):
            return False
        st = src.stat()
        wanted = {**self._wanted, "input_size_bytes": st.st_size, "input_mtime_ns": st.st_mtime_ns}
        return all(key in found and _decoded(found[key]) == value for key, value in wanted.items())


def _normalised(values: dict[str, Any]) -> dict[str, Any]:
    """As a provenance record stores and `_decoded` reads them back (tuples become lists, ...)."""
    return {k: _decoded(v) for k, v in encode(values).items()}


def _decoded(value: str) -> Any:
    """A provenance value decoded; text that is no JSON within the limits (a file from elsewhere
    may hold anything) stays text, so it just does not match and the file is classified again."""
    try:
        return jsonio.loads(value, where="provenance")
    except InvalidDataError:
        return value


def up_to_date(src: Path, dst: Path, model, options: ClassifyOptions) -> bool:
    """`RunKey(model, options).up_to_date(src, dst)`, for one file."""
    return RunKey(model, options).up_to_date(Path(src), Path(dst))


def process_file(src: Path, dst: Path, model, options: ClassifyOptions, *, decisions: Path | None = None,
                 progress=None) -> tuple[FileReport, Any]:
    """Classify one file, then write its decisions fragment: (report, session row or None).
    Runs in the worker; the same on every engine."""
    src, dst = Path(src), Path(dst)
    sweep_temps(dst)  # an earlier attempt whose process was killed: session/atomic's one sweep
    report = safe_classify(src, dst, model, options, progress=progress)
    row = None
    if decisions is not None and report.ok:
        row, problem = tables_for(dst, decisions)
        if problem:
            report.notes.append(problem)
    return report, row


def tables_for(dst: Path, decisions: Path) -> tuple[Any, str | None]:
    """Write the decisions fragment of one classified file; (its session row, problem or None)."""
    from etouch_tools.tables import session_tables, write_fragment

    try:
        table, row = session_tables(dst)
        write_fragment(decisions, table, output=dst)
        return row, None
    except (EtouchError, OSError) as exc:
        return None, Note(f"{dst}: decisions not written ({exc})", kind=FILE)


def retried_note(attempts: int, reason: str) -> str:
    return Note(f"retried: its worker process died {attempts - 1} time(s) on it ({reason}); classified on attempt {attempts}",
                kind=FILE)


def probe_writable(dirs: list[str]) -> str | None:
    """None when a file can be created in every directory, else one line naming the first that fails."""
    from etouch_tools.session.atomic import temp_path

    for d in dirs:
        probe = temp_path(Path(d) / "etouch-probe")  # the one temp rule: a killed run's probe is swept
        try:
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            return f"{d}: output directory not writable from {socket.gethostname()} ({exc.strerror or exc})"
    return None


def output_dirs(pairs: list[tuple[Path, Path]], decisions: Path | None) -> list[str]:
    dirs = {str(Path(dst).parent) for _, dst in pairs}
    if decisions is not None:
        dirs.add(str(decisions))
    return sorted(dirs)


def file_size(path: Path) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0  # fails fast in its worker, with its own line
