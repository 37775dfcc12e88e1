"""No file read or written outside the dataset and the outputs (issue 25 target, item 4).

Each command runs as a real CLI process under a Python audit hook (`sys.addaudithook`) that logs
every path the process opens (for reading or writing), lists, renames, replaces, removes, links or
creates. The log is checked against a narrow allow-list after the run, with every path resolved
(so a symlink inside the dataset that leads out of it counts as outside):

- reads: the command's own inputs (the dataset or input folder, the model folder), its outputs,
  the Python installation and the venv (stdlib, site-packages), this checkout (the package and its
  `schemas/`), `/proc`, `/dev`, `/sys` (the runtime's own queries: CPU count, urandom) and the
  time-zone database `/usr/share/zoneinfo` (UTC rules, for the decisions' timestamp columns);
- writes: the outputs only, the one temp-file rule of session/atomic.py (a hidden
  `.NAME.<pid>-<token>.etouch-tmp` beside the output NAME), `mkdir -p` of an output's parents,
  and the libraries' code caches (`_library_cache`: numba, tempfile's probe, torch inductor).

The hostile datasets point at a secret folder beside them in every way a manifest can: `../`,
an absolute path, a symlink out of the folder, session files linked in from outside; an existing
output folder whose `sessions` is a symlink out (a `--overwrite` must not delete through it).
What the hook cannot see: files opened by native code (safetensors' Rust reader, C libraries);
those read only paths the Python code hands them, which the hook does see for every other read.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.session.atomic import is_temp_path
from conftest import write_random_model

SECRET = "TOPSECRET-7731"
REPO = Path(__file__).resolve().parents[1]

# The wrapper: open the log before the hook exists (so the log itself is not audited), then log
# with os.write (no audit event) and run the CLI as `python -m etouch_tools` would.
WRAPPER = r'''
import os, sys
fd = os.open(os.environ["ETOUCH_AUDIT_LOG"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
TWO = ("os.rename", "os.replace", "os.link", "os.symlink", "shutil.copyfile", "shutil.copytree", "shutil.move")
ONE = ("os.remove", "os.rmdir", "os.truncate", "os.chmod", "os.chown", "os.utime",
       "shutil.rmtree", "tempfile.mkstemp", "tempfile.mkdtemp")
def at(path, dir_fd):
    """PATH as an absolute name; relative to DIR_FD (as rmtree's fd walk uses) when one is given."""
    if isinstance(path, int):
        return os.readlink(f"/proc/self/fd/{path}")
    path = os.fsdecode(path)
    if isinstance(dir_fd, int) and not os.path.isabs(path):
        return os.path.join(os.readlink(f"/proc/self/fd/{dir_fd}"), path)
    return os.path.abspath(path)
def hook(event, args):
    if event == "open":
        path, mode, flags = args
        w = (mode and any(c in mode for c in "wax+")) or (mode is None and flags & WRITE)
        paths = [("w" if w else "r", path, None)]
    elif event in ("os.rename", "os.replace"):
        paths = [("w", args[0], args[2]), ("w", args[1], args[3])]
    elif event in TWO:
        paths = [("r" if event.startswith("shutil.copy") else "w", args[0], None), ("w", args[1], None)]
    elif event == "os.mkdir":
        paths = [("w", args[0], args[2])]
    elif event in ONE:
        paths = [("w", args[0], args[1] if event in ("os.remove", "os.rmdir") else None)]
    elif event in ("os.listdir", "os.scandir", "glob.glob"):
        paths = [("r", "." if args[0] is None else args[0], None)]
    else:
        return
    for kind, p, dir_fd in paths:
        try:
            p = at(p, dir_fd)
        except (TypeError, ValueError, OSError):
            continue
        os.write(fd, (kind + "\t" + event + "\t" + p + "\n").encode("utf-8", "surrogateescape"))
sys.addaudithook(hook)
import runpy
sys.argv = ["etouch-tools", *sys.argv[1:]]
runpy.run_module("etouch_tools", run_name="__main__", alter_sys=True)
'''

# Read by the interpreter and its libraries, whatever the command: the installation, the venv,
# this checkout, and the kernel's pseudo-files. Nothing else outside the command's own paths.
SYSTEM_ROOTS = tuple(Path(p).resolve() for p in {sys.base_prefix, sys.prefix, str(REPO)}) + (
    Path("/proc"), Path("/dev"), Path("/sys"), Path("/usr/share/zoneinfo"))  # zoneinfo: UTC rules for timestamp columns
# The import system lists every sys.path entry (a .pth may add an editable checkout elsewhere):
# listed for module names, never a file of the command's data.
IMPORT_PATH = tuple(Path(p).resolve() for p in sys.path if os.path.isabs(p) and os.path.isdir(p))


TEMP_DIR = Path(tempfile.gettempdir()).resolve()


def _library_cache(event: str, path: Path) -> bool:
    """The caches the libraries keep, whatever the data: numba's compiled kernels in the package's
    own `__pycache__` (as Python's .pyc: code, never data); `tempfile`'s writability probe (a random
    8-letter name created and removed in the temp dir) and torch's `torchinductor_<user>` folder."""
    if REPO in path.parents and "__pycache__" in path.parts:
        return True
    if path.parent == TEMP_DIR:
        probe = event in ("open", "os.remove") and re.fullmatch(r"[a-z0-9_]{8}", path.name) is not None
        return probe or (event == "os.mkdir" and path.name.startswith("torchinductor_"))
    return False


def _inside(path: Path, roots) -> bool:  # noqa: ANN001
    return any(path == r or r in path.parents for r in roots)


def _is_temp_beside(path: Path, outputs) -> bool:  # noqa: ANN001
    """The one temp rule of session/atomic.py: `.NAME.<pid>-<token>.etouch-tmp` beside NAME (or inside it)."""
    for part in (path, *path.parents):
        for out in outputs:
            if part.parent == out.parent and part.name.startswith(f".{out.name}.") and part.name.endswith(".etouch-tmp"):
                return True
    return False


def _in_temp_folder(path: Path, folders) -> bool:  # noqa: ANN001
    """A one-rule temp (`.X.<...>.etouch-tmp`, file or folder, and what it holds) directly in one of FOLDERS."""
    return any(part.parent in folders and is_temp_path(part) for part in (path, *path.parents))


def audited(*args: str | Path, cwd: Path, inputs: list[Path], outputs: list[Path],
            temp_folders: list[Path] = ()) -> dict:
    """Run the CLI under the audit hook; return exit code, text, and the reads/writes outside the rules.
    `temp_folders`: where one-rule temps may go besides the outputs' folders (info, with no output: the system's)."""
    log = cwd / f".audit-{len(list(cwd.glob('.audit-*')))}.log"
    env = {**os.environ, "ETOUCH_AUDIT_LOG": str(log), "PYTHONDONTWRITEBYTECODE": "1", "COLUMNS": "300",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", WRAPPER, *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)
    outputs = [o.resolve() for o in outputs]
    readable = SYSTEM_ROOTS + tuple(p.resolve() for p in inputs) + tuple(outputs)
    parents = {o.parent for o in outputs}
    bad_reads, bad_writes, seen = set(), set(), []
    for line in log.read_text(encoding="utf-8", errors="surrogateescape").splitlines():
        kind, event, raw = line.split("\t", 2)
        # a remove or rename acts on the name itself (a symlink is unlinked, not followed)
        nofollow = event in ("os.remove", "os.rmdir", "os.rename", "os.replace")
        path = Path(os.path.realpath(Path(raw).parent)) / Path(raw).name if nofollow else Path(os.path.realpath(raw))
        seen.append((kind, path))
        mkdir_p = event == "os.mkdir" and any(path in o.parents for o in outputs)  # parents=True on the way
        # the output's folder is listed (to sweep a killed run's temps) and holds the one-rule temps
        beside = path in parents or _in_temp_folder(path, parents | {t.resolve() for t in temp_folders})
        listed = event in ("os.listdir", "os.scandir") and (path in IMPORT_PATH or path == cwd.resolve())  # `-c`: sys.path[0]
        allowed = _inside(path, outputs) or _is_temp_beside(path, outputs) or mkdir_p or beside
        if kind == "w" and not (allowed or _library_cache(event, path)):
            bad_writes.add(f"{event} {raw}")
        if kind == "r" and not (_inside(path, readable) or beside or listed):
            bad_reads.add(f"{event} {raw}")
    return {"code": proc.returncode, "text": proc.stdout + proc.stderr, "bad_reads": sorted(bad_reads),
            "bad_writes": sorted(bad_writes), "seen": seen}


def assert_contained(run: dict, outside: Path) -> None:
    assert run["bad_writes"] == [], run["bad_writes"]
    assert run["bad_reads"] == [], run["bad_reads"]
    touched = [p for _k, p in run["seen"] if p == outside or outside in p.parents]
    assert touched == [], touched
    assert "Traceback" not in run["text"], run["text"]
    assert SECRET not in run["text"], run["text"]


def assert_secret_absent(folder: Path) -> None:
    for path in folder.rglob("*") if folder.exists() else ():
        if path.is_file() and not path.is_symlink():
            assert SECRET.encode() not in path.read_bytes(), path


# -- fixtures -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("contain")


@pytest.fixture(scope="module")
def small_dataset(base: Path) -> Path:
    root = base / "ds"
    result = CliRunner().invoke(app, ["synth", "dataset", str(root), "--per-class", "5", "--subjects", "3",
                                      "--duration-s", "1"])
    assert result.exit_code == 0, result.output
    return root


@pytest.fixture(scope="module")
def outside(base: Path, small_dataset: Path) -> Path:
    """Secrets beside the datasets: a capture, a CSV, a real session, a label map."""
    out = base / "outside"
    out.mkdir()
    np.savez(out / "secret.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 10.0)
    (out / "secret.csv").write_text(f"time_s,p0,p1\n0,1,2\n0.1,{SECRET},3\n")
    shutil.copy(next((small_dataset / "sessions").iterdir()), out / "secret.mcap")
    (out / "label_map.json").write_text(f'{{"0": "{SECRET}"}}')
    return out


@pytest.fixture(scope="module")
def model(base: Path) -> Path:
    return write_random_model(base / "model")


def _case_dir(base: Path, name: str) -> Path:
    path = base / name
    path.mkdir()
    return path


# -- the checker itself catches an outside read and write -----------------------------------


@pytest.mark.slow
def test_the_audit_sees_reads_and_writes(base: Path, outside: Path, small_dataset: Path) -> None:
    """Control: naming the secret directly is seen as an outside read; the dataset's own files are seen."""
    cwd = _case_dir(base, "control")
    run = audited("info", outside / "secret.mcap", cwd=cwd, inputs=[small_dataset], outputs=[cwd / "none"])
    assert run["code"] == 0, run["text"]
    assert any("secret.mcap" in r for r in run["bad_reads"]), run["bad_reads"]
    run = audited("dataset", *sorted((small_dataset / "sessions").iterdir())[:1], "-o", outside / "ds-out",
                  cwd=cwd, inputs=[small_dataset], outputs=[cwd / "none"])
    assert run["bad_writes"], run  # writing into the secret folder is flagged
    shutil.rmtree(outside / "ds-out", ignore_errors=True)
    for leftover in outside.glob(".ds-out.*"):
        shutil.rmtree(leftover, ignore_errors=True)


# -- import: captures named outside the dataset ---------------------------------------------


@pytest.mark.parametrize("name", ["../outside/secret.npz", "ABSOLUTE", "escape/secret.npz", "../outside/secret.csv",
                                  "linked.npz"])
@pytest.mark.slow
def test_import_reads_nothing_outside_the_dataset(base: Path, outside: Path, name: str) -> None:
    cwd = _case_dir(base, f"import-{abs(hash(name))}")
    src = cwd / "src"
    src.mkdir()
    (src / "escape").symlink_to(outside)
    (src / "linked.npz").symlink_to(outside / "secret.npz")
    np.savez(src / "ok.npz", pressure=np.ones((10, 2, 2), np.float32), time_s=np.arange(10) / 10.0)
    name = str(outside / "secret.npz") if name == "ABSOLUTE" else name
    (src / "manifest.csv").write_text(f"file,label,subject\nok.npz,stress,s1\n{name},stress,s1\n")
    run = audited("import", src, "-o", cwd / "out", cwd=cwd, inputs=[src], outputs=[cwd / "out"])
    assert_contained(run, outside)
    assert run["code"] != 0, run["text"]  # a refused row is a problem, not silence
    assert "outside the dataset folder" in run["text"] or "absolute path" in run["text"], run["text"]
    assert sorted(p.name for p in (cwd / "out" / "sessions").iterdir()) == ["ok.mcap"]
    assert_secret_absent(cwd / "out")


# -- train / evaluate / study: sessions named outside the dataset ----------------------------


def _hostile_dataset(small_dataset: Path, root: Path, outside: Path, name: str) -> Path:
    (root / "sessions").mkdir(parents=True)
    for path in (small_dataset / "sessions").iterdir():
        shutil.copy(path, root / "sessions" / path.name)
    (root / "escape").symlink_to(outside)
    (root / "sessions" / "linked.mcap").symlink_to(outside / "secret.mcap")
    rows = (small_dataset / "manifest.csv").read_text().splitlines()
    rows.append(f"{name},stress,d0-s00,0,train,punch")
    (root / "manifest.csv").write_text("\n".join(rows) + "\n")
    return root


@pytest.mark.parametrize("name", ["../outside/secret.mcap", "ABSOLUTE", "escape/secret.mcap", "sessions/linked.mcap"])
@pytest.mark.slow
def test_train_evaluate_study_read_nothing_outside_the_dataset(base: Path, small_dataset: Path, outside: Path,
                                                               model: Path, name: str) -> None:
    cwd = _case_dir(base, f"train-{abs(hash(name))}")
    name = str(outside / "secret.mcap") if name == "ABSOLUTE" else name
    root = _hostile_dataset(small_dataset, cwd / "ds", outside, name)
    for args, outputs in ((["train", root, "--out", cwd / "m", "--epochs", "1"], [cwd / "m"]),
                          (["evaluate", root, "--model", model], []),
                          (["study", root, "--cv", "subject", "--epochs", "1"], [])):
        run = audited(*args, cwd=cwd, inputs=[root, model], outputs=outputs or [cwd / "none"])
        assert_contained(run, outside)
        assert run["code"] == 1, (args, run["text"])
        assert "outside the dataset folder" in run["text"] or "absolute path" in run["text"], run["text"]
    assert not (cwd / "m").exists()


@pytest.mark.slow
def test_train_on_a_clean_dataset_reads_only_the_dataset(base: Path, small_dataset: Path, outside: Path) -> None:
    """The valid path under the same audit: it reads the dataset's sessions (seen) and nothing outside."""
    cwd = _case_dir(base, "train-clean")
    run = audited("train", small_dataset, "--out", cwd / "m", "--epochs", "1", "--split", "stratified", cwd=cwd, inputs=[small_dataset],
                  outputs=[cwd / "m"])
    assert run["code"] == 0, run["text"]
    assert_contained(run, outside)
    sessions = {p.resolve() for p in (small_dataset / "sessions").iterdir()}
    assert sessions <= {p for k, p in run["seen"] if k == "r"}  # the hook saw every session read
    assert (cwd / "m" / "model.json").is_file()


# -- dataset / label / classify: writes stay in the outputs ----------------------------------


@pytest.mark.slow
def test_dataset_overwrite_never_deletes_through_a_symlink(base: Path, small_dataset: Path, outside: Path) -> None:
    cwd = _case_dir(base, "dataset")
    out = cwd / "out"
    out.mkdir()
    (out / "sessions").symlink_to(outside)  # an existing output whose sessions lead out
    (out / "manifest.csv").write_text("file,label,subject\n")
    before = sorted(p.name for p in outside.iterdir())
    sessions = sorted((small_dataset / "sessions").iterdir())[:2]
    run = audited("dataset", *sessions, "-o", out, "--overwrite", cwd=cwd, inputs=sessions, outputs=[out])
    assert run["code"] == 0, run["text"]
    assert_contained(run, outside)
    assert sorted(p.name for p in outside.iterdir()) == before  # nothing deleted out there
    assert (out / "manifest.csv").read_text().count("\n") >= 2
    assert_secret_absent(out)


@pytest.mark.slow
def test_label_writes_only_its_output(base: Path, small_dataset: Path, outside: Path) -> None:
    cwd = _case_dir(base, "label")
    session = sorted((small_dataset / "sessions").iterdir())[0]
    segments = cwd / "s.csv"
    segments.write_text("start_s,end_s,label\n0,0.5,rest\n")
    run = audited("label", session, "--segments", segments, "-o", cwd / "l.mcap", cwd=cwd,
                  inputs=[session, segments], outputs=[cwd / "l.mcap"])
    assert run["code"] == 0, run["text"]
    assert_contained(run, outside)
    assert (cwd / "l.mcap").stat().st_size > 0


@pytest.mark.slow
def test_classify_writes_only_its_output(base: Path, small_dataset: Path, outside: Path, model: Path) -> None:
    cwd = _case_dir(base, "classify")
    session = sorted((small_dataset / "sessions").iterdir())[0]
    run = audited("classify", session, "--model", model, "-o", cwd / "c.mcap", cwd=cwd,
                  inputs=[session, model], outputs=[cwd / "c.mcap"])
    assert run["code"] in (0, 3), run["text"]
    assert_contained(run, outside)
    assert (cwd / "c.mcap").stat().st_size > 0
    folder = sorted((small_dataset / "sessions").iterdir())[:2]
    src = cwd / "in"
    src.mkdir()
    for path in folder:
        shutil.copy(path, src / path.name)
    out, dec = cwd / "out", cwd / "dec"
    run = audited("classify", src, "--out-dir", out, "--model", model, "--decisions", dec, "--skip-existing",
                  cwd=cwd, inputs=[src, model], outputs=[out, dec])
    assert run["code"] in (0, 3), run["text"]
    assert_contained(run, outside)
    assert len(list(out.glob("*.mcap"))) == 2 and (dec / "sessions.parquet").is_file()


@pytest.mark.slow
def test_classify_refuses_a_model_whose_files_lead_out(base: Path, small_dataset: Path, outside: Path,
                                                       model: Path) -> None:
    """A model folder from elsewhere whose card is a symlink out: the secret's content never shows."""
    cwd = _case_dir(base, "classify-link")
    linked = cwd / "model"
    shutil.copytree(model, linked)
    (linked / "model.json").unlink()
    (linked / "model.json").symlink_to(outside / "label_map.json")
    session = sorted((small_dataset / "sessions").iterdir())[0]
    run = audited("classify", session, "--model", linked, "-o", cwd / "c.mcap", cwd=cwd,
                  inputs=[session, linked], outputs=[cwd / "c.mcap"])
    assert run["code"] != 0, run["text"]
    assert SECRET not in run["text"], run["text"]
    assert "Traceback" not in run["text"], run["text"]
    assert not (cwd / "c.mcap").exists()


# -- a file-compressed bag: decompressed into a temp beside the output, removed after ----------


def _file_compressed_bag(root: Path) -> Path:
    import zstandard

    from foreign_bags import write_multiarray_bag

    bag = root / "fz"
    write_multiarray_bag(bag, n=40, storage="sqlite3", rows=4, cols=4)
    db3 = next(bag.glob("*.db3"))
    (bag / (db3.name + ".zstd")).write_bytes(zstandard.ZstdCompressor().compress(db3.read_bytes()))
    db3.unlink()
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace(f"- {db3.name}", f"- {db3.name}.zstd")
    meta.write_text(text.replace("compression_format: ''", "compression_format: zstd").replace("compression_mode: ''", "compression_mode: FILE"))
    return bag


@pytest.mark.slow
def test_a_file_compressed_bag_is_decompressed_beside_the_output(base: Path, outside: Path) -> None:
    cwd = _case_dir(base, "fz")
    bag = _file_compressed_bag(cwd / "in")
    out = cwd / "outs" / "out"
    out.parent.mkdir()
    run = audited("import", bag, "-o", out, "--topic", "/skin/pressure", cwd=cwd, inputs=[bag], outputs=[out])
    assert run["code"] == 0, run["text"]
    assert_contained(run, outside)
    temps = {p for k, p in run["seen"] if k == "w" and _in_temp_folder(p, {out.parent.resolve()})}
    assert temps  # the decompressed copy was written, beside the output
    assert [p.name for p in out.parent.iterdir()] == ["out"]  # and removed
    run = audited("info", bag, cwd=cwd, inputs=[bag], outputs=[cwd / "none"], temp_folders=[TEMP_DIR])
    assert run["code"] == 0, run["text"]
    assert_contained(run, outside)  # info has no output: its temp goes to the system's temp dir, and only there
