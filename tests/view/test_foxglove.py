"""Foxglove: the session layout (docs/foxglove-layout.json) against a real classified demo file,
its user scripts run by a real JavaScript engine, and `record --view foxglove` served over the
Foxglove WebSocket protocol to a real WebSocket client.

Foxglove's own app is not run: its web app is served from foxglove.dev and its desktop app is a
download from there, neither reachable from this machine (only PyPI, Debian and npm are), so the
layout is checked here against the file it is meant to open.
"""

from __future__ import annotations

import json
import re
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from etouch_tools import wellknown as wk
from etouch_tools.session import codec
from etouch_tools.session.reader import SessionReader
from tests.app.test_live_udp import CLI, ENV

from conftest import write_random_model

REPO = Path(__file__).resolve().parents[2]
LAYOUT = REPO / "docs" / "foxglove-layout.json"


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    """The demo's classified session (shorter script), made by the demo's own function."""
    from etouch_tools.app.demo import run_demo

    return run_demo(tmp_path_factory.mktemp("demo"), script="neutral:6,stress:6", seed=7).classified


def _paths(node, out: list[str]) -> list[str]:
    """Every topic or message path a panel names."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("value", "topicPath", "imageTopic", "topicToRender") and isinstance(value, str):
                out.append(value)
            else:
                _paths(value, out)
    elif isinstance(node, list):
        for item in node:
            _paths(item, out)
    return out


def _resolve(msg, path: str):
    """`field.sub[3]` on a decoded message."""
    for part in path.split("."):
        name, _, index = part.partition("[")
        msg = getattr(msg, name)
        if index:
            msg = msg[int(index.rstrip("]"))]
    return msg


def test_the_layout_file_is_the_generated_one() -> None:
    pytest.importorskip("foxglove", reason="the [foxglove] extra builds the layout")
    from etouch_tools.view.foxglove import layout_json

    assert LAYOUT.read_text(encoding="utf-8") == layout_json(), "run python scripts/make_foxglove_layout.py"


def test_every_topic_and_field_of_the_layout_is_in_the_demo_file(demo_file) -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    outputs = {re.search(r'export const output = "([^"]+)"', s["sourceCode"]).group(1): s for s in layout["userScripts"].values()}
    with SessionReader(demo_file) as r:
        channels = r.channels()
        first = {t: next(iter(r.decoded(t)))[1] for t in channels if channels[t][1]}
    paths = _paths(layout["content"], [])
    assert len(paths) >= 12
    for path in paths:
        topic, _, field = path.partition(".")
        if topic in outputs:  # a script's output: its inputs must be in the file
            for source in re.findall(r'export const inputs = \[([^\]]+)\]', outputs[topic]["sourceCode"])[0].split(","):
                assert source.strip().strip('"') in first, source
            continue
        assert topic in first, f"{path}: no {topic} in the demo file"
        if field:
            _resolve(first[topic], field)  # raises when the field is not in the message type


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _foxglove_message(msg) -> dict:
    """A decoded message as Foxglove gives it to a script: times as {sec, nsec}, float32[] typed."""
    out = {}
    for name in msg.__dataclass_fields__:
        value = getattr(msg, name)
        if name == "header":
            value = {"stamp": _stamp(codec.stamp_ns(value)), "frame_id": value.frame_id}
        elif isinstance(value, np.ndarray):
            value = {"float32": value.astype(float).tolist()} if value.dtype == np.float32 else value.tolist()
        elif isinstance(value, (np.integer, np.floating)):
            value = value.item()
        out[name] = value
    return out


HARNESS = """
import { readFileSync } from "node:fs";
const script = await import(process.argv[2]);
const events = JSON.parse(readFileSync(process.argv[3], "utf8"));
const typed = (v) => (v && typeof v === "object" && "float32" in v) ? Float32Array.from(v.float32) : v;
const out = [];
for (const e of events) {
  const message = Object.fromEntries(Object.entries(e.message).map(([k, v]) => [k, typed(v)]));
  const r = script.default({ topic: e.topic, receiveTime: message.header.stamp, message });
  if (r.data instanceof Uint8Array) r.data = Array.from(new Float32Array(r.data.buffer));
  out.push(r);
}
console.log(JSON.stringify({ inputs: script.inputs, output: script.output, out }));
"""


def _strip_types(source: str) -> str:
    """The scripts' TypeScript as JavaScript: type-only imports go, annotations in signatures go."""
    source = re.sub(r"^import \{[^}]*\} from \"[^\"]+\";\n", "", source, flags=re.M)
    source = re.sub(r"\((\w+): [^)]*\): \w+ \{", r"(\1) {", source)
    return source


@pytest.mark.skipif(shutil.which("node") is None, reason="needs node (Debian: nodejs) to run the layout's user scripts")
def test_the_user_scripts_make_the_heat_map_and_the_decision_log(tmp_path, demo_file) -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    (tmp_path / "harness.mjs").write_text(HARNESS)
    with SessionReader(demo_file) as r:
        frames = [(t, m) for t, m in r.decoded(wk.TOPIC_FRAME)][:400]
        decisions = [(t, m) for t, m in r.decoded(wk.TOPIC_BEHAVIOUR)]
    results = {}
    for key, topic, msgs in (("pressure_image", wk.TOPIC_FRAME, frames), ("behaviour_log", wk.TOPIC_BEHAVIOUR, decisions)):
        (tmp_path / f"{key}.mjs").write_text(_strip_types(layout["userScripts"][key]["sourceCode"]))
        (tmp_path / f"{key}.json").write_text(json.dumps([{"topic": topic, "message": _foxglove_message(m)} for _, m in msgs]))
        run = subprocess.run(["node", str(tmp_path / "harness.mjs"), str(tmp_path / f"{key}.mjs"), str(tmp_path / f"{key}.json")],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        results[key] = json.loads(run.stdout)
    images = results["pressure_image"]["out"]
    assert len(images) == len(frames)
    top = 0.0
    for (t, frame), image in zip(frames, images):
        assert (image["width"], image["height"], image["encoding"], image["step"]) == (12, 12, "32FC1", 48)
        assert image["timestamp"] == _stamp(t) and image["frame_id"] == frame.header.frame_id
        kpa = np.asarray(frame.pressure, np.float64)
        top = max(top, float(np.percentile(kpa, 99)))
        expected = np.clip(kpa / top, 0, 1) if top > 0 else np.clip(kpa, 0, 1)
        np.testing.assert_allclose(image["data"], expected.astype(np.float32), rtol=1e-6, atol=1e-7)
    logs = results["behaviour_log"]["out"]
    assert len(logs) == len(decisions) >= 3
    for (t, cmd), line in zip(decisions, logs):
        assert line["timestamp"] == _stamp(t) and line["level"] == (3 if cmd.class_name == "stress" else 2)
        assert line["message"].startswith(f"{cmd.class_name} (conf {float(cmd.confidence):.2f})")
        assert line["message"].endswith("response: " + (cmd.response.replace("_", " ") or "-"))


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_record_serves_the_live_session_over_the_foxglove_websocket_protocol(tmp_path) -> None:
    pytest.importorskip("foxglove", reason="record --view foxglove needs the [foxglove] extra")
    websocket = pytest.importorskip("websocket", reason="the test's client (websocket-client, in [dev])")
    import psutil

    model = write_random_model(tmp_path / "model", steps_per_window=8)
    port, out = _free_tcp_port(), tmp_path / "live.mcap"
    rec = subprocess.Popen([*CLI, "record", "--source", "sim", "--script", "neutral:3,stress:3", "--classify",
                            "--model", str(model), "--view", f"foxglove:{port}", "-o", str(out), "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        line = rec.stderr.readline()
        assert line.startswith(f"foxglove: serving the live session on ws://127.0.0.1:{port}"), line + rec.stderr.read()
        assert "reachable from the network" not in line
        listening = [c.laddr for c in psutil.Process(rec.pid).net_connections() if c.status == psutil.CONN_LISTEN]
        assert [(a.ip, a.port) for a in listening] == [("127.0.0.1", port)]
        ws = websocket.create_connection(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], timeout=20)
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels, got = {}, []
        while len(got) < 60 and rec.poll() is None:
            opcode, data = ws.recv_data()
            if opcode == 1:  # text: JSON control messages
                msg = json.loads(data)
                if msg["op"] == "serverInfo":
                    assert msg["name"] == "etouch-tools record"
                if msg["op"] == "advertise":
                    channels = {c["topic"]: c for c in msg["channels"]}
                    subs = [{"id": k, "channelId": channels[t]["id"]} for k, t in enumerate((wk.TOPIC_FRAME, wk.TOPIC_CLASS))]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif data[0] == 1:  # binary message data: opcode, subscription id, log time, payload
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                got.append(((wk.TOPIC_FRAME, wk.TOPIC_CLASS)[sub], log_time, bytes(data[13:])))
        ws.close()
        stdout, stderr = rec.communicate(timeout=60)
    finally:
        rec.kill()
    assert rec.returncode == 0, stderr
    assert set(channels) == {wk.TOPIC_LAYOUT, wk.TOPIC_FRAME, *wk.ANNOTATED_TOPICS}
    for topic, c in channels.items():
        assert (c["encoding"], c["schemaEncoding"], c["schemaName"]) == ("cdr", "ros2msg", wk.TOPIC_TYPES[topic])
        assert c["schema"] == codec.msgdef(wk.TOPIC_TYPES[topic])
    with SessionReader(out) as r:
        in_file = {(m_topic, m.log_time_ns): bytes(m.data) for m_topic in (wk.TOPIC_FRAME, wk.TOPIC_CLASS)
                   for m in r.iter_raw([m_topic])}
    assert len(got) >= 60 and {t for t, _, _ in got} >= {wk.TOPIC_FRAME}
    for topic, log_time, payload in got:  # what Foxglove gets is what the file holds, byte for byte
        assert in_file[(topic, log_time)] == payload
    assert json.loads(stdout)["foxglove_messages_sent"] > len(got)


@pytest.mark.slow
def test_bind_elsewhere_says_the_session_is_reachable_from_the_network(tmp_path) -> None:
    pytest.importorskip("foxglove", reason="record --view foxglove needs the [foxglove] extra")
    port = _free_tcp_port()
    res = subprocess.run([*CLI, "record", "--source", "sim", "--script", "neutral:0.5", "--fast", "--view", f"foxglove:{port}",
                          "--bind", "0.0.0.0", "-o", str(tmp_path / "s.mcap")], capture_output=True, text=True, timeout=120, env=ENV)
    assert res.returncode == 0, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if "foxglove" in ln]
    assert len(lines) == 1 and "bound to 0.0.0.0: the session is reachable from the network" in lines[0]


@pytest.mark.slow
def test_without_the_extra_the_option_says_which_to_install(tmp_path) -> None:
    code = ("import sys; sys.modules['foxglove'] = None\n"  # as if foxglove-sdk were not installed
            "from etouch_tools.cli import main\n"
            f"sys.argv = ['etouch-tools', 'record', '--fast', '--view', 'foxglove', '-o', {str(tmp_path / 's.mcap')!r}]\n"
            "main()\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=ENV)
    assert res.returncode == 1
    assert res.stderr.strip() == ("error: --view foxglove needs the foxglove-sdk package, which is not installed: "
                                  "pip install 'etouch-tools[foxglove]'")
    assert not (tmp_path / "s.mcap").exists()
