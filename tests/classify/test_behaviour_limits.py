"""Commands are always within the limits: every limit finite and positive, every command checked
at the last step before it is written or sent (a NaN never leaves)."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from etouch_tools.app.send import CommandSender
from etouch_tools.classify.behaviour import BehaviourConfig, BehaviourGenerator, check_command
from etouch_tools.errors import InvalidDataError
from etouch_tools.record.commands import Command, UnsafeCommand, decode_command, encode_command

BAD_LIMITS = [math.inf, math.nan, 1e308, -1.0, 0.0, 10000.5]


@pytest.mark.parametrize("value", BAD_LIMITS)
@pytest.mark.parametrize("name", ["max_grip_force_n", "force_rise_n_per_s", "force_fall_n_per_s"])
def test_a_limit_that_is_no_limit_is_refused(name: str, value: float) -> None:
    with pytest.raises(InvalidDataError, match=name):
        BehaviourConfig(**{name: value})


@pytest.mark.parametrize("value", ["inf", "nan", "1e308", "-5", "0"])
@pytest.mark.slow
def test_cli_refuses_the_limit_in_one_line_with_exit_2(value: str, tmp_path) -> None:
    proc = subprocess.run([sys.executable, "-m", "etouch_tools", "classify", "--max-grip-force-n", value,
                           str(tmp_path / "none.mcap")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "max_grip_force_n" in lines[0], proc.stderr


def test_a_nan_target_never_leaves_the_generator() -> None:
    gen = BehaviourGenerator(BehaviourConfig())
    gen._targets = lambda confidence, touch: (math.nan, 0.2, 0.5)  # a fault upstream of the last check
    with pytest.raises(InvalidDataError, match="outside the limits"):
        gen.decide(0, [0.7, 0.1, 0.1, 0.1], touch_intensity=0.5)


def test_a_nan_touch_intensity_is_refused() -> None:
    gen = BehaviourGenerator(BehaviourConfig())
    with pytest.raises(InvalidDataError, match="touch intensity"):
        gen.decide(0, [0.7, 0.1, 0.1, 0.1], touch_intensity=math.nan)


def test_the_force_stays_within_the_limit_over_many_decisions() -> None:
    cfg = BehaviourConfig(max_grip_force_n=1000.0, force_rise_n_per_s=10000.0)
    gen = BehaviourGenerator(cfg)
    rng = np.random.default_rng(0)
    for k in range(500):
        p = rng.dirichlet(np.ones(4))
        cmd = gen.decide(k * 250_000_000, p, touch_intensity=float(rng.uniform(0, 1)))
        assert 0.0 <= cmd.grip_force_n <= cfg.max_grip_force_n
        assert check_command(cmd.fields(), cfg) is None


def test_check_command_names_the_field() -> None:
    cfg = BehaviourConfig(max_grip_force_n=10.0)
    assert "grip_force_n" in check_command({"grip_force_n": 10.5}, cfg)
    assert "interaction_intensity" in check_command({"grip_force_n": 1.0, "interaction_intensity": math.nan}, cfg)


def _command(**changes) -> Command:
    values = dict(decision=3, frame_sequence=9, window_start_ns=0, window_end_ns=5, class_id=0, class_name="stress",
                  confidence=0.7, probabilities=(0.7, 0.1, 0.1, 0.1), response_class_id=0, response_class="stress",
                  response_confidence=0.6, response="back_off", grip_force_n=4.0, response_delay_s=0.1,
                  interaction_intensity=0.3)
    values.update(changes)
    return Command(**values)


@pytest.mark.parametrize("changes", [dict(grip_force_n=math.nan), dict(grip_force_n=math.inf), dict(grip_force_n=-1.0),
                                     dict(response_delay_s=math.nan), dict(interaction_intensity=2.0),
                                     dict(confidence=math.nan), dict(probabilities=(math.nan, 0.1, 0.1, 0.1))])
def test_encode_refuses_a_command_outside_the_limits(changes) -> None:
    with pytest.raises(UnsafeCommand):
        encode_command(_command(**changes))


def test_encode_checks_the_configured_force_limit() -> None:
    assert decode_command(encode_command(_command(grip_force_n=19.0), max_grip_force_n=20.0)).grip_force_n == 19.0
    with pytest.raises(UnsafeCommand, match="grip_force_n"):
        encode_command(_command(grip_force_n=25.0), max_grip_force_n=20.0)


def test_the_sender_never_sends_a_nan_command_on_a_real_socket() -> None:
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(0.5)
    sender = CommandSender(f"udp://127.0.0.1:{robot.getsockname()[1]}", max_grip_force_n=20.0)
    try:
        for cmd in (_command(grip_force_n=math.nan), _command(grip_force_n=50.0), _command(decision=4)):
            sender.decision(SimpleNamespace(command=lambda cmd=cmd: cmd, received_mono_ns=None, snn_ns=0))
        got = decode_command(robot.recv(4096))
        assert got.decision == 4 and got.grip_force_n == 4.0  # only the safe one arrived
        with pytest.raises(TimeoutError):
            robot.recv(4096)
        summary = sender.summary()
        assert summary["commands_sent"] == 1 and summary["commands_drop_reasons"] == {"outside the limits": 2}
    finally:
        sender.close()
        robot.close()


@pytest.mark.parametrize("limit", ["0.5", "1000"])
@pytest.mark.slow
def test_every_written_command_is_within_the_limit(tmp_path, session_file, limit: str) -> None:
    from etouch_tools import wellknown as wk
    from etouch_tools.session.reader import SessionReader

    out = tmp_path / "out.mcap"
    proc = subprocess.run([sys.executable, "-m", "etouch_tools", "classify", str(session_file), "-o", str(out),
                           "--max-grip-force-n", limit], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    with SessionReader(out) as reader:
        forces = np.array([float(m.grip_force_n) for _, m in reader.decoded(wk.TOPIC_BEHAVIOUR)])
    assert len(forces) > 0 and np.isfinite(forces).all() and (forces >= 0).all() and (forces <= float(limit)).all()
