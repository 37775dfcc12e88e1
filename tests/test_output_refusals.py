"""Nothing is overwritten without being asked: every command that writes refuses an existing output
(one line, exit 1, the existing file byte-identical) unless --overwrite, and a folder output
replaced with --overwrite holds exactly what the new run wrote."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from foreign_bags import write_multiarray_bag
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.dataset_dir import read_manifest
from etouch_tools.session.reader import SessionReader

from conftest import make_block, write_random_model, write_session

runner = CliRunner()
SEGMENTS = "start_s,end_s,label,subject\n0.5,1.5,pat,alice\n1.5,2.5,stroke,bob\n3,3.9,pat,alice\n"


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): digest(p) for p in sorted(root.rglob("*")) if p.is_file()}


def assert_refused(result, path: Path) -> None:
    """Exit 1 and one error line that names the output and the way out."""
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1, result.output
    assert path.name in errors[0] and "--overwrite" in errors[0], errors[0]
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    return write_random_model(tmp_path_factory.mktemp("model") / "m")


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    write_multiarray_bag(tmp_path / "bag", n=400)
    return tmp_path / "bag"


def test_import_of_a_log_refuses_to_replace_a_labelled_session(tmp_path: Path, bag: Path) -> None:
    """The issue's scenario: import, label --in-place, import again lost the labels."""
    out = tmp_path / "sessions"
    assert run("import", bag, "-o", out, "--topic", "/skin/pressure").exit_code == 0
    session = out / "bag.mcap"
    (tmp_path / "seg.csv").write_text(SEGMENTS)
    assert run("label", session, "--segments", tmp_path / "seg.csv", "--in-place").exit_code == 0
    labelled = digest(session)
    result = run("import", bag, "-o", out, "--topic", "/skin/pressure")
    assert_refused(result, session)
    assert digest(session) == labelled
    with SessionReader(session) as reader:
        assert len(reader.labels()) == 3
    assert sorted(p.name for p in out.iterdir()) == ["bag.mcap"]  # no temporary left
    again = run("import", bag, "-o", out, "--topic", "/skin/pressure", "--overwrite")
    assert again.exit_code == 0, again.output
    with SessionReader(session) as reader:
        assert reader.labels() == []


def test_split_import_refuses_earlier_parts_and_overwrite_removes_stale_ones(tmp_path: Path, bag: Path) -> None:
    out = tmp_path / "s"
    assert run("import", bag, "-o", out, "--topic", "/skin/pressure", "--split-s", "1").exit_code == 0
    parts = sorted(p.name for p in out.iterdir())
    assert parts == [f"bag-{i:03d}.mcap" for i in range(1, 5)]  # numbered from 1, as record's parts
    before = tree(out)
    result = run("import", bag, "-o", out, "--topic", "/skin/pressure", "--split-s", "1")
    assert_refused(result, out / "bag-001.mcap")
    assert tree(out) == before
    again = run("import", bag, "-o", out, "--topic", "/skin/pressure", "--split-s", "2", "--overwrite")
    assert again.exit_code == 0, again.output
    assert sorted(p.name for p in out.iterdir()) == ["bag-001.mcap", "bag-002.mcap"]


def _dataset_source(root: Path) -> Path:
    root.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        np.savez(root / f"{name}.npz", pressure=rng.random((20, 3, 4)).astype(np.float32), time_s=np.arange(20) / 10)
    (root / "manifest.csv").write_text("file,label,subject\na.npz,stress,s1\nb.npz,comfort,s2\n")
    return root


def test_import_of_a_dataset_refuses_an_existing_output_folder(tmp_path: Path) -> None:
    src = _dataset_source(tmp_path / "src")
    out = tmp_path / "out"
    assert run("import", src, "-o", out).exit_code == 0
    (out / "mine.txt").write_text("keep me")
    before = tree(out)
    result = run("import", src, "-o", out)
    assert_refused(result, out)
    assert tree(out) == before
    (src / "manifest.csv").write_text("file,label,subject\na.npz,stress,s1\n")
    again = run("import", src, "-o", out, "--overwrite")
    assert again.exit_code == 0, again.output
    assert sorted(tree(out)) == ["import.json", "manifest.csv", "sessions/a.mcap"]  # exactly the new import


def test_import_into_an_empty_folder_is_no_overwrite(tmp_path: Path) -> None:
    src = _dataset_source(tmp_path / "src")
    (tmp_path / "out").mkdir()
    result = run("import", src, "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "sessions" / "b.mcap").is_file()


def test_label_refuses_an_existing_output_and_export(tmp_path: Path, bag: Path) -> None:
    assert run("import", bag, "-o", tmp_path / "imp", "--topic", "/skin/pressure").exit_code == 0
    session = tmp_path / "imp" / "bag.mcap"
    (tmp_path / "seg.csv").write_text(SEGMENTS)
    out = tmp_path / "l.mcap"
    out.write_bytes(b"precious")
    assert_refused(run("label", session, "--segments", tmp_path / "seg.csv", "-o", out), out)
    assert out.read_bytes() == b"precious"
    assert run("label", session, "--segments", tmp_path / "seg.csv", "-o", out, "--overwrite").exit_code == 0
    with SessionReader(out) as reader:
        assert len(reader.labels()) == 3
    csv_out = tmp_path / "back.csv"
    csv_out.write_text("mine\n")
    assert_refused(run("label", out, "--export", csv_out), csv_out)
    assert csv_out.read_text() == "mine\n"
    assert run("label", out, "--export", csv_out, "--overwrite").exit_code == 0
    assert csv_out.read_text().startswith("start_s,end_s,label")


def test_dataset_refuses_an_existing_folder_and_overwrite_leaves_only_the_manifest_files(tmp_path: Path, bag: Path) -> None:
    assert run("import", bag, "-o", tmp_path / "imp", "--topic", "/skin/pressure").exit_code == 0
    session = tmp_path / "imp" / "bag.mcap"
    (tmp_path / "seg.csv").write_text(SEGMENTS)
    assert run("label", session, "--segments", tmp_path / "seg.csv", "--in-place").exit_code == 0
    out = tmp_path / "ds"
    assert run("dataset", session, "-o", out).exit_code == 0
    assert len(list((out / "sessions").iterdir())) == 3
    before = tree(out)
    assert_refused(run("dataset", session, "-o", out), out)
    assert tree(out) == before
    (tmp_path / "seg.csv").write_text("start_s,end_s,label\n0.5,1.5,pat\n1.5,2.5,stroke\n")
    assert run("label", session, "--segments", tmp_path / "seg.csv", "--in-place").exit_code == 0
    result = run("dataset", session, "-o", out, "--overwrite")
    assert result.exit_code == 0, result.output
    _, rows = read_manifest(out / "manifest.csv")
    listed = {row["file"] for row in rows}
    assert len(listed) == 2
    assert set(tree(out)) == listed | {"manifest.csv", "label_map.json"}  # no stale session


def test_dataset_overwrite_refuses_to_replace_the_folder_holding_its_inputs(tmp_path: Path, bag: Path) -> None:
    assert run("import", bag, "-o", tmp_path / "imp", "--topic", "/skin/pressure").exit_code == 0
    session = tmp_path / "imp" / "bag.mcap"
    (tmp_path / "seg.csv").write_text(SEGMENTS)
    assert run("label", session, "--segments", tmp_path / "seg.csv", "--in-place").exit_code == 0
    before = digest(session)
    result = run("dataset", session, "-o", tmp_path / "imp", "--overwrite")
    assert result.exit_code == 1 and "inside the output folder" in result.output
    assert digest(session) == before


def test_classify_refuses_an_existing_output(tmp_path: Path, model_dir: Path) -> None:
    src = write_session(tmp_path / "s.mcap", make_block(1200))
    out = tmp_path / "s.etouch.mcap"
    out.write_bytes(b"an older result")
    result = run("classify", src, "--model", model_dir)
    assert result.exit_code == 1 and out.name in result.output and "--overwrite" in result.output
    assert out.read_bytes() == b"an older result"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    report = tmp_path / "report.json"
    report.write_text("{}")
    assert_refused(run("classify", src, "--model", model_dir, "--report", report), report)
    assert report.read_text() == "{}"
    result = run("classify", src, "--model", model_dir, "--overwrite")
    assert result.exit_code == 0, result.output
    with SessionReader(out) as reader:
        assert len(reader.read_frames()) == 1200


def test_export_refuses_an_existing_table(tmp_path: Path, model_dir: Path) -> None:
    src = write_session(tmp_path / "s.mcap", make_block(1200))
    assert run("classify", src, "--model", model_dir).exit_code == 0
    out = tmp_path / "d.csv"
    out.write_text("mine\n")
    assert_refused(run("export", tmp_path / "s.etouch.mcap", "--csv", out), out)
    assert out.read_text() == "mine\n"
    assert run("export", tmp_path / "s.etouch.mcap", "--csv", out, "--overwrite").exit_code == 0
    assert out.read_text().startswith("session")


def test_recover_refuses_an_existing_output(tmp_path: Path) -> None:
    src = write_session(tmp_path / "s.mcap", make_block(300))
    out = tmp_path / "r.mcap"
    out.write_bytes(b"mine")
    assert_refused(run("recover", src, "-o", out), out)
    assert out.read_bytes() == b"mine"
    assert run("recover", src, "-o", out, "--overwrite").exit_code == 0
    assert out.read_bytes()[:8] != b"mine"


def test_synth_session_and_dataset_refuse_existing_outputs(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    out.write_bytes(b"mine")
    assert_refused(run("synth", "session", out, "--script", "neutral:1"), out)
    assert out.read_bytes() == b"mine"
    assert run("synth", "session", out, "--script", "neutral:1", "--overwrite").exit_code == 0
    ds = tmp_path / "ds"
    assert run("synth", "dataset", ds, "--per-class", "2", "--subjects", "2", "--duration-s", "0.5").exit_code == 0
    before = tree(ds)
    assert_refused(run("synth", "dataset", ds, "--per-class", "1", "--subjects", "2", "--duration-s", "0.5"), ds)
    assert tree(ds) == before
    result = run("synth", "dataset", ds, "--per-class", "1", "--subjects", "2", "--duration-s", "0.5", "--overwrite")
    assert result.exit_code == 0, result.output
    _, rows = read_manifest(ds / "manifest.csv")
    assert set(tree(ds)) == {row["file"] for row in rows} | {"manifest.csv", "dataset.json"}


def test_folder_outputs_create_their_parent_folders(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "ds"
    result = run("synth", "dataset", out, "--per-class", "1", "--subjects", "2", "--duration-s", "0.5")
    assert result.exit_code == 0, result.output
    assert (out / "manifest.csv").is_file() and not [p for p in out.parent.iterdir() if p.name != "ds"]


def test_train_refuses_a_model_already_in_out_before_training(tmp_path: Path) -> None:
    data = tmp_path / "ds"
    assert run("synth", "dataset", data, "--per-class", "4", "--subjects", "3", "--duration-s", "1").exit_code == 0
    model = write_random_model(tmp_path / "m")
    before = tree(model)
    result = run("train", data, "--out", model, "--epochs", "1")
    assert_refused(result, model / "model.json")
    assert tree(model) == before and "epoch" not in result.output
    result = run("train", data, "--out", model, "--epochs", "1", "--overwrite")
    assert result.exit_code in (0, 3), result.output
    assert tree(model) != before and not [p for p in model.iterdir() if p.name.endswith(".etouch-tmp")]
