"""The one atomic write: whole outputs or none, never an existing file replaced unasked."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from etouch_tools.session import atomic
from etouch_tools.session.atomic import OutputExistsError


def test_a_block_that_finishes_publishes_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "a.bin"
    with atomic.atomic_open(out) as f:
        f.write(b"whole")
    assert out.read_bytes() == b"whole"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_a_block_that_raises_leaves_nothing(tmp_path):
    out = tmp_path / "a.bin"
    with pytest.raises(RuntimeError), atomic.atomic_open(out) as f:
        f.write(b"half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_an_existing_output_is_refused_and_stays_byte_identical(tmp_path):
    out = tmp_path / "a.bin"
    out.write_bytes(b"precious")
    with pytest.raises(OutputExistsError, match="exists; pass --overwrite"):
        atomic.write_bytes(out, b"new")
    assert out.read_bytes() == b"precious"
    atomic.write_bytes(out, b"new", overwrite=True)
    assert out.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_an_output_that_appears_during_the_work_is_not_clobbered(tmp_path):
    out = tmp_path / "a.bin"
    with pytest.raises(OutputExistsError), atomic.atomic_open(out) as f:
        f.write(b"late")
        out.write_bytes(b"someone else's")
    assert out.read_bytes() == b"someone else's"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_directory_outputs_hold_exactly_what_the_block_wrote(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "stale.mcap").write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        with atomic.atomic_directory(out):
            pass
    assert (out / "stale.mcap").read_bytes() == b"old"
    with atomic.atomic_directory(out, overwrite=True) as tmp:
        (tmp / "fresh.mcap").write_bytes(b"new")
    assert sorted(p.name for p in out.iterdir()) == ["fresh.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_sweep_removes_only_temporaries_of_a_killed_writer(tmp_path):
    out = tmp_path / "s[1].mcap"
    script = (
        "import os, sys\n"
        "from etouch_tools.session.atomic import atomic_open\n"
        "with atomic_open(sys.argv[1]) as f:\n"
        "    f.write(b'half'); f.flush(); os._exit(9)\n"
    )
    subprocess.run([sys.executable, "-c", script, str(out)], check=False)
    (tmp_path / "keep.mcap").write_bytes(b"x")
    (tmp_path / ".hidden-but-mine").write_bytes(b"x")
    left = [p for p in tmp_path.iterdir() if atomic.is_temp_path(p)]
    assert len(left) == 1 and left[0].name.startswith(".s[1].mcap.")
    assert atomic.sweep_temps(out) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden-but-mine", "keep.mcap"]


def test_refuses_a_directory_or_a_missing_parent(tmp_path):
    with pytest.raises(atomic.InvalidDataError, match="is a directory"):
        atomic.check_new_output(tmp_path)
    with pytest.raises(atomic.InvalidDataError, match="does not exist"):
        atomic.check_new_output(tmp_path / "no" / "x.bin")


def test_fsync_path_writes(tmp_path):
    out = tmp_path / "f.txt"
    atomic.write_text(out, "ok\n", fsync=True)
    assert out.read_text() == "ok\n"
    assert os.stat(out).st_size == 3
