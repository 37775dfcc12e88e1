"""The one sweep of session/atomic: a target's temporaries beside it, or every temporary inside a
folder (a scratch folder too), and nothing a user named. Outputs that were written their own way
(study JSON and figures) now leave only the one kind of temporary, and none on success."""

from __future__ import annotations

import json
import os

import pytest

from etouch_tools.session import atomic


def test_sweep_inside_a_folder_takes_temporaries_at_any_depth_and_nothing_else(tmp_path):
    deep = tmp_path / "date=2026-01-01"
    deep.mkdir()
    files = [atomic.temp_path(deep / "a.parquet"), atomic.temp_path(tmp_path / "b.csv")]
    for f in files:
        f.write_bytes(b"half")
    scratch = atomic.scratch_dir("bag", parent=tmp_path)  # a folder: swept whole
    (scratch / "x.mcap").write_bytes(b"x")
    for keep in (deep / "a.parquet", tmp_path / ".hidden", tmp_path / "b.tmp"):
        keep.write_bytes(b"kept")
    assert atomic.sweep_temps(tmp_path, inside=True) == 2  # top level: b.csv's temp and the scratch folder
    assert atomic.sweep_temps(tmp_path, inside=True, recursive=True) == 1
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == [
        ".hidden", "b.tmp", "date=2026-01-01", "date=2026-01-01/a.parquet"]


def test_a_scratch_folder_is_named_by_the_one_rule(tmp_path):
    scratch = atomic.scratch_dir("in.bag", parent=tmp_path)
    assert scratch.is_dir() and atomic.is_temp_path(scratch) and scratch.name.startswith(f".in.bag.{os.getpid()}-")
    assert atomic.sweep_temps(tmp_path / "in.bag") == 1 and not scratch.exists()


def test_study_json_and_figures_go_through_the_one_atomic_write(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from etouch_tools.study import plots

    renamed = []
    real = atomic.publish
    monkeypatch.setattr(atomic, "publish", lambda tmp, final, **kw: (renamed.append((tmp, final)), real(tmp, final, **kw)))
    png = tmp_path / "c.png"
    png.write_bytes(b"old figure")
    plots.confusion_figure([[3, 1], [0, 4]], ["a", "b"], png, title="t")
    assert png.read_bytes().startswith(b"\x89PNG") and [f for _t, f in renamed] == [png]
    assert atomic.is_temp_path(renamed[0][0]) and sorted(p.name for p in tmp_path.iterdir()) == ["c.png"]
    atomic.write_text(tmp_path / "r.json", json.dumps({"a": 1}), overwrite=True)
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": 1}
