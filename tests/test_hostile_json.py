"""JSON from files through the one bounded reader (etouch_tools/jsonio.py), outside the session layer:
a classified file's model card attachment (`export --csv` of a file with no decisions) and its
provenance values (`classify --skip-existing --decisions`). Deep, huge or wrong-typed JSON is one
line naming the file, never a traceback (issue 25 item 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from etouch_tools import wellknown as wk
from etouch_tools.session.model import SkinLayout
from etouch_tools.session.writer import SessionWriter, session_metadata
from conftest import make_block, write_random_model, write_session

CLI = [sys.executable, "-m", "etouch_tools"]
DEEP = "[" * 100_000 + "]" * 100_000


def cli(*args, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "COLUMNS": "300", **(env or {})})


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    text = proc.stdout + proc.stderr
    assert "Traceback" not in text, text
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    assert len(errors[0]) < 500, errors[0][:600]  # one short line, never the JSON itself
    return errors[0]


def classified_without_decisions(path: Path, card: bytes) -> Path:
    """A file with a class channel but no decision yet, carrying CARD as its model.json."""
    layout = SkinLayout.canonical()
    block = make_block(50)
    with SessionWriter(path) as w:
        w.write_metadata("session", session_metadata(session_id=path.stem, source="test", layout=layout, seed=0))
        w.write_layout(layout, log_time_ns=int(block.log_time_ns[0]))
        w.write_frames(block)
        w.channel_id(wk.TOPIC_CLASS)
        w.write_attachment("model.json", card, media_type="application/json", log_time_ns=int(block.log_time_ns[0]))
    return path


CARDS = {
    "deep": (DEEP.encode(), "nested deeper"),
    "huge": (b'{"class_names": ["a", "b"], "pad": "' + b"x" * (2 << 20) + b'"}', "larger than"),
    "not-json": (b"{class_names", "not valid JSON"),
    "no-class-names": (b'{"model_id": "m"}', "class_names"),
    "class-names-a-string": (b'{"class_names": "ab"}', "list of strings"),
    "class-names-numbers": (b'{"class_names": [1, 2]}', "list of strings"),
    "a-list": (b'["a", "b"]', "class_names"),
    "100k-classes": (json.dumps({"class_names": [f"c{i}" for i in range(100_000)]}).encode(), "class(es)"),
    "1mb-class-name": (json.dumps({"class_names": ["a", "b" * (1 << 20)]}).encode(), "bad class name"),
}


@pytest.mark.parametrize("case", sorted(CARDS))
@pytest.mark.slow
def test_export_csv_of_a_hostile_card_attachment_is_one_line(tmp_path: Path, case: str) -> None:
    card, expected = CARDS[case]
    src = classified_without_decisions(tmp_path / "s.mcap", card)
    env = {"ETOUCH_MAX_JSON_MIB": "1"} if case == "huge" else None
    proc = cli("export", src, "--csv", tmp_path / "d.csv", env=env)
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    line = one_error_line(proc)
    assert expected in line and "model.json" in line, line
    assert not (tmp_path / "d.csv").exists()


@pytest.mark.slow
def test_export_csv_of_a_valid_card_attachment_takes_its_classes(tmp_path: Path) -> None:
    src = classified_without_decisions(tmp_path / "s.mcap", json.dumps({"class_names": ["tap", "pat"]}).encode())
    proc = cli("export", src, "--csv", tmp_path / "d.csv")
    assert proc.returncode == 0, proc.stderr
    header = (tmp_path / "d.csv").read_text().splitlines()[0].split(",")
    assert "p_tap" in header and "p_pat" in header


@pytest.mark.parametrize("value", [DEEP, "{" * 50, "x" * (17 << 20)], ids=["deep", "broken", "huge"])
@pytest.mark.slow
def test_skip_existing_with_hostile_provenance_reclassifies(tmp_path: Path, value: str) -> None:
    """An output whose provenance values are deep, broken or huge JSON is not up to date: it is
    classified again (one run, exit 0), never a RecursionError."""
    folder, out, dec = tmp_path / "in", tmp_path / "out", tmp_path / "dec"
    folder.mkdir()
    out.mkdir()
    write_session(folder / "s.mcap", make_block(400))
    model = write_random_model(tmp_path / "model")
    forged = out / "s.etouch.mcap"
    write_session(forged, make_block(40))
    with SessionWriter(tmp_path / "f.mcap") as w:  # the forged output: a session with hostile provenance
        w.write_metadata("session", session_metadata(session_id="s", source="test", layout=SkinLayout.canonical(), seed=0))
        w.write_metadata(wk.METADATA_PROVENANCE, {"model_id": value, "input_size_bytes": value})
        w.write_layout(SkinLayout.canonical(), log_time_ns=0)
    os.replace(tmp_path / "f.mcap", forged)
    proc = cli("classify", folder, "--out-dir", out, "--model", model, "--decisions", dec, "--skip-existing")
    text = proc.stdout + proc.stderr
    assert "Traceback" not in text and "RecursionError" not in text, text
    assert proc.returncode == 0, text
    assert "skipped" not in proc.stderr.split("\n")[-2:][0] or "0 of 1" in proc.stderr, proc.stderr
    from etouch_tools.session.reader import SessionReader

    with SessionReader(forged) as reader:  # classified again: the real provenance is there now
        assert wk.TOPIC_CLASS in reader.channels()
        assert reader.metadata()[wk.METADATA_PROVENANCE]["model_id"] != value
