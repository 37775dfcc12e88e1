"""Local unless asked: every server the tool starts listens on 127.0.0.1; `--bind ADDR` opens it and
one console line says the session is reachable from the network (issue 21, item 7).

The real processes are checked: their listening sockets (psutil), not the options passed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import psutil
import pytest

from etouch_tools.netbind import exposed_line, local_host, reachable_addresses
from etouch_tools.view.screenshot import free_port
from view_sessions import write_view_session

CLI = [sys.executable, "-m", "etouch_tools"]
ENV = {**os.environ, "DISPLAY": "", "WAYLAND_DISPLAY": ""}


def _listening(proc: psutil.Process) -> set[tuple[str, int]]:
    """(address, port) of every listening TCP socket of the process and its children."""
    found = set()
    for p in [proc, *proc.children(recursive=True)]:
        try:
            found |= {(c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN}
        except psutil.NoSuchProcess:
            pass
    return found


def _serve(path, *extra: str) -> tuple[subprocess.Popen, list[str], set[tuple[str, int]], int, int]:
    web_port, grpc_port = free_port(), free_port()
    proc = subprocess.Popen([*CLI, "view", str(path), "--serve-web", "--web-port", str(web_port), "--grpc-port", str(grpc_port), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV)
    lines: list[str] = []
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not any(ln.startswith("gRPC:") for ln in lines):
        line = proc.stdout.readline()
        assert line or proc.poll() is None, "".join(lines)
        lines.append(line)
    listening: set[tuple[str, int]] = set()
    while time.monotonic() < deadline and not {web_port, grpc_port} <= {p for _, p in listening}:
        listening = _listening(psutil.Process(proc.pid))
        time.sleep(0.2)
    return proc, lines, listening, web_port, grpc_port


def _stop(proc: subprocess.Popen) -> str:
    children = psutil.Process(proc.pid).children(recursive=True)
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    gone, alive = psutil.wait_procs(children, timeout=15)
    assert not alive, f"left running after SIGTERM: {alive}"  # the web viewer process stops with the view
    return out


@pytest.fixture
def session(tmp_path):
    path = tmp_path / "served.etouch.mcap"
    write_view_session(path, segments=(("affection", 1.0),), seed=2)
    return path


@pytest.mark.slow
def test_serve_web_listens_on_loopback_only_by_default(session) -> None:
    proc, lines, listening, web_port, grpc_port = _serve(session)
    try:
        assert {web_port, grpc_port} <= {p for _, p in listening}, (listening, "".join(lines))
        assert {ip for _, ip in [(p, ip) for ip, p in listening]} == {"127.0.0.1"}, listening
        assert not any("reachable from the network" in ln for ln in lines), "".join(lines)
    finally:
        out = _stop(proc)
    assert "stopped" in out


@pytest.mark.slow
def test_serve_web_bind_opens_both_servers_and_says_so_once(session) -> None:
    proc, lines, listening, web_port, grpc_port = _serve(session, "--bind", "0.0.0.0")
    try:
        assert ("0.0.0.0", web_port) in listening and ("0.0.0.0", grpc_port) in listening, listening
    finally:
        out = "".join(lines) + _stop(proc)
    said = [ln for ln in out.splitlines() if "reachable from the network" in ln]
    assert len(said) == 1, out
    assert "bound to 0.0.0.0" in said[0] and f":{web_port}/?url=" in said[0]


def test_spawned_viewer_is_asked_to_bind_loopback(monkeypatch) -> None:
    """`view --spawn` and `record --view rerun` start the native viewer, whose gRPC server Rerun
    binds to every interface unless told otherwise."""
    import rerun_bindings

    from etouch_tools.view.targets import RerunTarget

    calls = []
    monkeypatch.setattr(rerun_bindings, "spawn", lambda **kw: calls.append(kw))

    class Rec:
        def connect_grpc(self, url, default_blueprint=None):
            calls.append(url)

    RerunTarget.parse("spawn")(Rec(), None)
    RerunTarget.parse("spawn", bind="10.1.2.3")(Rec(), None)
    assert calls[0]["extra_args"] == ["--bind", "127.0.0.1"] and calls[1] == "rerun+http://127.0.0.1:9876/proxy"
    assert calls[2]["extra_args"] == ["--bind", "10.1.2.3"] and calls[3] == "rerun+http://10.1.2.3:9876/proxy"


def test_record_live_rerun_view_bound_elsewhere_is_announced() -> None:
    from etouch_tools.app.live import open_view

    sink, note = open_view("rerun", class_names=(), responses=(), bind="0.0.0.0")
    assert sink.target.bind == "0.0.0.0" and "reachable from the network" in note
    sink, note = open_view("rerun", class_names=(), responses=(), bind="127.0.0.1")
    assert sink.target.bind == "127.0.0.1" and note == ""


def test_exposed_line_names_where_from() -> None:
    assert exposed_line("127.0.0.1", "x") is None and exposed_line("localhost", "x") is None
    assert local_host("0.0.0.0") == "127.0.0.1" and local_host("10.0.0.7") == "10.0.0.7"
    line = exposed_line("10.0.0.7", "the web viewer")
    assert line.startswith("the web viewer: bound to 10.0.0.7: the session is reachable from the network, at 10.0.0.7")
    assert "127.0.0.1" not in reachable_addresses("0.0.0.0")


@pytest.mark.parametrize("which", ["--grpc-port", "--web-port"])
@pytest.mark.slow
def test_a_taken_port_is_one_line_not_a_false_address(session, which) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        other = free_port()
        ports = {"--grpc-port": port, "--web-port": other} if which == "--grpc-port" else {"--grpc-port": other, "--web-port": port}
        res = subprocess.run([*CLI, "view", str(session), "--serve-web", *[str(x) for kv in ports.items() for x in kv]],
                             capture_output=True, text=True, timeout=90, env=ENV)
    assert res.returncode == 1, res.stdout + res.stderr
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and f"({which})" in errors[0] and f"127.0.0.1:{port}" in errors[0], res.stderr
    assert "Traceback" not in res.stderr and "web viewer: http" not in res.stdout


@pytest.mark.parametrize("command", [["view", "X.mcap", "--serve-web"], ["record", "-o", "X.mcap", "--fast"]])
def test_a_bind_that_is_no_address_is_a_usage_error(tmp_path, command) -> None:
    from typer.testing import CliRunner

    from etouch_tools.cli import app

    result = CliRunner().invoke(app, [*[str(tmp_path / c) if c == "X.mcap" else c for c in command], "--bind", "nonsense"])
    assert result.exit_code == 2 and "not an IP address" in result.output, result.output
    assert not list(tmp_path.iterdir())


def test_opening_a_saved_view_binds_the_viewer_to_loopback(monkeypatch, tmp_path) -> None:
    """`demo` opens its .rrd with `rerun FILE`, whose viewer listens for SDKs on 0.0.0.0:9876 unless told."""
    import shutil as shutil_mod

    import etouch_tools.view.targets as targets

    started = []
    monkeypatch.setattr(shutil_mod, "which", lambda name: "/usr/bin/rerun")
    monkeypatch.setattr(subprocess, "Popen", lambda args, **kw: started.append(args))
    assert targets.open_rrd(tmp_path / "demo.rrd")
    assert started == [["/usr/bin/rerun", "--bind", "127.0.0.1", str(tmp_path / "demo.rrd")]]
