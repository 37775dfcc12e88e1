"""outpath: the one output-naming rule (the ".mcap" stem, NAME.TAG.mcap, -o/--out-dir, never the input)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from etouch_tools import outpath
from etouch_tools.classify.core import default_output as classified
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.recover import default_output as recovered


@pytest.mark.parametrize(("name", "stem"), [("s.mcap", "s"), ("s.etouch.mcap", "s.etouch"), ("a.b.MCAP", "a.b"),
                                            ("x.bin", "x"), ("noext", "noext"), (".mcap", "")])
def test_the_stem_of_a_session(name, stem):
    assert outpath.stem_of(Path("d") / name) == stem


def test_default_names_beside_the_input():
    assert classified(Path("d/s.mcap")) == Path("d/s.etouch.mcap")
    assert classified(Path("d/s.etouch.mcap")) == Path("d/s.etouch.mcap")  # onto itself: refused as the input
    assert recovered(Path("d/s.mcap")) == Path("d/s.recovered.mcap")
    assert recovered(Path("d/s.recovered.mcap")) == Path("d/s.recovered.recovered.mcap")
    assert outpath.derived_output(Path("d/x.bag"), outpath.RECOVERED_TAG, suffix=".bag") == Path("d/x.recovered.bag")


def test_many_outputs(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "sub" / "a.mcap"
    assert outpath.output_paths([a], out=None, out_dir=None, default=classified) == [tmp_path / "a.etouch.mcap"]
    assert outpath.output_paths([a], out=tmp_path / "o.mcap", out_dir=None, default=classified) == [tmp_path / "o.mcap"]
    assert outpath.output_paths([a], out=f"{tmp_path}/new/", out_dir=None, default=classified) == [tmp_path / "new" / "a.etouch.mcap"]
    with pytest.raises(InvalidDataError, match="names one file"):
        outpath.output_paths([a, b], out=tmp_path / "o.mcap", out_dir=None, default=classified)
    with pytest.raises(InvalidDataError, match="several inputs map to a.etouch.mcap"):
        outpath.output_paths([a, b], out=None, out_dir=tmp_path / "o", default=classified)
    with pytest.raises(InvalidDataError, match="not both"):
        outpath.output_paths([a], out=tmp_path, out_dir=tmp_path, default=classified)


def test_an_output_is_never_its_input(tmp_path):
    src = tmp_path / "s.mcap"
    src.write_bytes(b"x")
    os.link(src, tmp_path / "hard.mcap")
    assert outpath.is_input(src, tmp_path / "." / "s.mcap") and outpath.is_input(src, tmp_path / "hard.mcap")
    assert not outpath.is_input(src, tmp_path / "other.mcap")
