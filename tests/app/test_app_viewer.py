"""Viewing files is a library call (app/viewer.py): the mode, the .rrd names, the refusals; the CLI
and etouch_tools.view() only call it."""

from __future__ import annotations

from pathlib import Path

import pytest

from etouch_tools.app import viewer
from etouch_tools.app.viewer import FileViews, ViewConfig, save_targets, view_mode
from etouch_tools.errors import EtouchError, UsageError

from conftest import make_block, write_session


def test_one_mode_and_without_one_the_display_decides(monkeypatch) -> None:
    assert view_mode(save=Path("x.rrd")) == ("save", [])
    assert view_mode(connect="rerun+http://127.0.0.1:9876/proxy")[0] == "connect"
    assert view_mode(serve_web=True)[0] == "serve"
    assert view_mode(screenshot=Path("v.png"), at_s=1.0)[0] == "screenshot"
    with pytest.raises(UsageError, match="choose one of --save, --spawn"):
        view_mode(save=Path("x.rrd"), spawn=True)
    with pytest.raises(UsageError, match="--at-s goes with --screenshot"):
        view_mode(at_s=2.0)
    monkeypatch.setattr(viewer, "has_display", lambda: False)
    mode, notes = view_mode()
    assert mode == "save" and notes == [viewer.NO_DISPLAY_NOTE]
    monkeypatch.setattr(viewer, "has_display", lambda: True)
    assert view_mode() == ("spawn", [])


def test_rrd_names_never_collide_nor_land_on_an_input(tmp_path: Path) -> None:
    a, b = tmp_path / "a.etouch.mcap", tmp_path / "sub" / "a.etouch.mcap"
    assert save_targets([a], None) == {a: tmp_path / "a.etouch.rrd"}
    assert save_targets([a], tmp_path / "one.rrd") == {a: tmp_path / "one.rrd"}
    assert save_targets([a], tmp_path / "views") == {a: tmp_path / "views" / "a.etouch.rrd"} and (tmp_path / "views").is_dir()
    with pytest.raises(UsageError, match="takes one input"):
        save_targets([a, b], tmp_path / "one.rrd")
    with pytest.raises(UsageError, match="would collide"):
        save_targets([a, b], tmp_path / "views")
    odd = tmp_path / "odd.rrd"  # a session named .rrd: its default view would be itself
    odd.write_bytes(b"")
    with pytest.raises(UsageError, match="would overwrite an input"):
        save_targets([odd], None)


def test_file_views_save_each_file_and_refuse_a_foreign_log(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    session = write_session(tmp_path / "s.mcap", make_block(50))
    views = FileViews([session], "save", save=tmp_path / "out", config=ViewConfig(frames_per_block=16))
    report = views.show(session)
    assert report.frames == 50 and report.out_path == tmp_path / "out" / "s.rrd" and report.out_path.stat().st_size > 0
    bag = tmp_path / "robot.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    with pytest.raises(EtouchError, match="robot.bag.*import it first"):
        FileViews([bag], "save", save=tmp_path / "out").show(bag)
    assert not (tmp_path / "out" / "robot.rrd").exists()
    with pytest.raises(UsageError, match="view mode"):
        FileViews([session], "screenshot")


def test_the_api_views_through_the_same_file_views(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    import etouch_tools

    session = write_session(tmp_path / "s.mcap", make_block(30))
    report = etouch_tools.view(session, save=tmp_path / "s.rrd", frames_per_block=8)
    assert report.out_path == tmp_path / "s.rrd" and report.frames == 30
    with pytest.raises(TypeError):
        etouch_tools.view(session, save=tmp_path / "t.rrd", no_such_option=1)
