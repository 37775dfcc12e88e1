"""`classify` on the local engine (`--jobs N`) meeting faults, as real processes: an output directory
that cannot be written, a worker process killed mid-file, Ctrl-C, and `--skip-existing` with
`--decisions` on a second run. Each fault is one line (or one note) and nothing is lost."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import interruptible, make_block, write_random_model, write_session

from etouch_tools.fleet.digest import content_digest

pytestmark = pytest.mark.slow
CLI = [sys.executable, "-m", "etouch_tools", "classify"]
TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)(?:-[0-9a-f]+\.etouch-tmp|\.tmp)$")  # a writer's temp file


def writer_pid(path: Path) -> int | None:
    """The process id in a temp file's name (`.NAME.<pid>.tmp`, or session.atomic's `.NAME.<pid>-<hex>.etouch-tmp`)."""
    m = TEMP.match(path.name)
    return int(m.group("pid")) if m else None


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sessions")
    for i, seconds in enumerate((120, 90, 60, 30)):
        write_session(d / f"s{i}.mcap", make_block(200 * seconds, seed=i))
    return d


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    return write_random_model(tmp_path_factory.mktemp("model") / "m")


@pytest.fixture(scope="module")
def reference(folder, model_dir, tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("ref")
    r = subprocess.run([*CLI, str(folder), "--out-dir", str(out), "--model", str(model_dir)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return {p.name: content_digest(p) for p in out.glob("*.etouch.mcap")}


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("error:")]


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_an_output_directory_that_cannot_be_written_is_one_line_before_any_work(folder, model_dir, tmp_path, jobs) -> None:
    out = tmp_path / "locked"
    out.mkdir()
    how = _lock(out)
    try:
        r = subprocess.run([*CLI, str(folder), "--out-dir", str(out), "--model", str(model_dir), "--jobs", jobs],
                           capture_output=True, text=True, timeout=300)
    finally:
        _unlock(out, how)
    assert r.returncode == 1
    assert len(error_lines(r.stderr)) == 1 and "not writable" in r.stderr and str(out) in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and list(out.iterdir()) == []


def test_a_killed_worker_process_is_retried_and_reported(folder, model_dir, reference, tmp_path) -> None:
    out, report = tmp_path / "out", tmp_path / "report.json"
    out.mkdir()
    proc = subprocess.Popen([*CLI, str(folder), "--out-dir", str(out), "--model", str(model_dir), "--jobs", "2",
                             "--report", str(report)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = _kill_a_writer(proc, out)
    _, stderr = proc.communicate(timeout=600)
    assert killed is not None, "no worker was caught mid-file"
    assert proc.returncode == 0, stderr
    assert {p.name: content_digest(p) for p in out.glob("*.etouch.mcap")} == reference  # every file, the killed one again
    assert not [p for p in out.iterdir() if writer_pid(p)]
    retried = [r for r in json.loads(report.read_text()) if any(n.startswith("retried:") for n in r["notes"])]
    assert [Path(r["output"]).name for r in retried] == [killed]
    assert "killed by SIGKILL" in retried[0]["notes"][-1]
    warned = [ln for ln in stderr.splitlines() if "retried:" in ln]
    assert len(warned) == 1 and killed.removesuffix(".etouch.mcap") in warned[0] and warned[0].startswith("warning:")


def test_ctrl_c_says_what_was_finished_and_what_was_in_progress(folder, model_dir, tmp_path) -> None:
    # On a loaded machine the work can outrun the signal (everything finished, or nothing left in
    # progress); then the race, not the code, decided, and the run is repeated (each attempt's
    # message and files are still checked).
    outcomes = []
    for attempt in range(5):
        out = tmp_path / f"out{attempt}"
        out.mkdir()
        returncode, stderr = _interrupt_when_writing(folder, model_dir, out)
        outcomes.append((returncode, error_lines(stderr)))
        if returncode == 0:  # all four finished before the signal arrived
            continue
        assert returncode == 130, stderr
        lines = error_lines(stderr)
        assert len(lines) == 1 and "Traceback" not in stderr, stderr
        m = re.search(r"interrupted: (\d+) of 4 file\(s\) finished, their outputs kept; (\d+) in progress, not written; "
                      r"(\d+) not started", lines[0])
        assert m, lines[0]
        finished, in_progress, left = map(int, m.groups())
        assert finished + in_progress + left == 4
        assert len(list(out.glob("*.etouch.mcap"))) == finished
        assert [p.name for p in out.iterdir() if not p.name.endswith(".etouch.mcap")] == []  # no temp file left
        if in_progress >= 1:
            return
    pytest.fail(f"in 5 attempts the signal never met a file in progress: {outcomes}")


def _interrupt_when_writing(folder: Path, model_dir: Path, out: Path) -> tuple[int, str]:
    """Run classify --jobs 2 and send SIGINT once a worker has a temp file open; (exit code, stderr)."""
    proc = subprocess.Popen([*CLI, str(folder), "--out-dir", str(out), "--model", str(model_dir), "--jobs", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=interruptible)
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline and not [p for p in out.iterdir() if writer_pid(p)]:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)  # as Ctrl-C in a terminal, to the command (its workers ignore it)
    _, stderr = proc.communicate(timeout=120)
    return proc.returncode, stderr


def test_skip_existing_with_decisions_keeps_the_rows_without_reading_the_outputs(folder, model_dir, tmp_path) -> None:
    """The second run takes each skipped file's session row from the first run's sessions.parquet
    (a marked row comes back marked), shows the files as skipped, and rewrites no output."""
    import duckdb

    out, dec = tmp_path / "out", tmp_path / "dec"
    args = [*CLI, str(folder), "--out-dir", str(out), "--model", str(model_dir), "--decisions", str(dec), "--skip-existing"]
    first = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    sessions = dec / "sessions.parquet"
    duckdb.sql(f"COPY (SELECT * REPLACE ('marked' AS labels) FROM '{sessions}') TO '{tmp_path / 'marked.parquet'}' (FORMAT parquet)")
    shutil.move(tmp_path / "marked.parquet", sessions)
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    second = subprocess.run(args, capture_output=True, text=True, timeout=600, env={**os.environ, "COLUMNS": "200"})
    assert second.returncode == 0, second.stderr
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    rows = duckdb.sql(f"SELECT labels, decisions FROM '{sessions}'").fetchall()
    assert len(rows) == 4 and {labels for labels, _ in rows} == {"marked"} and all(n > 0 for _, n in rows)
    assert "4 of 4 file(s) skipped" in second.stderr
    table = [ln for ln in second.stdout.splitlines() if ln.startswith("s") and ".etouch.mcap" in ln]
    assert len(table) == 4 and all(ln.split()[-1] == "skipped" and "0.0" not in ln for ln in table), second.stdout


def _kill_a_writer(proc: subprocess.Popen, out: Path) -> str | None:
    """SIGKILL the worker process writing a file right now (its pid is in the temp file's name)."""
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline:
        for p in out.iterdir():
            pid = writer_pid(p)
            if pid and pid != proc.pid:
                try:
                    os.kill(pid, signal.SIGKILL)
                    return TEMP.match(p.name).group("name")
                except ProcessLookupError:
                    continue  # that attempt just finished
        time.sleep(0.005)
    return None


def _lock(d: Path) -> str:
    """Make `d` unwritable: chmod for a normal user; root ignores modes, so the immutable flag."""
    if os.geteuid() != 0:
        d.chmod(0o500)
        return "chmod"
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(d)]).returncode != 0:
        pytest.fail("running as root without chattr +i: cannot make a directory unwritable")
    return "chattr"


def _unlock(d: Path, how: str) -> None:
    if how == "chmod":
        d.chmod(0o700)
    else:
        subprocess.run(["chattr", "-i", str(d)], check=True)
