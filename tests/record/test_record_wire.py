"""Wire formats (UDP packet, serial lines) and the recorder's statistics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etouch_tools.record.stats import ClockFit, RecorderStats
from etouch_tools.record.wire import (
    HEADER_BYTES,
    MalformedPacket,
    WireFrame,
    decode_line,
    decode_packet,
    encode_base64_line,
    encode_line,
    encode_packet,
    packet_bytes,
)

floats32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@st.composite
def frames(draw) -> WireFrame:
    rows, cols = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    nt, ne = draw(st.integers(0, 5)), draw(st.integers(0, 5))
    values = np.array(draw(st.lists(floats32, min_size=rows * cols + nt + ne, max_size=rows * cols + nt + ne)), np.float32)
    p = rows * cols
    return WireFrame(
        draw(st.integers(0, 2**64 - 1)), draw(st.integers(0, 2**64 - 1)), rows, cols,
        float(np.float32(draw(st.floats(0, 10000, width=32)))),
        values[:p].reshape(rows, cols), values[p : p + nt], values[p + nt :],
    )


def _packet(f: WireFrame) -> bytes:
    return encode_packet(sequence=f.sequence, device_time_us=f.device_time_us, pressure_kpa=f.pressure_kpa,
                         temperature_c=f.temperature_c, electrostatic=f.electrostatic, sample_rate_hz=f.sample_rate_hz)


def _same(a: WireFrame, b: WireFrame) -> None:
    assert (a.sequence, a.device_time_us, a.rows, a.cols, a.sample_rate_hz) == (b.sequence, b.device_time_us, b.rows, b.cols, b.sample_rate_hz)
    for field in ("pressure_kpa", "temperature_c", "electrostatic"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field


@given(frames())
@settings(max_examples=60, deadline=None)
@pytest.mark.slow
def test_packet_and_lines_round_trip_bit_for_bit(frame: WireFrame) -> None:
    packet = _packet(frame)
    assert len(packet) == packet_bytes(frame.rows, frame.cols, len(frame.temperature_c), len(frame.electrostatic))
    _same(decode_packet(packet), frame)
    _same(decode_line(encode_line(frame)), frame)  # type: ignore[arg-type]
    _same(decode_line(encode_base64_line(packet)), frame)  # type: ignore[arg-type]


@given(frames(), st.data())
@settings(max_examples=60, deadline=None)
def test_any_damaged_byte_or_cut_is_detected(frame: WireFrame, data) -> None:
    packet = bytearray(_packet(frame))
    pos = data.draw(st.integers(0, len(packet) - 1))
    packet[pos] ^= data.draw(st.integers(1, 255))
    with pytest.raises(MalformedPacket):
        decode_packet(bytes(packet))
    cut = data.draw(st.integers(0, len(packet) - 1))
    with pytest.raises(MalformedPacket):
        decode_packet(_packet(frame)[:cut])
    line = bytearray(encode_line(frame))
    pos = data.draw(st.integers(0, len(line) - 2))  # not the newline
    line[pos] = data.draw(st.sampled_from(b"0123456789,.*$-eEX"))
    if bytes(line) != encode_line(frame):
        with pytest.raises(MalformedPacket):
            decode_line(bytes(line))


def test_header_layout_is_the_documented_one() -> None:
    f = WireFrame(7, 1234, 2, 3, 200.0, np.arange(6, dtype=np.float32).reshape(2, 3), np.ones(1, np.float32), np.zeros(2, np.float32))
    p = _packet(f)
    assert HEADER_BYTES == 36 and p[:4] == b"ETSK" and p[4] == 1
    assert int.from_bytes(p[8:16], "little") == 7 and int.from_bytes(p[16:24], "little") == 1234
    assert [int.from_bytes(p[i : i + 2], "little") for i in (24, 26, 28, 30)] == [2, 3, 1, 2]
    assert np.frombuffer(p[36:60], "<f4").tolist() == [0, 1, 2, 3, 4, 5]


def test_lines_comments_and_garbage() -> None:
    assert decode_line(b"# booting firmware 1.2\n") is None
    assert decode_line(b"\r\n") is None
    for bad in (b"hello\n", b"$ETSK,1,2,1,1,0,0,200,1.0\n", b"$ETSB,!!!\n", b"$ETSK,x*00000000\n"):
        with pytest.raises(MalformedPacket):
            decode_line(bad)


def _feed(stats: RecorderStats, seqs: list[int]) -> list[bool]:
    return [stats.frame(s, device_time_us=s * 5000, host_time_ns=s * 5_000_000, host_mono_s=s * 0.005) for s in seqs]


def test_stats_count_drops_duplicates_reordering() -> None:
    stats = RecorderStats()
    kept = _feed(stats, [10, 11, 13, 12, 12, 14, 17, 18, 18])
    assert kept == [True, True, True, True, False, True, True, True, False]
    assert (stats.drops, stats.duplicates, stats.reordered, stats.frames_received) == (2, 2, 1, 9)  # 15, 16 missing


def test_stats_sequence_reset_starts_a_new_run() -> None:
    stats = RecorderStats()
    _feed(stats, list(range(100_000, 100_010)) + [100_012])
    _feed(stats, [0, 1, 3])  # the device rebooted
    assert stats.sequence_resets == 1 and stats.drops == 2 + 1 and stats.duplicates == 0  # 100010-11, then 2


def test_stats_pauses() -> None:
    stats = RecorderStats()
    for i, t in enumerate([0.0, 0.005, 0.01, 1.5, 1.505]):
        stats.frame(i, device_time_us=int(t * 1e6), host_time_ns=int(t * 1e9), host_mono_s=t)
    assert stats.pauses == 1 and stats.longest_pause_s == pytest.approx(1.49)


@pytest.mark.parametrize("ppm", [-500.0, 0.0, 250.0, 3000.0])
def test_clock_fit_finds_drift_under_one_sided_delay(ppm: float) -> None:
    rng = np.random.default_rng(1)
    fit = ClockFit()
    for k in range(2000):  # 10 s at 200 Hz; delays of 0.1-20 ms, heavy-tailed
        host_s = k * 0.005
        device_us = int(host_s * 1e6 * (1 + ppm * 1e-6))
        delay_s = 1e-4 + rng.exponential(0.002) + (0.02 if rng.random() < 0.05 else 0)
        fit.add(device_us, int((host_s + delay_s) * 1e9))
    assert fit.drift_ppm() == pytest.approx(ppm, abs=30)
    assert fit.jitter_ms() > 1
