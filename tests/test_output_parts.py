"""The names of a split recording's parts and of `record -o DIR/` are outpath's (the one naming rule)."""

from __future__ import annotations

import re
from pathlib import Path

from etouch_tools.outpath import first_output, part_output, recording_output


def test_parts_are_numbered_from_one_beside_the_output() -> None:
    assert part_output("out/s.mcap", 1) == Path("out/s-001.mcap")
    assert part_output(Path("s.etouch.mcap"), 12) == Path("s.etouch-012.mcap")
    assert first_output("s.mcap", split=True) == Path("s-001.mcap")
    assert first_output("s.mcap", split=False) == Path("s.mcap")


def test_a_directory_gets_a_recording_named_by_its_start(tmp_path: Path) -> None:
    path = recording_output(f"{tmp_path}/new/")
    assert path.parent == tmp_path / "new" and path.parent.is_dir()
    assert re.fullmatch(r"session-\d{8}-\d{6}\.mcap", path.name)
    assert recording_output(tmp_path / "x.mcap") == tmp_path / "x.mcap"


def test_record_refuses_an_existing_first_part(tmp_path: Path) -> None:
    import pytest

    from etouch_tools.app.live import LiveConfig, check_output
    from etouch_tools.session.atomic import OutputExistsError

    (tmp_path / "s-001.mcap").write_bytes(b"kept")
    check_output(LiveConfig(output=tmp_path / "s.mcap"))  # unsplit: s.mcap is free
    with pytest.raises(OutputExistsError, match="s-001.mcap: exists"):
        check_output(LiveConfig(output=tmp_path / "s.mcap", split_s=5.0))
    check_output(LiveConfig(output=tmp_path / "s.mcap", max_size_bytes=10, overwrite=True))
