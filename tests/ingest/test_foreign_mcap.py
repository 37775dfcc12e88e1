"""Every MCAP file other software wrote: the conformance suite (416 files, each with the records a
correct reader returns beside it) and rosbag2's test bags. Read, `info`, `classify`, `view` and
`recover` never give a traceback; `recover` of a valid file keeps every record."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import click
import pytest
import typer
from click.testing import CliRunner
from mcap.reader import make_reader

from etouch_tools.cli import app
from etouch_tools.session.recover import recover
from etouch_tools.session.reader import SessionReader

from conftest import SHARED_DATA

FOREIGN = SHARED_DATA / "foreign-files"
CONFORMANCE = sorted((FOREIGN / "mcap-conformance").glob("*/*.mcap"))
ROSBAG2 = sorted((FOREIGN / "rosbag2").rglob("*.mcap"))
ALL = CONFORMANCE + ROSBAG2
pytestmark = pytest.mark.shared_data("foreign-files/mcap-conformance", "foreign-files/rosbag2")


def _id(path: Path) -> str:
    return path.name


def expected(path: Path) -> dict:
    """Messages, metadata, attachments and channel topics the spec beside `path` lists."""
    spec = json.loads(path.with_suffix(".json").read_text())
    out: dict = {"messages": Counter(), "metadata": [], "attachments": [], "topics": {}}
    for rec in spec["records"]:
        f = dict(rec["fields"])
        if rec["type"] == "Message":
            out["messages"][(int(f["channel_id"]), int(f["sequence"]), int(f["log_time"]), int(f["publish_time"]),
                             bytes(int(b) for b in f["data"]))] += 1
        elif rec["type"] == "Metadata":
            out["metadata"].append((f["name"], f["metadata"]))
        elif rec["type"] == "Attachment":
            out["attachments"].append((f["name"], f["media_type"], int(f["log_time"]), int(f["create_time"]),
                                       bytes(int(b) for b in f["data"])))
        elif rec["type"] == "Channel":
            out["topics"][int(f["id"])] = f["topic"]
    return out


def reference_read(path: Path) -> dict:
    """The same facts as read by the mcap package's own reader (an independent check of our output)."""
    out: dict = {"messages": Counter(), "metadata": [], "attachments": []}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, _channel, m in reader.iter_messages(log_time_order=False):
            out["messages"][(m.channel_id, m.sequence, m.log_time, m.publish_time, bytes(m.data))] += 1
        out["metadata"] = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        out["attachments"] = [(a.name, a.media_type, a.log_time, a.create_time, bytes(a.data)) for a in reader.iter_attachments()]
    return out


@pytest.mark.parametrize("path", CONFORMANCE, ids=_id)
@pytest.mark.slow
def test_the_reader_returns_every_record_of_a_valid_file(path: Path) -> None:
    want = expected(path)
    with SessionReader(path) as r:
        assert not r.truncated and not r.data_lost
        got = Counter((m.topic, m.log_time_ns, m.data) for m in r.iter_raw())
        assert got == Counter((want["topics"][k[0]], k[2], k[4]) for k in want["messages"].elements())
        topics = Counter(want["topics"][k[0]] for k in want["messages"].elements())
        assert {t: n for t, (_ty, n) in r.channels().items() if n} == dict(topics)
        assert r.metadata_records() == want["metadata"]
        assert {n: d for n, *_rest, d in want["attachments"]} == r.attachments()


@pytest.mark.parametrize("path", CONFORMANCE, ids=_id)
@pytest.mark.slow
def test_recover_of_a_valid_file_keeps_every_record(path: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    report = recover(path, out)
    assert not report.data_lost, report.problems
    want, got = expected(path), reference_read(out)
    assert got["messages"] == want["messages"]
    assert got["metadata"] == want["metadata"]
    assert got["attachments"] == want["attachments"]
    assert report.messages_kept == sum(want["messages"].values())


@pytest.mark.parametrize("path", ROSBAG2, ids=lambda p: str(p.relative_to(FOREIGN / "rosbag2")))
def test_rosbag2_bags_read_and_recover_whole(path: Path, tmp_path: Path) -> None:
    ref = reference_read(path)
    with SessionReader(path) as r:
        assert not r.data_lost
        assert sum(n for _t, n in r.channels().values()) == sum(ref["messages"].values())
        assert r.metadata_records() == ref["metadata"]  # rosbag2 writes two records named `rosbag2`
    report = recover(path, tmp_path / "out.mcap")
    assert not report.data_lost, report.problems
    got = reference_read(tmp_path / "out.mcap")
    assert got["messages"] == ref["messages"] and got["metadata"] == ref["metadata"]


_COMMAND: click.Command = typer.main.get_command(app)  # built once: typer rebuilds it on every invoke


def _cli(args: list[str]):
    result = CliRunner().invoke(_COMMAND, [str(a) for a in args])
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise AssertionError(f"traceback from {args}: {result.exception!r}\n{result.output}") from result.exception
    return result


@pytest.mark.parametrize("path", ALL, ids=_id)
@pytest.mark.slow
def test_no_command_gives_a_traceback(path: Path, tmp_path: Path) -> None:
    info = _cli(["info", path])
    assert info.exit_code == 0, info.output
    assert "run `etouch-tools classify`" not in info.output and "dropped" not in info.output
    assert "not an etouch session" in info.output, info.output
    as_json = _cli(["info", "--json", path])
    assert as_json.exit_code == 0 and json.loads(as_json.stdout)[0].get("has_frames", False) is False
    classify = _cli(["classify", path, "-o", tmp_path / "c.mcap"])
    assert classify.exit_code == 1 and "error:" in classify.output, classify.output
    view = _cli(["view", path, "--save", tmp_path / "v.rrd"])
    said = "no tactile frames" in view.output or "not an etouch session; import it first" in view.output  # a ROS log
    assert view.exit_code in (0, 1) and said, view.output
    rec = _cli(["recover", path, "-o", tmp_path / "r.mcap"])
    assert rec.exit_code == 0, rec.output
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left behind


def test_info_keeps_both_rosbag2_metadata_records() -> None:
    from etouch_tools.session.summary import summarize

    bag = next(p for p in ROSBAG2 if p.name == "only_topics.mcap")
    with SessionReader(bag) as r:
        assert [n for n, _v in r.metadata_records()] == ["rosbag2", "rosbag2"]
    meta = summarize(bag).metadata
    assert list(meta) == ["rosbag2", "rosbag2#2"] and meta["rosbag2"] != meta["rosbag2#2"]
    shown = json.loads(_cli(["info", "--json", bag]).stdout)[0]
    if "metadata" in shown:  # a bag may be described by the foreign-log listing instead
        assert list(shown["metadata"]) == ["rosbag2", "rosbag2#2"]


# -- a real session, rewritten by the mcap package's writer with its options varied ----------------

_VARIANTS = {
    "lz4": dict(compression="LZ4"),
    "uncompressed": dict(compression="NONE"),
    "no-repeats": dict(repeat_schemas=False, repeat_channels=False),
    "unchunked": dict(use_chunking=False),
    "no-index-no-stats": dict(index_types="NONE", use_statistics=False, use_summary_offsets=False),
    "lz4-no-repeats-small-chunks": dict(compression="LZ4", repeat_schemas=False, repeat_channels=False, chunk_size=4096),
}


def _rewrite(src: Path, dst: Path, **options) -> None:
    from mcap.reader import make_reader as _reader
    from mcap.writer import CompressionType, IndexType, Writer

    if "compression" in options:
        options["compression"] = CompressionType[options["compression"]]
    if "index_types" in options:
        options["index_types"] = IndexType[options["index_types"]]
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = _reader(f)
        w = Writer(out, **options)
        w.start(profile="ros2", library="test rewrite")
        schemas, channels = {}, {}
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
            w.add_message(channels[channel.id], log_time=m.log_time, publish_time=m.publish_time, data=m.data, sequence=m.sequence)
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, dict(meta.metadata))
        w.finish()


@pytest.fixture(scope="module")
def real_session(tmp_path_factory) -> Path:
    from conftest import make_block, write_session

    return write_session(tmp_path_factory.mktemp("real") / "s.mcap", make_block(2003))


@pytest.mark.parametrize("variant", sorted(_VARIANTS))
@pytest.mark.slow
def test_a_session_rewritten_by_another_writer_reads_classifies_and_recovers(variant: str, real_session: Path, tmp_path: Path) -> None:
    from etouch_tools.session.summary import summarize

    path = tmp_path / f"{variant}.mcap"
    _rewrite(real_session, path, **_VARIANTS[variant])
    with SessionReader(real_session) as a, SessionReader(path) as b:
        assert not b.data_lost
        want, got = a.read_frames(), b.read_frames()
        assert (want.log_time_ns == got.log_time_ns).all() and (want.pressure_kpa == got.pressure_kpa).all()
    s = summarize(path)
    assert s.frames == 2003 and not s.truncated and s.has_frames
    report = recover(path, tmp_path / "r.mcap")
    assert not report.data_lost and report.messages_kept == sum(reference_read(real_session)["messages"].values())
    assert reference_read(tmp_path / "r.mcap")["messages"] == reference_read(real_session)["messages"]
    assert _cli(["classify", path, "-o", tmp_path / "c.mcap", "--model", _model_dir(tmp_path)]).exit_code == 0
    with SessionReader(tmp_path / "c.mcap") as c:
        assert c.channels()["/etouch/class"][1] > 0 and c.read_frames().log_time_ns.tolist() == want.log_time_ns.tolist()


def _model_dir(tmp_path: Path) -> Path:
    from conftest import write_random_model

    return write_random_model(tmp_path / "model")
