"""Commands back to the robot: `record --classify --send URL` and `emulate --receive`, over real
loopback UDP and a real pty, with real processes; the wire format pinned by golden bytes."""

from __future__ import annotations

import json
import os
import subprocess
import tty
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etouch_tools import wellknown as wk
from etouch_tools.record.commands import (
    Command, LineSplitter, SerialLink, decode_command, decode_command_line, encode_command, encode_command_line,
)
from etouch_tools.record.wire import MalformedPacket
from etouch_tools.session.reader import SessionReader
from tests.app.test_live_udp import CLI, ENV, finish, free_udp_port, start_recorder, wait_until_bound

from conftest import write_random_model

GOLDEN = Command(decision=7, frame_sequence=1999, window_start_ns=1_765_000_000_000_000_000,
                 window_end_ns=1_765_000_001_000_000_000, class_id=2, class_name="comfort", confidence=0.625,
                 probabilities=(0.125, 0.125, 0.625, 0.125), response_class_id=1, response_class="neutral",
                 response_confidence=0.5, response="hold_still", grip_force_n=6.0, response_delay_s=0.5,
                 interaction_intensity=0.25)
# The packet as docs/live-recording.md lays it out (and its C struct reads it): change the format,
# change this, the docs and the version.
GOLDEN_HEX = (
    "4554434d" "01" "00" "4000"  # magic, version, flags, header_bytes = 64
    "0700000000000000" "cf07000000000000"  # decision 7, frame_sequence 1999
    "0080900c268a7e18" "004a2b48268a7e18"  # window_start_ns, window_end_ns
    "02" "04" "01" "00"  # class_id, class_count, response_class_id, reserved
    "0000203f" "0000003f" "0000c040" "0000003f" "0000803e"  # confidence .625, response_confidence .5, grip 6, delay .5, intensity .25
    "0000003e" "0000003e" "0000203f" "0000003e"  # probabilities
    "07636f6d666f7274" "076e65757472616c" "0a686f6c645f7374696c6c"  # "comfort", "neutral", "hold_still"
)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A real model directory with seeded random weights, 1-s windows (a decision every 0.25 s)."""
    return write_random_model(tmp_path_factory.mktemp("model") / "random_model", steps_per_window=8)


def test_the_packet_is_pinned_by_golden_bytes() -> None:
    packet = encode_command(GOLDEN)
    body = packet[:-4]
    assert body.hex() == GOLDEN_HEX
    assert decode_command(packet) == GOLDEN
    assert decode_command_line(encode_command_line(packet)) == GOLDEN
    assert decode_command_line(b"# robot firmware comment\n") is None


@pytest.mark.parametrize("damage", ["crc", "cut", "magic", "version"])
def test_a_damaged_packet_is_refused_with_its_reason(damage) -> None:
    packet = bytearray(encode_command(GOLDEN))
    if damage == "crc":
        packet[50] ^= 0x5A
    elif damage == "cut":
        packet = packet[:40]
    elif damage == "magic":
        packet[:4] = b"XXXX"
    else:
        packet[4] = 9
    with pytest.raises(MalformedPacket):
        decode_command(bytes(packet))


names = st.text(st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=20).filter(lambda t: len(t.encode()) <= 255)
unit = st.floats(0.0, 1.0, width=32)  # a command outside the limits is never encoded (test_behaviour_limits.py)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**64 - 1), st.integers(0, 2**64 - 1), st.lists(unit, min_size=1, max_size=16), names, names, names,
       unit, unit, st.floats(0.0, 1000.0, width=32), st.floats(0.0, 60.0, width=32), unit, st.integers(0, 255),
       st.integers(0, 255))
@pytest.mark.slow
def test_every_command_round_trips(decision, seq, probs, a, b, c, conf, rconf, grip, delay, intensity, cid, rid) -> None:
    cmd = Command(decision, seq, seq // 3, seq // 2, cid, a, conf, tuple(probs), rid, b, rconf, c, grip, delay, intensity)
    assert decode_command(encode_command(cmd)) == cmd


def _file_decisions(path: Path) -> list[tuple]:
    """What the file says of each decision, in the command's terms."""
    with SessionReader(path) as r:
        est = [m for _, m in r.decoded(wk.TOPIC_CLASS)]
        beh = [m for _, m in r.decoded(wk.TOPIC_BEHAVIOUR)]
    assert len(est) == len(beh)
    return [(int(e.window_start_ns), int(e.window_end_ns), int(e.class_id), str(e.class_name), float(e.confidence),
             tuple(float(p) for p in e.probabilities), str(b.class_name), float(b.confidence), str(b.response),
             float(b.grip_force_n), float(b.response_delay_s), float(b.interaction_intensity)) for e, b in zip(est, beh)]


def _robot_decisions(report: dict) -> list[tuple]:
    return [(c["window_start_ns"], c["window_end_ns"], c["class_id"], c["class_name"], c["confidence"],
             tuple(c["probabilities"]), c["response_class"], c["response_confidence"], c["response"],
             c["grip_force_n"], c["response_delay_s"], c["interaction_intensity"]) for c in report["commands"]]


def _check_loop(out: Path, summary: dict, robot: dict) -> None:
    in_file = _file_decisions(out)
    assert len(in_file) == summary["classified_windows"] >= 8
    assert _robot_decisions(robot) == in_file  # every decision, equal content (float32 as in the file)
    assert [c["decision"] for c in robot["commands"]] == list(range(len(in_file)))
    assert summary["commands_sent"] == len(in_file) and summary["commands_dropped"] == 0
    with SessionReader(out) as r:
        frames = r.read_frames()
    seqs = [c["frame_sequence"] for c in robot["commands"]]
    assert seqs == sorted(seqs) and set(seqs) <= set(frames.sequence.tolist())  # the frame each answers
    assert robot["commands_malformed"] == 0
    assert all(c["receive_mono_ns"] > 0 for c in robot["commands"])


@pytest.mark.slow
def test_every_decision_arrives_at_the_robot_over_udp(tmp_path, model_dir) -> None:
    port, robot_port, out = free_udp_port(), free_udp_port(), tmp_path / "loop.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "3", "--classify", "--model", str(model_dir),
                         "--send", f"udp://127.0.0.1:{robot_port}")
    wait_until_bound(port, rec)
    em = subprocess.run([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", "3", "--receive",
                         "--receive-port", str(robot_port), "--report-json", str(tmp_path / "robot.json")],
                        capture_output=True, text=True, timeout=120, env=ENV)
    assert em.returncode == 0, em.stderr
    assert em.stdout.splitlines()[0] == f"commands: udp://127.0.0.1:{robot_port}"
    code, summary, err = finish(rec)
    assert code == 0, err
    robot = json.loads((tmp_path / "robot.json").read_text())
    assert summary["frames"] == robot["frames_acquired"] == 600 and summary["stats"]["drops"] == 0
    _check_loop(out, summary, robot)
    # every live decision answers a frame's arrival; one decided at the end of the stream may not
    assert len(robot["commands"]) - 1 <= summary["command_latency_ms"]["n"] <= len(robot["commands"])


@pytest.mark.slow
def test_every_decision_arrives_at_the_robot_over_a_pty(tmp_path, model_dir) -> None:
    report = tmp_path / "robot.json"
    emulator = subprocess.Popen([*CLI, "emulate", "--pty", "--duration", "3", "--receive", "--report-json", str(report)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        first = emulator.stdout.readline()
        assert first.startswith("serial device: "), emulator.stderr.read()
        device = first.split(": ", 1)[1].strip()
        out = tmp_path / "loop.mcap"
        rec = subprocess.Popen([*CLI, "record", "--source", f"serial://{device}?baud=921600", "--duration", "3", "--classify",
                                "--model", str(model_dir), "--send", f"serial://{device}?baud=921600", "-o", str(out), "--json"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        code, summary, err = finish(rec, timeout_s=120)
        assert emulator.wait(60) == 0, emulator.stderr.read()
    finally:
        emulator.kill()
    robot = json.loads(report.read_text())
    assert code == 0, err
    assert summary["frames"] == robot["frames_acquired"] == 600 and not robot["undelivered"]
    _check_loop(out, summary, robot)


@pytest.mark.slow
def test_a_robot_that_does_not_listen_costs_no_frame(tmp_path, model_dir) -> None:
    port, nobody, out = free_udp_port(), free_udp_port(), tmp_path / "deaf.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "2.5", "--classify", "--model", str(model_dir),
                         "--send", f"udp://127.0.0.1:{nobody}")
    wait_until_bound(port, rec)
    em = subprocess.run([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", "--duration", "2.5"],
                        capture_output=True, text=True, timeout=120, env=ENV)
    assert em.returncode == 0, em.stderr
    code, summary, err = finish(rec)
    assert code == 0, err
    assert summary["frames"] == 500 and summary["stats"]["drops"] == 0
    decisions = summary["classified_windows"]
    assert len(_file_decisions(out)) == decisions >= 6
    # ICMP port unreachable makes the next send fail: those commands are counted, none is silent
    assert summary["commands_sent"] + summary["commands_dropped"] == decisions
    assert summary["commands_refused"] == summary["commands_dropped"] >= 1


def test_a_full_serial_buffer_drops_whole_commands_and_counts_them() -> None:
    """Nobody reads the robot's end of a real pty: the link never blocks (its fd is non-blocking),
    drops what does not fit, and every line that did go out arrives whole."""
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        link = SerialLink(os.ttyname(slave), baud=921600)
        packet = encode_command(GOLDEN)
        attempts = 400  # ~75 kB of lines; a pty holds ~17 kB
        results = [link.send(packet) for _ in range(attempts)]
        assert link.stats.sent + link.stats.dropped == attempts
        assert link.stats.dropped > 0 and link.stats.errors == {"serial buffer full": link.stats.dropped}
        assert sum(results) == link.stats.sent
        got = bytearray()
        os.set_blocking(master, False)
        for _ in range(100):
            link.finish(timeout_s=0.01)
            try:
                got += os.read(master, 1 << 16)
            except BlockingIOError:
                if not link._pending:
                    break
        lines = LineSplitter().feed(bytes(got))
        assert len(lines) == link.stats.sent
        assert all(decode_command_line(line) == GOLDEN for line in lines)
        link.close()
    finally:
        os.close(master)
        os.close(slave)
