"""The dataset folder stays inside itself: every file a manifest names resolves under the folder;
`..`, absolute paths and symlinks out of it are refused with one line that never echoes a file's
contents (import, train, evaluate, study), and the one manifest reader never quotes a cell."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.classes import names_of_label_map
from etouch_tools.cli import app
from etouch_tools.dataset_dir import member_path, read_manifest
from etouch_tools.errors import InvalidDataError
from etouch_tools.ingest import import_dataset

from conftest import write_random_model

runner = CliRunner()
SECRET = "TOPSECRET-4242"


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_error_line(result) -> str:
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.output
    assert "Traceback" not in result.output
    return errors[0]


@pytest.fixture
def outside(tmp_path: Path) -> Path:
    """A secret outside the dataset folder, in the shapes a hostile manifest points at."""
    out = tmp_path / "outside"
    out.mkdir()
    np.savez(out / "secret.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 10.0)
    (out / "secret.csv").write_text(f"a,b,c,d\n{SECRET},1,2,3\n")
    (out / "secret.mcap").write_text(SECRET)
    return out


def test_member_path_keeps_names_inside_the_folder(tmp_path: Path, outside: Path) -> None:
    root = tmp_path / "ds"
    (root / "sessions").mkdir(parents=True)
    (root / "sessions" / "a.mcap").write_bytes(b"")
    assert member_path(root, "sessions/a.mcap") == root / "sessions" / "a.mcap"
    assert member_path(root, "sessions/../sessions/a.mcap").name == "a.mcap"  # stays inside: fine
    (root / "inner").symlink_to(root / "sessions")
    assert member_path(root, "inner/a.mcap").name == "a.mcap"  # a symlink inside the folder: fine
    (root / "escape").symlink_to(outside)
    for name in ("../outside/secret.npz", str(outside / "secret.npz"), "escape/secret.npz", "/etc/passwd", ""):
        with pytest.raises(InvalidDataError) as info:
            member_path(root, name)
        assert SECRET not in str(info.value)


def test_import_refuses_captures_outside_the_dataset(tmp_path: Path, outside: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "escape").symlink_to(outside)
    np.savez(src / "ok.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 10.0)
    (src / "manifest.csv").write_text(
        "file,label,subject\nok.npz,stress,s1\n../outside/secret.npz,stress,s1\n"
        f"{outside / 'secret.npz'},stress,s1\nescape/secret.npz,stress,s1\n")
    report = import_dataset(src, tmp_path / "out")
    assert report.imported == 1
    assert len(report.problems) == 3 and all("outside the dataset folder" in p or "absolute path" in p
                                             for p in report.problems)
    assert sorted(p.name for p in (tmp_path / "out" / "sessions").iterdir()) == ["ok.mcap"]


def test_a_capture_csv_parse_error_never_copies_a_cell(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "cap.csv").write_text(f"time_s,p0,p1,p2\n0,1,2,3\n0.1,{SECRET},2,3\n")
    (src / "manifest.csv").write_text("file,label,subject\ncap.csv,stress,s1\n")
    result = run("import", src, "-o", tmp_path / "out", "--grid", "1x3")
    assert result.exit_code == 1
    assert SECRET not in result.output
    assert "line 3, column 2 " in result.output and "not a number" in result.output
    assert SECRET not in (tmp_path / "out" / "import.json").read_text()


def test_a_manifest_parse_error_never_quotes_a_cell(tmp_path: Path) -> None:
    path = tmp_path / "manifest.csv"
    path.write_text("file,label,subject\n" + f"a.npz,{SECRET * 400},s1\n")
    with pytest.raises(InvalidDataError) as info:
        read_manifest(path)
    assert SECRET not in str(info.value) and "line 2" in str(info.value)
    path.write_text("file,label,subject\n" + f'a.npz,"{SECRET}' + "x" * 200_000 + '",s1\n')  # over csv's field limit
    with pytest.raises(InvalidDataError) as info:
        read_manifest(path)
    assert SECRET not in str(info.value)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "ds"
    result = run("synth", "dataset", root, "--per-class", "3", "--subjects", "3", "--duration-s", "1")
    assert result.exit_code == 0, result.output
    return root


def _hostile_copy(small_dataset: Path, tmp_path: Path, outside: Path, name: str) -> Path:
    """The small dataset (its sessions linked in), with one manifest row naming NAME."""
    root = tmp_path / "hostile"
    (root / "sessions").mkdir(parents=True)
    for path in (small_dataset / "sessions").iterdir():
        (root / "sessions" / path.name).symlink_to(path)  # links out of the folder: refused as well
    (root / "escape").symlink_to(outside)
    lines = ["file,label,subject,split", f"{name},stress,d0-s00,train"]
    root.joinpath("manifest.csv").write_text("\n".join(lines) + "\n")
    return root


@pytest.mark.parametrize("name", ["../outside/secret.mcap", "ABSOLUTE", "escape/secret.mcap"])
@pytest.mark.slow
def test_train_evaluate_and_study_refuse_a_session_outside_the_dataset(small_dataset: Path, tmp_path: Path,
                                                                        outside: Path, name: str) -> None:
    name = str(outside / "secret.mcap") if name == "ABSOLUTE" else name
    root = _hostile_copy(small_dataset, tmp_path, outside, name)
    model = write_random_model(tmp_path / "model")
    for args in (["train", root, "--out", tmp_path / "m", "--epochs", "1"],
                 ["evaluate", root, "--model", model],
                 ["study", root, "--cv", "subject", "--epochs", "1"]):
        result = run(*args)
        assert result.exit_code == 1, (args, result.output)
        line = one_error_line(result)
        assert "outside the dataset folder" in line or "absolute path" in line, line
        assert SECRET not in result.output
    assert not (tmp_path / "m").exists()


def test_a_dataset_without_a_manifest_ignores_sessions_linked_from_outside(small_dataset: Path, tmp_path: Path) -> None:
    from etouch_tools.learn.dataset import load_dataset

    root = tmp_path / "plain"
    root.mkdir()
    sessions = sorted((small_dataset / "sessions").iterdir())
    for path in sessions[:6]:
        (root / path.name).write_bytes(path.read_bytes())
    (root / "linked.mcap").symlink_to(sessions[-1])
    ds = load_dataset(root, step_ns=125_000_000, sub_steps=25)
    assert sorted(it.file for it in ds.items) == sorted(p.name for p in sessions[:6])


@pytest.mark.parametrize("mapping", [{"0": "a", "+1": "b"}, {"0": "a", " 1": "b"}, {"0": "a", "01": "b"},
                                     {"0": "a", "1": 2}, {"0": "a", "١": "b"}])
def test_label_map_keys_are_parsed_strictly(mapping: dict) -> None:
    with pytest.raises(InvalidDataError):
        names_of_label_map(mapping, where="x")
    assert names_of_label_map({"1": "b", "0": "a"}) == ("a", "b")


def test_a_session_whose_label_map_has_a_signed_key_is_skipped_with_one_line(small_dataset: Path, tmp_path: Path) -> None:
    from etouch_tools.session.reader import SessionReader
    from etouch_tools.session.writer import SessionWriter
    from etouch_tools.learn.dataset import load_dataset

    root = tmp_path / "ds"
    (root / "sessions").mkdir(parents=True)
    _, rows = read_manifest(small_dataset / "manifest.csv")
    for row in rows:
        (root / row["file"]).write_bytes((small_dataset / row["file"]).read_bytes())
    (root / "manifest.csv").write_text((small_dataset / "manifest.csv").read_text())
    victim = root / rows[0]["file"]  # its label map gets the key "+1" (as a hostile dataset would carry)
    with SessionReader(victim) as reader, SessionWriter(tmp_path / "v.mcap") as writer:
        for msg in reader.iter_raw():
            writer.write_raw(msg.topic, msg.data, log_time_ns=msg.log_time_ns, msgtype=msg.msgtype)
        for key, value in reader.metadata().items():
            writer.write_metadata(key, value if key != "label_map" else {"0": "stress", "+1": "neutral"})
    victim.write_bytes((tmp_path / "v.mcap").read_bytes())
    ds = load_dataset(root, step_ns=125_000_000, sub_steps=25)
    assert len(ds.items) == len(rows) - 1
    (skipped,) = ds.skipped
    assert rows[0]["file"] in skipped and "plain numbers" in skipped and "'+1'" in skipped


PACKAGE = Path(__file__).resolve().parents[1] / "etouch_tools"


def _sources():
    return {str(p.relative_to(PACKAGE)): p.read_text(encoding="utf-8") for p in PACKAGE.rglob("*.py")}


def test_one_home_for_the_dataset_folder_names_and_the_atomic_rename() -> None:
    """A second copy coming back fails here: the folder's names live in dataset_dir.py, renames in session/."""
    sources = _sources()
    assert [m for m, text in sources.items() if '"manifest.csv"' in text or "'manifest.csv'" in text] == ["dataset_dir.py"]
    assert [m for m, text in sources.items() if '"label_map.json"' in text] == ["dataset_dir.py"]
    assert [m for m, text in sources.items() if "os.replace(" in text and not m.startswith("session/")] == []
    # CSV readers: manifests (dataset_dir), segment files (label), real-calib's feature tables (calibration)
    assert sorted(m for m, text in sources.items() if "csv.DictReader" in text) == [
        "dataset_dir.py", "ingest/segments.py", "synth/calibration.py"]
