"""session/mcap_scan: the footer's summary read alone, and the first definitions of a file without one,
agree with the walk (`McapFile`) and with the `mcap` package's own reader."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from etouch_tools import wellknown as wk
from etouch_tools.session.mcap_io import McapFile
from etouch_tools.session.mcap_scan import McapDamage, first_definitions, read_summary, summary_topic_counts
from etouch_tools.session.reader import SessionReader
from tests.conftest import make_block, write_session


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    return write_session(tmp_path_factory.mktemp("scan") / "s.mcap", make_block(3000, seed=2), chunk_size_bytes=64 * 1024)


def test_the_summary_alone_says_what_the_walk_says(session: Path) -> None:
    summary = read_summary(session, chunks=True)
    with McapFile(session) as f, open(session, "rb") as fh:
        theirs = make_reader(fh).get_summary()
        assert {c: ch.topic for c, ch in summary.channels.items()} == {c: ch.topic for c, ch in f.channels.items()}
        assert summary.schemas.keys() == f.schemas.keys()
        assert summary.statistics.channel_message_counts == f.statistics.channel_message_counts
        assert len(summary.chunk_sizes) == len(f.chunks) > 3
        assert summary.chunk_sizes == [(i.chunk_start_offset, i.uncompressed_size) for i in theirs.chunk_indexes]
    with SessionReader(session) as r:
        assert summary_topic_counts(session) == {t: n for t, (_type, n) in r.channels().items()}


def test_a_cut_file_has_no_summary_but_its_first_definitions(session: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[: session.stat().st_size // 2])
    with pytest.raises(McapDamage):
        read_summary(cut)
    assert summary_topic_counts(cut) is None
    schemas, channels = first_definitions(cut)
    assert {wk.TOPIC_FRAME, wk.TOPIC_LAYOUT} <= {ch.topic for ch in channels.values()}
    assert {s.name for s in schemas.values()} >= {wk.TOPIC_TYPES[wk.TOPIC_FRAME]}
    schemas, channels = first_definitions(cut, max_records=1)  # the header only
    assert channels == {}


def test_not_mcap_is_no_definitions(tmp_path: Path) -> None:
    other = tmp_path / "x.mcap"
    other.write_bytes(b"not an mcap file at all" * 10)
    assert first_definitions(other) == ({}, {})
    with pytest.raises(McapDamage):
        read_summary(other)


def test_a_schema_over_the_limit_still_says_its_name_and_encoding(session: Path, monkeypatch) -> None:
    monkeypatch.setenv("ETOUCH_MAX_SCHEMA_MIB", "0.0001")  # ~100 bytes: every schema of a session is over it
    summary = read_summary(session)
    with open(session, "rb") as fh:
        theirs = make_reader(fh).get_summary().schemas
    assert {i: (s.name, s.encoding) for i, s in summary.schemas.items()} == {i: (s.name, s.encoding) for i, s in theirs.items()}
    assert all(s.data == b"" for s in summary.schemas.values())  # the text is not read
    schemas, _channels = first_definitions(session)
    assert {s.name for s in schemas.values()} == {s.name for s in theirs.values()}
