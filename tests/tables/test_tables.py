"""Decisions and sessions as tables: `export`, `classify --decisions` and `--skip-existing` on the local
engine, the schema against docs/fleet.md, and the docs' DuckDB queries run on a real dataset."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import START_NS, make_block, write_random_model, write_session
from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.session.model import TouchLabel
from etouch_tools.tables import decision_table, session_row

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs" / "fleet.md"
runner = CliRunner()


@pytest.fixture(scope="module")
def classified(tmp_path_factory) -> dict[str, Path]:
    """Three labelled sessions (one with a gap in its sequence counter) classified with --decisions."""
    d = tmp_path_factory.mktemp("tables")
    model = write_random_model(d / "model")
    inputs = d / "in"
    inputs.mkdir()
    for i, seconds in enumerate((30, 20, 12)):
        block = make_block(200 * seconds, seed=i, start_ns=START_NS + i * 3_600_000_000_000)
        if i == 1:
            block.sequence[1000:] += 7  # seven frames lost
        mid = int(block.log_time_ns[len(block) // 2])
        labels = [TouchLabel("stress", int(block.log_time_ns[0]), mid), TouchLabel("comfort", mid, mid + 5_000_000_000)]
        write_session(inputs / f"r{i}.mcap", block, labels=labels)
    out, dec = d / "out", d / "dec"
    result = runner.invoke(app, ["classify", str(inputs), "--out-dir", str(out), "--model", str(model), "--decisions", str(dec)])
    assert result.exit_code == 0, result.output
    return {"in": inputs, "out": out, "dec": dec, "model": model}


@pytest.mark.slow
def test_decision_table_has_one_row_per_decision(classified) -> None:
    from etouch_tools.session.reader import SessionReader

    path = classified["out"] / "r0.etouch.mcap"
    table = decision_table(path)
    with SessionReader(path) as reader:
        windows = reader.channels()[wk.TOPIC_CLASS][1]
    assert len(table) == windows > 0
    assert set(table.data["truth"]) <= {"stress", "comfort", None} and None in table.data["truth"]
    assert table.data["robot_id"][0] == "test"  # the session metadata's source: it names no robot
    probs = [sum(table.data[f"p_{c}"][k] for c in wk.EMOTIONS) for k in range(len(table))]
    assert all(abs(p - 1) < 1e-5 for p in probs)
    row = session_row(classified["out"] / "r1.etouch.mcap")
    assert row.data["dropped_frames"] == [7] and row.data["sequence_gaps"] == [1]
    assert row.data["decisions"][0] == len(decision_table(classified["out"] / "r1.etouch.mcap"))


def test_export_csv_and_parquet_are_read_by_duckdb_and_pyarrow(classified, tmp_path) -> None:
    files = sorted(str(p) for p in classified["out"].glob("*.etouch.mcap"))
    expected = sum(len(decision_table(f)) for f in files)
    r = runner.invoke(app, ["export", *files, "--csv", str(tmp_path / "d.csv")])
    assert r.exit_code == 0, r.output
    with open(tmp_path / "d.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == expected and rows[0]["decided_at"].endswith("Z")
    r = runner.invoke(app, ["export", *files, "--parquet", str(tmp_path / "d.parquet")])
    assert r.exit_code == 0, r.output
    import duckdb
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "d.parquet").num_rows == expected
    con = duckdb.connect()
    assert con.execute(f"select count(*) from '{tmp_path / 'd.parquet'}'").fetchall()[0][0] == expected
    assert con.execute(f"select count(*) from read_csv('{tmp_path / 'd.csv'}')").fetchall()[0][0] == expected
    same = con.execute(f"select count(*) from '{tmp_path / 'd.parquet'}' p join read_csv('{tmp_path / 'd.csv'}') c "
                       "using (session_id, decision) where p.estimate = c.estimate and p.window_end_ns = c.window_end_ns")
    assert same.fetchall()[0][0] == expected
    try:
        import pandas
    except ImportError:
        return
    assert len(pandas.read_parquet(tmp_path / "d.parquet")) == expected


def test_export_bad_input_is_one_line(classified, tmp_path) -> None:
    r = runner.invoke(app, ["export", str(classified["in"] / "r0.mcap"), "--csv", str(tmp_path / "x.csv")])
    assert r.exit_code == 1 and "not classified yet" in r.output and not (tmp_path / "x.csv").exists()
    r = runner.invoke(app, ["export", str(classified["out"] / "r0.etouch.mcap")])
    assert r.exit_code == 1 and "exactly one of --csv" in r.output


def test_decisions_dataset_rows_equal_the_decisions(classified) -> None:
    import duckdb

    dec = classified["dec"]
    con = duckdb.connect()
    rows = con.execute(f"select count(*) from read_parquet('{dec}/decisions/**/*.parquet', hive_partitioning=true)").fetchall()[0][0]
    total = sum(len(decision_table(p)) for p in classified["out"].glob("*.etouch.mcap"))
    assert rows == total == con.execute(f"select sum(decisions) from '{dec}/sessions.parquet'").fetchall()[0][0]
    assert [p.name for p in (dec / "decisions").iterdir()] == ["date=2025-12-06"]
    assert not list(dec.rglob("*.tmp"))


def test_skip_existing_needs_the_inputs_size_and_mtime(classified) -> None:
    out = classified["out"]
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.etouch.mcap")}
    r = runner.invoke(app, ["classify", str(classified["in"]), "--out-dir", str(out), "--model", str(classified["model"]),
                            "--skip-existing"])
    assert r.exit_code == 0, r.output
    after = {p.name: p.stat().st_mtime_ns for p in out.glob("*.etouch.mcap")}
    from etouch_tools.session.reader import SessionReader

    with SessionReader(out / "r0.etouch.mcap") as reader:
        provenance = reader.metadata()["provenance"]
    if "input_size_bytes" in provenance and "input_mtime_ns" in provenance:
        assert after == before and "skipped" in r.output
    else:  # a missing key: not up to date, so classified again
        assert all(after[k] > before[k] for k in before)


@pytest.mark.slow
def test_missing_extras_say_what_to_install(classified, tmp_path) -> None:
    """`pip install 'etouch-tools[fleet]'` is what a missing ray or pyarrow asks for, in one line."""
    src = str(classified["out"] / "r0.etouch.mcap")
    code = "import sys; sys.modules[{mod!r}] = None; from etouch_tools.cli import main; sys.argv = ['etouch-tools', *sys.argv[1:]]; main()"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cases = [("pyarrow", ["export", src, "--parquet", str(tmp_path / "x.parquet")]),
             ("ray", ["classify", str(classified["in"] / "r2.mcap"), "--engine", "ray", "--out-dir", str(tmp_path / "o")])]
    for mod, args in cases:
        r = subprocess.run([sys.executable, "-c", code.format(mod=mod), *args], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 1, r.stderr
        assert r.stderr.strip().count("\n") == 0 and "pip install 'etouch-tools[fleet]'" in r.stderr, r.stderr


def _doc_table(heading: str) -> list[tuple[str, str]]:
    """(column, type) rows of the table under `### heading` in docs/fleet.md."""
    section = DOCS.read_text().split(f"### {heading}\n", 1)[1].split("\n###", 1)[0]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in section.splitlines() if line.startswith("| ")]
    return [(c[0], c[1]) for c in cells if c[0] != "column"]


def _expand(doc: list[tuple[str, str]], classes: list[str]) -> list[tuple[str, str]]:
    out = []
    for name, type_name in doc:
        prefix = name[: -len("CLASS")] if name.endswith("CLASS") else None
        out.extend([(f"{prefix}{c}", type_name) for c in classes] if prefix else [(name, type_name)])
    return out


def test_schema_matches_the_docs(classified) -> None:
    path = classified["out"] / "r0.etouch.mcap"
    decisions, sessions = decision_table(path), session_row(path)
    assert _expand(_doc_table("decisions"), list(wk.EMOTIONS)) == list(decisions.types.items())
    assert _expand(_doc_table("sessions"), list(wk.EMOTIONS)) == list(sessions.types.items())
    import pyarrow.parquet as pq

    fragment = next((classified["dec"] / "decisions").rglob("*.parquet"))
    assert pq.read_schema(fragment).names == [n for n in decisions.names if n != "date"]  # date: in the path


def test_the_docs_duckdb_queries_run(classified, monkeypatch) -> None:
    import duckdb

    blocks = re.findall(r"```sql\n(.*?)```", DOCS.read_text(), re.S)
    assert len(blocks) == 4
    monkeypatch.chdir(classified["dec"].parent)  # the docs name the dataset `decisions/`
    (classified["dec"].parent / "decisions").symlink_to(classified["dec"], target_is_directory=True)
    con = duckdb.connect()
    for statement in blocks[0].strip().split(";"):
        if statement.strip():
            con.execute(statement)
    # the random test model may never say "stress": ask about the class it says most, and check the minutes
    tables = [decision_table(p) for p in classified["out"].glob("*.etouch.mcap")]
    estimates = [e for t in tables for e in t.data["estimate"]]
    top = max(set(estimates), key=estimates.count)
    stress, disagree, shares = (con.execute(b.replace("'stress'", f"'{top}'")).fetchall() for b in blocks[1:])
    hop_s = session_row(next(classified["out"].glob("*.etouch.mcap"))).data["hop_s"][0]
    assert sum(minutes for *_, minutes in stress) == pytest.approx(estimates.count(top) * hop_s / 60, abs=0.02)
    assert len(disagree) == 3 and all(0 <= d <= 1 for *_, d in disagree)
    by_hour: dict[int, float] = {}
    for hour, _, share in shares:
        by_hour[hour] = by_hour.get(hour, 0.0) + share
    assert len(by_hour) == 3 and all(abs(total - 1) < 0.01 for total in by_hour.values())


def _with_input_keys(classified_file: Path, src: Path, dst: Path) -> Path:
    """A copy of a classified file whose provenance also names the input's size and mtime, as the
    provenance writer will once it records them (copied record by record with mcap's own writer)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    st = src.stat()
    with open(classified_file, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(g)
        writer.start(profile=reader.get_header().profile, library="test")
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0), c.metadata)
                    for cid, c in summary.channels.items()}
        for _, channel, msg in reader.iter_messages(log_time_order=False):
            writer.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        for m in reader.iter_metadata():
            values = dict(m.metadata)
            if m.name == wk.METADATA_PROVENANCE:
                values.update(input_size_bytes=str(st.st_size), input_mtime_ns=str(st.st_mtime_ns))
            writer.add_metadata(m.name, values)
        for a in reader.iter_attachments():
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()
    return dst


def test_up_to_date_compares_input_model_and_options(classified, tmp_path) -> None:
    import shutil

    from etouch_tools.classify.behaviour import BehaviourConfig
    from etouch_tools.classify.core import ClassifyOptions
    from etouch_tools.fleet import up_to_date
    from etouch_tools.snn import load_model

    src = tmp_path / "r2.mcap"
    shutil.copy2(classified["in"] / "r2.mcap", src)
    model, options = load_model(classified["model"]), ClassifyOptions()
    plain = classified["out"] / "r2.etouch.mcap"
    dst = _with_input_keys(plain, src, tmp_path / "r2.etouch.mcap")
    assert up_to_date(src, dst, model, options)
    assert not up_to_date(src, dst, model, ClassifyOptions(seed=99))  # other options
    assert not up_to_date(src, dst, model, ClassifyOptions(behaviour=BehaviourConfig(max_grip_force_n=5.0)))
    assert not up_to_date(src, dst, load_model(None), options)  # another model
    r = runner.invoke(app, ["classify", str(src), "--model", str(classified["model"]), "--skip-existing"])
    assert r.exit_code == 0 and "1 of 1 file(s) skipped" in r.output, r.output
    os.utime(src, ns=(src.stat().st_atime_ns, src.stat().st_mtime_ns + 1_000_000_000))  # the input changed
    assert not up_to_date(src, dst, model, options)
