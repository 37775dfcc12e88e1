"""`classify --engine ray` on real Ray: an embedded local instance, and a two-node cluster (a head and
a worker node started as separate `ray start --block` processes on 127.0.0.1), token auth on; and
the faults a fleet meets: a worker killed mid-file, an address where an HTTP server or a raylet
listens, an output directory the workers cannot write, a second run with `--skip-existing`.
Each is one line (or a note) within seconds, and Ray's own log lines stay off the console.

One cluster for the whole module; everything it started is ended by process id in the fixture.
The nodes run with --node-ip-address 127.0.0.1 and the drivers with RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0
(their node address 127.0.0.1, not this machine's network address).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

from conftest import make_block, write_random_model, write_session  # noqa: E402

from etouch_tools.fleet.digest import content_digest  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow
TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)(?:-[0-9a-f]+\.etouch-tmp|\.tmp)$")  # a writer's temp file
RAY_LOG_LINE = re.compile(r"^\[\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ [A-Z] \d+ \d+\]")  # Ray's C++ log format


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(*args: str, env: dict[str, str], timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "etouch_tools", *args], env=_loopback(env), capture_output=True, text=True,
                          timeout=timeout)


def _loopback(env: dict[str, str]) -> dict[str, str]:
    """A driver whose Ray node address is 127.0.0.1 (Ray's default is this machine's network address).
    Only for drivers: `ray start --address` refuses to join a cluster with it set."""
    return {**env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


@pytest.fixture(scope="module")
def token_env(tmp_path_factory) -> dict[str, str]:
    """The environment every Ray process of these tests shares. The token is made as docs/fleet.md
    says (`ray get-auth-token --generate` writes ~/.ray/auth_token), under a throwaway HOME, and
    handed to every node and client by RAY_AUTH_TOKEN_PATH; authentication stays on."""
    home = tmp_path_factory.mktemp("home")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(HOME=str(home), PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0")
    ray_bin = str(Path(sys.executable).with_name("ray"))
    subprocess.run([ray_bin, "get-auth-token", "--generate"], env=env, capture_output=True, check=True, timeout=60)
    token = home / ".ray" / "auth_token"
    assert len(token.read_text().strip()) == 64
    env["RAY_AUTH_TOKEN_PATH"] = str(token)
    return env


def _ray_start(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    ray_bin = Path(sys.executable).with_name("ray")
    return subprocess.Popen([str(ray_bin), "start", "--block", "--disable-usage-stats", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def _end_tree(proc: subprocess.Popen) -> None:
    """SIGTERM the `ray start --block` process and every process under it, then SIGKILL what is left."""
    try:
        tree = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        tree = []
    for p in tree:
        try:
            p.terminate()
        except psutil.NoSuchProcess:
            pass
    _, alive = psutil.wait_procs(tree, timeout=15)
    for p in alive:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    proc.wait(timeout=10)


def _wait_for_nodes(address: str, n: int, env: dict[str, str]) -> None:
    code = (f"import ray, time\nray.init(address={address!r}, logging_level='ERROR')\n"
            f"t = time.time()\nwhile sum(x['Alive'] for x in ray.nodes()) < {n} and time.time() - t < 90: time.sleep(0.5)\n"
            f"print(sum(x['Alive'] for x in ray.nodes()))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=150)
    assert out.stdout.strip().endswith(str(n)), out.stderr[-2000:]


HEAD_RAYLET_PORT: list[int] = []  # the head's raylet (node manager) port, for the wrong-port test


@pytest.fixture(scope="module")
def two_nodes(token_env):
    """A head (1 CPU) and a worker node (1 CPU) as separate processes; yields the head's address."""
    port, raylet = _free_port(), _free_port()
    HEAD_RAYLET_PORT.append(raylet)
    address = f"127.0.0.1:{port}"
    temp = tempfile.mkdtemp(prefix="rayh", dir="/tmp")  # short: Ray's socket paths live under it
    procs = []
    try:
        procs.append(_ray_start(["--head", "--node-ip-address", "127.0.0.1", "--port", str(port), "--num-cpus", "1",
                                 "--node-manager-port", str(raylet), "--include-dashboard", "false", "--temp-dir", temp], token_env))
        time.sleep(3)
        procs.append(_ray_start(["--address", address, "--node-ip-address", "127.0.0.1", "--num-cpus", "1"], token_env))
        _wait_for_nodes(address, 2, token_env)
        yield address
    finally:
        for proc in reversed(procs):
            _end_tree(proc)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """Four sessions of different lengths (120 s the longest, so a worker can be caught mid-file)."""
    d = tmp_path_factory.mktemp("sessions")
    for i, seconds in enumerate((120, 90, 60, 30)):
        write_session(d / f"s{i}.mcap", make_block(200 * seconds, seed=i))
    return d


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    return write_random_model(tmp_path_factory.mktemp("model") / "m")


@pytest.fixture(scope="module")
def reference(folder, model_dir, tmp_path_factory, token_env) -> dict[str, str]:
    """`--jobs 1`'s outputs, as content digests."""
    out = tmp_path_factory.mktemp("ref")
    r = _cli("classify", str(folder), "--out-dir", str(out), "--model", str(model_dir), "--jobs", "1", env=token_env)
    assert r.returncode == 0, r.stderr
    return {p.name: content_digest(p) for p in out.glob("*.etouch.mcap")}


def _digests(d: Path) -> dict[str, str]:
    return {p.name: content_digest(p) for p in d.glob("*.etouch.mcap")}


def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if TEMP.match(p.name))


def test_local_ray_equals_jobs_and_a_bad_file_fails_alone(folder, model_dir, reference, tmp_path, token_env) -> None:
    """No --address: an embedded local Ray instance; same results as --jobs 1, bad file named, decisions."""
    mixed = tmp_path / "mixed"
    shutil.copytree(folder, mixed)
    (mixed / "broken.mcap").write_text("not an mcap file\n")
    out, dec = tmp_path / "out", tmp_path / "dec"
    r = _cli("classify", str(mixed), "--engine", "ray", "--workers", "2", "--out-dir", str(out), "--model", str(model_dir),
             "--decisions", str(dec), env=token_env)
    assert r.returncode == 1
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "broken.mcap" in errors[0] and "not an MCAP file" in errors[0]
    assert not [line for line in r.stderr.splitlines() if RAY_LOG_LINE.match(line)], r.stderr
    assert _digests(out) == reference
    assert _leftovers(out) == []
    import duckdb

    rows = duckdb.sql(f"select count(*) from read_parquet('{dec}/decisions/**/*.parquet', hive_partitioning=true)").fetchall()[0][0]
    windows = duckdb.sql(f"select sum(decisions), count(*) from '{dec}/sessions.parquet'").fetchall()[0]
    assert rows == windows[0] and windows[1] == 4


def test_classify_many_from_python(folder, model_dir, reference, tmp_path, token_env, monkeypatch) -> None:
    """docs/fleet.md's Python block: classify_many(..., engine="ray", workers=2, decisions=...) in this process."""
    from etouch_tools.fleet import classify_many
    from etouch_tools.snn import load_model

    for key, value in _loopback(token_env).items():
        if key.startswith("RAY_"):
            monkeypatch.setenv(key, value)
    starts = []
    reports = classify_many([folder], model=load_model(model_dir), model_dir=model_dir, out_dir=tmp_path / "classified",
                            engine="ray", workers=2, decisions=tmp_path / "decisions", on_start=starts.append)
    assert [r.ok for r in reports] == [True] * 4 and starts[0].where == "2 Ray worker(s) on 1 node(s)"
    assert _digests(tmp_path / "classified") == reference
    assert (tmp_path / "decisions" / "sessions.parquet").is_file()


def test_two_nodes_classify_with_a_worker_killed_mid_file(two_nodes, folder, model_dir, reference, tmp_path, token_env) -> None:
    """docs/fleet.md, "Several machines", on one machine: the fixtures run `ray get-auth-token --generate`,
    `ray start --head --port P --num-cpus 1` and `ray start --address 127.0.0.1:P --num-cpus 1`; this runs
    `etouch-tools classify ... --engine ray --address 127.0.0.1:P --workers 2 --out-dir ... --decisions ...`
    and SIGKILLs a worker while it writes a file."""
    out, report = tmp_path / "out", tmp_path / "report.json"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "etouch_tools", "classify", str(folder), "--engine", "ray",
                             "--address", two_nodes, "--workers", "2", "--out-dir", str(out), "--model", str(model_dir),
                             "--decisions", str(tmp_path / "dec"), "--report", str(report)],
                            env=_loopback(token_env), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.time() + 180
    while killed is None and proc.poll() is None and time.time() < deadline:
        for p in out.iterdir():  # a temp file: a worker is writing that file right now
            m = TEMP.match(p.name)
            try:
                if m and "ray::" in " ".join(psutil.Process(int(m.group("pid"))).cmdline()):
                    os.kill(int(m.group("pid")), signal.SIGKILL)
                    killed = m.group("name")
                    break
            except (psutil.NoSuchProcess, ProcessLookupError):
                continue  # that attempt just finished
        time.sleep(0.005)
    stdout, stderr = proc.communicate(timeout=240)
    assert killed is not None, "no worker was caught mid-file"
    assert proc.returncode == 0, stderr
    assert "2 Ray worker(s) on 2 node(s)" in stderr
    assert _digests(out) == reference  # every file once, the killed one retried
    assert _leftovers(out) == []
    fragments = sorted((tmp_path / "dec" / "decisions").rglob("*.parquet"))
    assert len(fragments) == 4 and not list((tmp_path / "dec").rglob("*.tmp"))
    # the retry is reported: a note in --report and a warning on the console; Ray's own lines are not there
    retried = [r for r in json.loads(report.read_text()) if any(n.startswith("retried:") for n in r["notes"])]
    assert [Path(r["output"]).name for r in retried] == [killed]
    assert sum("retried:" in line for line in stderr.splitlines()) == 1
    assert not [line for line in stderr.splitlines() if RAY_LOG_LINE.match(line)], stderr


def test_skip_existing_does_no_work_the_second_time(two_nodes, folder, model_dir, tmp_path, token_env) -> None:
    out = tmp_path / "out"
    args = ["classify", str(folder), "--engine", "ray", "--address", two_nodes, "--out-dir", str(out), "--model",
            str(model_dir), "--skip-existing"]
    assert _cli(*args, env=token_env).returncode == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.etouch.mcap")}
    second = _cli(*args, env=token_env)
    assert second.returncode == 0, second.stderr
    after = {p.name: p.stat().st_mtime_ns for p in out.glob("*.etouch.mcap")}
    assert after == before and "4 of 4 file(s) skipped" in second.stderr
    assert "Ray worker" not in second.stderr  # nothing to do: no engine started


def test_output_directory_workers_cannot_write_is_one_line(two_nodes, folder, model_dir, tmp_path, token_env) -> None:
    out = tmp_path / "locked"
    out.mkdir()
    locked = _lock(out)
    try:
        r = _cli("classify", str(folder), "--engine", "ray", "--address", two_nodes, "--out-dir", str(out), "--model",
                 str(model_dir), env=token_env)
    finally:
        _unlock(out, locked)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("error:") and "not writable" in lines[-1] and str(out) in lines[-1]
    assert sum(line.startswith("error:") for line in lines) == 1
    assert list(out.iterdir()) == []


def _lock(d: Path) -> str:
    """Make `d` unwritable: chmod for a normal user; root ignores modes, so the immutable flag."""
    if os.geteuid() != 0:
        d.chmod(0o500)
        return "chmod"
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(d)]).returncode != 0:
        pytest.skip("running as root without chattr +i: cannot make a directory unwritable")
    return "chattr"


def _unlock(d: Path, how: str) -> None:
    if how == "chmod":
        d.chmod(0o700)
    else:
        subprocess.run(["chattr", "-i", str(d)], check=True)


def _one_fault_line(r: subprocess.CompletedProcess, out: Path) -> str:
    """The run failed with exactly one line on the console, and created no output directory."""
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    assert not out.exists()
    return lines[0]


# Each fault must be one line within 30 s (the subprocess timeout); these are bounds, not timings.
FAULT_TIMEOUT_S = 30


def test_unreachable_address_is_one_line(folder, model_dir, tmp_path, token_env) -> None:
    out = tmp_path / "o"
    r = _cli("classify", str(folder), "--engine", "ray", "--address", f"127.0.0.1:{_free_port()}", "--out-dir",
             str(out), "--model", str(model_dir), env=token_env, timeout=FAULT_TIMEOUT_S)
    assert "cannot reach a Ray cluster" in _one_fault_line(r, out)


def test_an_http_server_on_the_address_port_is_one_line(folder, model_dir, tmp_path, token_env) -> None:
    """Something that is not Ray listens there: ray.init alone would retry for minutes."""
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"], cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_port(port)
        out = tmp_path / "o"
        r = _cli("classify", str(folder), "--engine", "ray", "--address", f"127.0.0.1:{port}", "--out-dir", str(out),
                 "--model", str(model_dir), env=token_env, timeout=FAULT_TIMEOUT_S)
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert "something that is not a Ray cluster answers there" in _one_fault_line(r, out)


def test_a_raylet_port_is_one_line(two_nodes, folder, model_dir, tmp_path, token_env) -> None:
    """Another Ray port (the head's raylet) answers gRPC but is no GCS: one line, no Ray warnings."""
    out = tmp_path / "o"
    r = _cli("classify", str(folder), "--engine", "ray", "--address", f"127.0.0.1:{HEAD_RAYLET_PORT[0]}", "--out-dir",
             str(out), "--model", str(model_dir), env=token_env, timeout=FAULT_TIMEOUT_S)
    assert "not a Ray head's GCS" in _one_fault_line(r, out)


def test_a_wrong_token_is_one_line(two_nodes, folder, model_dir, tmp_path, token_env) -> None:
    out = tmp_path / "o"
    wrong = tmp_path / "wrong_token"
    wrong.write_text("0" * 64)
    r = _cli("classify", str(folder), "--engine", "ray", "--address", two_nodes, "--out-dir", str(out), "--model",
             str(model_dir), env={**token_env, "RAY_AUTH_TOKEN_PATH": str(wrong)}, timeout=FAULT_TIMEOUT_S)
    assert "refused this client's token" in _one_fault_line(r, out)


def _wait_for_port(port: int) -> None:
    deadline = time.time() + 30
    while time.time() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    pytest.fail(f"nothing listens on 127.0.0.1:{port}")
