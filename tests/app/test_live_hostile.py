"""A recorder that a stranger on the network cannot steer: real UDP sockets on loopback, the
emulator as the device (127.0.0.1), forged datagrams from the test (127.0.0.1, or 127.0.0.2 as
another host)."""

from __future__ import annotations

import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from etouch_tools.record.guard import CONFIRM_FRAMES, FrameGuard, Offered, in_step, static_problem
from etouch_tools.record.sources import parse_source
from etouch_tools.record.wire import WireFrame, encode_packet
from etouch_tools.errors import DeviceError
from tests.app.test_live_udp import CLI, ENV, finish, free_udp_port, read_frames, start_recorder, wait_until_bound


def forged(*, sequence: int = 5, device_time_us: int = 25_000, shape=(12, 12, 24, 24), pressure: float = 1.0,
           rate_hz: float = 200.0, key: bytes | None = None) -> bytes:
    rows, cols, nt, ne = shape
    return encode_packet(sequence=sequence, device_time_us=device_time_us, pressure_kpa=np.full((rows, cols), pressure, np.float32),
                         temperature_c=np.full(nt, 30.0, np.float32), electrostatic=np.zeros(ne, np.float32), sample_rate_hz=rate_hz,
                         key=key)


def sender(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    return s


def wait_for_frames(folder: Path, timeout_s: float = 60.0) -> None:
    """Until the recorder has opened its file (it took the device's first frames), and a bit."""
    deadline = time.monotonic() + timeout_s
    while not any(folder.glob("*.mcap*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)


def start_emulator(port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen([*CLI, "emulate", "--udp", f"127.0.0.1:{port}", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)


@pytest.mark.slow
def test_forged_datagrams_neither_end_nor_enter_the_recording(tmp_path: Path) -> None:
    port, out = free_udp_port(), tmp_path / "live.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "3", "--wait-s", "60")
    wait_until_bound(port, rec)
    em = start_emulator(port, "--duration", "4.5")
    same_host, other_host = sender("127.0.0.1"), sender("127.0.0.2")
    try:
        wait_for_frames(tmp_path)  # the device is streaming and pinned
        target = ("127.0.0.1", port)
        same_host.sendto(forged(sequence=2**60, device_time_us=1_000_000), target)  # was: exit 3, "1.15e18 drops"
        same_host.sendto(forged(sequence=220, device_time_us=2**50), target)  # was: ended the recording at once
        same_host.sendto(forged(sequence=221, device_time_us=1_105_000, pressure=3e38), target)  # was: written
        same_host.sendto(forged(sequence=222, device_time_us=1_110_000), target)  # well formed, but another run's
        other_host.sendto(forged(sequence=223, device_time_us=1_115_000), target)  # another host: not read
    finally:
        same_host.close()
        other_host.close()
    code, summary, err = finish(rec)
    assert em.wait(timeout=60) == 0
    assert code == 0, err
    frames, _meta, layout = read_frames(out)
    stats = summary["stats"]
    assert frames.sequence.tolist() == list(range(len(frames)))  # the device's frames, all of them, in order
    assert 590 <= len(frames) <= 601 and stats["drops"] == 0
    assert (frames.log_time_ns[-1] - frames.log_time_ns[0]) / 1e9 == pytest.approx(3.0, abs=0.01)
    assert float(frames.pressure_kpa.max()) < 1e3  # the 3e38 frame is not in
    reasons = stats["malformed_reasons"]
    assert reasons.get("implausible values") == 1 and reasons.get("foreign sender") == 1
    assert reasons.get("implausible jump", 0) >= 2  # 2^60 and 2^50 (222 may fall in step, as a duplicate)
    assert stats["sender"] == "127.0.0.1" and "frames accepted from 127.0.0.1 only" in err
    assert (layout.rows, layout.cols) == (12, 12)


@pytest.mark.slow
def test_a_lone_datagram_before_the_device_fixes_no_layout(tmp_path: Path) -> None:
    port, out = free_udp_port(), tmp_path / "first.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "1", "--wait-s", "60")
    wait_until_bound(port, rec)
    for host in ("127.0.0.2", "127.0.0.1"):
        s = sender(host)
        s.sendto(forged(shape=(1, 1, 0, 0)), ("127.0.0.1", port))  # was: every real frame a "layout mismatch"
        s.close()
    time.sleep(0.3)
    em = start_emulator(port, "--duration", "1.5")
    code, summary, err = finish(rec)
    assert em.wait(timeout=60) == 0
    assert code == 0, err
    frames, _meta, layout = read_frames(out)
    assert (layout.rows, layout.cols, layout.temperature_count) == (12, 12, 24)
    assert 195 <= len(frames) <= 201 and frames.sequence.tolist() == list(range(len(frames)))
    assert summary["stats"]["malformed_reasons"] == {"unconfirmed frames": 2}


@pytest.mark.slow
def test_from_names_the_only_sender(tmp_path: Path) -> None:
    port, out = free_udp_port(), tmp_path / "from.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}?from=127.0.0.1", "--duration", "1", "--wait-s", "60")
    wait_until_bound(port, rec)
    stranger = sender("127.0.0.2")
    for k in range(20):  # a whole, agreeing run from another host, first
        stranger.sendto(forged(sequence=k, device_time_us=5000 * k, shape=(2, 2, 0, 0)), ("127.0.0.1", port))
    stranger.close()
    em = start_emulator(port, "--duration", "1.5")
    code, summary, err = finish(rec)
    assert em.wait(timeout=60) == 0 and code == 0, err
    frames, _meta, layout = read_frames(out)
    assert (layout.rows, layout.cols) == (12, 12) and 195 <= len(frames) <= 201
    assert summary["stats"]["malformed_reasons"] == {"foreign sender": 20}
    assert "only: the first sender" not in err  # named, not guessed


@pytest.mark.slow
def test_from_another_host_reads_nothing(tmp_path: Path) -> None:
    port, out = free_udp_port(), tmp_path / "none.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}?from=127.0.0.9", "--wait-s", "2")
    wait_until_bound(port, rec)
    em = start_emulator(port, "--duration", "1")
    code, _summary, err = finish(rec)
    assert em.wait(timeout=60) == 0
    assert code == 1 and "no frames within 2 s" in err and "Traceback" not in err and not out.exists()


@pytest.mark.slow
def test_a_malformed_flood_from_the_device_host_is_counted(tmp_path: Path) -> None:
    port, out = free_udp_port(), tmp_path / "flood.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}", "--duration", "2", "--wait-s", "60")
    wait_until_bound(port, rec)
    em = start_emulator(port, "--duration", "3")
    s = sender("127.0.0.1")
    time.sleep(0.5)
    for k in range(5000):
        s.sendto(b"ETSK" + bytes(k % 50), ("127.0.0.1", port))
        if k % 500 == 0:
            time.sleep(0.05)
    s.close()
    code, summary, err = finish(rec)
    assert em.wait(timeout=60) == 0 and code == 0, err
    frames, _meta, _layout = read_frames(out)
    assert frames.sequence.tolist() == list(range(len(frames))) and len(frames) >= 395
    stats = summary["stats"]
    assert stats["malformed"] == 5000 == sum(stats["malformed_reasons"].values()) - stats["malformed_reasons"].get("implausible jump", 0)


@pytest.mark.parametrize("text", ["udp://0.0.0.0:5600?from=", "udp://0.0.0.0:5600?from=10.0.0.7:99999",
                                  "udp://0.0.0.0:5600?form=10.0.0.7", "udp://0.0.0.0:5600?from=no.such.host.invalid"])
def test_bad_from_is_one_device_error(text: str) -> None:
    with pytest.raises(DeviceError, match="from"):
        parse_source(text)


def test_from_parses_host_and_port() -> None:
    assert parse_source("udp://0.0.0.0:5600?from=10.0.0.7").allowed_from == ("10.0.0.7", None)
    assert parse_source("udp://0.0.0.0:5600?from=10.0.0.7:4000").allowed_from == ("10.0.0.7", 4000)
    assert parse_source("udp://0.0.0.0:5600").allowed_from is None


# -- the guard on its own ---------------------------------------------------------------------------


def _frame(seq: int, time_us: int | None = None, *, shape=(2, 2), pressure: float = 1.0) -> WireFrame:
    return WireFrame(seq, 5000 * seq if time_us is None else time_us, shape[0], shape[1], 200.0,
                     np.full(shape, pressure, np.float32), np.zeros(0, np.float32), np.zeros(0, np.float32))


def _feed(guard: FrameGuard, frames, sender: str = "a") -> tuple[list[int], list[str]]:
    taken, refused = [], []
    for f in frames:
        t, r = guard.offer(Offered(f, sender, None))
        taken += [o.frame.sequence for o in t]
        refused += r
    return taken, refused


@pytest.mark.parametrize(("pressure", "reason"), [(3e38, "implausible values"), (float("nan"), "non-finite values"),
                                                   (-5e3, "implausible values")])
def test_values_out_of_bounds_are_refused(pressure: float, reason: str) -> None:
    assert static_problem(_frame(1, pressure=pressure)) == reason
    assert static_problem(_frame(1)) is None
    assert static_problem(_frame(2**62)) == "implausible counter"


def test_in_step_follows_the_rate() -> None:
    assert in_step(_frame(10), _frame(11)) and in_step(_frame(11), _frame(10))  # next, and reordered
    assert not in_step(_frame(10), _frame(11, 2**50)) and not in_step(_frame(10), _frame(10 + 65))
    assert in_step(_frame(10), _frame(11, 5000 * 11 + 150_000))  # jitter within 200 ms
    assert not in_step(_frame(10), _frame(11, 5000 * 11 + 1_500_000))  # a 1.5 s pause: a jump


def test_lock_on_needs_agreeing_frames_and_a_jump_needs_confirming() -> None:
    guard = FrameGuard()
    taken, refused = _feed(guard, [_frame(0, shape=(1, 1))], sender="stranger")
    assert taken == [] and not guard.locked
    taken, refused = _feed(guard, [_frame(k) for k in range(CONFIRM_FRAMES)])
    assert taken == list(range(CONFIRM_FRAMES)) and refused == ["unconfirmed frames"] and guard.pinned == "a"
    assert _feed(guard, [_frame(9)], sender="stranger") == ([], ["foreign sender"])
    # a lone forged jump is discarded when the run continues
    assert _feed(guard, [_frame(2**60, 0), _frame(4)]) == ([4], ["implausible jump"])
    # the device restarted: its new run confirms itself, and is a new run
    taken, refused = _feed(guard, [_frame(k, 10**9 + 5000 * k) for k in range(CONFIRM_FRAMES)])
    assert taken == list(range(CONFIRM_FRAMES)) and refused == [] and guard.new_run
    # a pause (no sequence gap, a long device-time step) is confirmed and continues the run
    guard.new_run = False
    taken, _ = _feed(guard, [_frame(k, 10**9 + 5000 * k + 3_000_000) for k in range(4, 4 + CONFIRM_FRAMES)])
    assert taken == list(range(4, 4 + CONFIRM_FRAMES)) and not guard.new_run
    assert guard.finish() == []


def test_many_strangers_before_lock_on_stay_bounded() -> None:
    guard = FrameGuard()
    _feed(guard, [_frame(0, shape=(1, 1 + k % 40)) for k in range(10_000)], sender="x")
    assert sum(len(g) for g in guard._groups.values()) <= 16 * CONFIRM_FRAMES


# -- the optional MAC ---------------------------------------------------------------------------------

KEY_HEX = "00112233445566778899aabbccddeeff0123456789abcdef0123456789abcdef"


def test_mac_round_trip_and_tamper() -> None:
    from etouch_tools.record.wire import FLAG_MAC, MAC_BYTES, MalformedPacket, decode_packet

    key = bytes.fromhex(KEY_HEX)
    signed, plain = forged(sequence=7, key=key), forged(sequence=7)
    assert len(signed) == len(plain) + MAC_BYTES and signed[5] == FLAG_MAC
    assert decode_packet(signed, key=key).sequence == 7
    assert decode_packet(signed).sequence == 7  # a recorder without a key skips the MAC
    with pytest.raises(MalformedPacket, match="no MAC"):
        decode_packet(plain, key=key)
    with pytest.raises(MalformedPacket, match="bad MAC"):
        decode_packet(forged(sequence=7, key=b"another key of 16+ bytes"), key=key)
    # a changed byte with a recomputed CRC (what anybody can do) fails the MAC
    import zlib

    body = bytearray(signed[:-4])
    body[40] ^= 0xFF
    with pytest.raises(MalformedPacket, match="bad MAC"):
        decode_packet(bytes(body) + zlib.crc32(body).to_bytes(4, "little"), key=key)


@pytest.mark.parametrize(("content", "ok"), [(KEY_HEX + "\n", True), (b"raw key bytes, 16 or more", True), ("0123456789abcdef0123\n", False),
                                             (b"short", False)])
def test_key_files(tmp_path: Path, content, ok: bool) -> None:
    path = tmp_path / "k"
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    if ok:
        assert len(parse_source(f"udp://0.0.0.0:5600?key-file={path}").key) >= 16
    else:
        with pytest.raises(DeviceError, match="at least 16 bytes"):
            parse_source(f"udp://0.0.0.0:5600?key-file={path}")
    with pytest.raises(DeviceError, match="key file"):
        parse_source(f"udp://0.0.0.0:5600?key-file={tmp_path / 'missing'}")


@pytest.mark.slow
def test_with_a_key_only_signed_frames_are_recorded(tmp_path: Path) -> None:
    key_file = tmp_path / "skin.key"
    key_file.write_text(KEY_HEX + "\n")
    port, out = free_udp_port(), tmp_path / "mac.mcap"
    rec = start_recorder(out, f"udp://127.0.0.1:{port}?key-file={key_file}", "--duration", "1.5", "--wait-s", "60")
    wait_until_bound(port, rec)
    s = sender("127.0.0.1")
    for k in range(10):  # a whole, unsigned run first: would otherwise lock on
        s.sendto(forged(sequence=k, device_time_us=5000 * k), ("127.0.0.1", port))
    em = start_emulator(port, "--duration", "2", "--key-file", str(key_file))
    wait_for_frames(tmp_path)
    s.sendto(forged(sequence=150, device_time_us=750_000, key=b"not the key, but 16+ bytes"), ("127.0.0.1", port))
    s.close()
    code, summary, err = finish(rec)
    assert em.wait(timeout=60) == 0 and code == 0, err
    frames, _meta, _layout = read_frames(out)
    assert frames.sequence.tolist() == list(range(len(frames))) and 295 <= len(frames) <= 301
    assert summary["stats"]["malformed_reasons"] == {"unauthenticated": 11}


# -- --layout files ------------------------------------------------------------------------------------

GOOD_LAYOUT = {"rows": 12, "cols": 12, "sample_rate_hz": 200, "sensor_model": "x"}


@pytest.mark.parametrize(("change", "field"), [
    ({"rows": 10**9, "cols": 10**9}, "rows"), ({"cols": 1024, "rows": 1024}, "cols"), ({"sample_rate_hz": 1e308}, "sample_rate_hz"),
    ({"sample_rate_hz": "abc"}, "sample_rate_hz"), ({"sample_rate_hz": float("nan")}, "sample_rate_hz"),
    ({"temperature_names": [1]}, "temperature_names"), ({"temperature_names": ["t"] * 5000}, "temperature_names"),
    ({"taxel_x_mm": [0.0] * 3}, "taxel_x_mm"), ({"sensor_model": 7}, "sensor_model"), ({"bogus": 1}, "bogus"),
    ({"taxel_pitch_mm": -1}, "taxel_pitch_mm"),
])
@pytest.mark.slow
def test_a_bad_layout_file_is_one_line(tmp_path: Path, change: dict, field: str) -> None:
    import json

    layout = tmp_path / "layout.json"
    layout.write_text(json.dumps({**GOOD_LAYOUT, **change}))
    proc = subprocess.run([*CLI, "record", "-o", str(tmp_path / "s.mcap"), "--layout", str(layout), "--duration", "0.1", "--fast"],
                          capture_output=True, text=True, timeout=120, env=ENV)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and field in lines[0] and str(layout) in lines[0], proc.stderr
    assert not (tmp_path / "s.mcap").exists()
