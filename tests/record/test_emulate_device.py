"""The emulated device as a library (`record.emulate.emulate_device`, what `emulate` is a skin of):
one link chosen, frames streamed over it, the report what was sent, the link closed after."""

from __future__ import annotations

import socket
import threading

import pytest

from etouch_tools.errors import InvalidDataError
from etouch_tools.record.emulate import DeviceConfig, Faults, emulate_device
from etouch_tools.record.wire import decode_packet


def test_streams_over_udp_and_reports_what_it_sent() -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10.0)  # under load the first frame may take a while
    port = sock.getsockname()[1]
    got: list[bytes] = []

    def listen() -> None:
        try:
            while len(got) < 20:
                got.append(sock.recv(65536))
        except (TimeoutError, OSError):
            pass

    listener = threading.Thread(target=listen)
    listener.start()
    said: list[str] = []
    device = DeviceConfig(duration_s=0.2, rate_hz=100.0, grid="4x3", temperature_channels=0, electrostatic_channels=0)
    report = emulate_device(device, Faults(), udp=f"127.0.0.1:{port}", say=said.append)
    listener.join()
    sock.close()
    assert report.frames_acquired == 20 and report.packets_sent == 20 and report.dropped == []
    assert said == [f"streaming 4x3 with 0 temperature and 0 electrostatic channels at 100 Hz for 0.2 s to udp://127.0.0.1:{port}"]
    frames = [decode_packet(data) for data in got]
    assert [f.sequence for f in frames] == list(range(20)) and (frames[0].rows, frames[0].cols) == (4, 3)


@pytest.mark.parametrize("links, message", [
    ({}, "choose exactly one link"),
    ({"udp": "127.0.0.1:9", "pty": True}, "choose exactly one link"),
    ({"udp": "nowhere"}, "expected HOST:PORT"),
    ({"serial_device": "/dev/null", "receive": True}, "--receive works with --udp or --pty"),
])
def test_a_bad_link_is_one_line_before_anything_opens(links: dict, message: str) -> None:
    with pytest.raises(InvalidDataError, match=message):
        emulate_device(DeviceConfig(duration_s=0.1), **links)


def test_a_text_line_cannot_carry_the_mac(tmp_path) -> None:
    key = tmp_path / "key"
    key.write_text("00112233445566778899aabbccddeeff\n")
    with pytest.raises(InvalidDataError, match="--key-file signs UDP packets"):
        emulate_device(DeviceConfig(duration_s=0.1), pty=True, key_file=key)
    with pytest.raises(InvalidDataError, match=f"--key-file {tmp_path / 'nope'}"):
        emulate_device(DeviceConfig(duration_s=0.1), udp="127.0.0.1:9", key_file=tmp_path / "nope")
