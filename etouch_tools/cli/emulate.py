"""`etouch-tools emulate`: a software e-skin device on UDP or a serial line, with optional faults."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from collections.abc import Callable
from typing import Annotated, Any

import typer

from etouch_tools.cli._app import app, err_console, guarded
from etouch_tools.cli._options import config_options
from etouch_tools.record.emulate import DeviceConfig, Faults  # their fields are the options: defaults and help live there once


@app.command()
@guarded
@config_options(DeviceConfig, into="device", names={"duration_s": "--duration"})
@config_options(Faults, into="faults", settings={"pause_at_s": {"show_default": False}})
def emulate(
    *,
    udp: Annotated[str | None, typer.Option("--udp", help="Send UDP datagrams to HOST:PORT (e.g. 127.0.0.1:5600).", show_default=False)] = None,
    pty: Annotated[bool, typer.Option("--pty", help="Create a pseudo-terminal and stream serial lines into it; its path is printed first.")] = False,
    serial_device: Annotated[str | None, typer.Option("--serial", help="Stream serial lines to this existing port (e.g. one end of a null-modem pair).", show_default=False)] = None,
    device: DeviceConfig,
    loop_s: Annotated[float | None, typer.Option("--loop-s", help="Simulate only this many seconds once and repeat them (for high rates and large grids).", min=0.01, show_default=False)] = None,
    faults: Faults,
    key_file: Annotated[Path | None, typer.Option("--key-file", help="Sign every packet with this shared key (32+ hex digits or 16+ bytes): the MAC of the wire format, for record --source ...?key-file=PATH.", show_default=False)] = None,
    report_json: Annotated[Path | None, typer.Option("--report-json", help="Write what was sent (sequences dropped, damaged, ...) and, with --receive, every command received as JSON here.", show_default=False)] = None,
    receive: Annotated[bool, typer.Option("--receive", help="Play the robot: also receive the recorder's commands (record --classify --send), with their receive times, into --report-json; over UDP on --receive-port, over --pty on the same line.")] = False,
) -> None:
    """Stream the synthetic skin like a device, at its real rate: over UDP (--udp) or a serial line (--pty, --serial).

    Exit code 0 when done, 1 when the link cannot be opened.
    """
    from etouch_tools.errors import InvalidDataError
    from etouch_tools.record.emulate import (
        CommandReceiver, Emulator, damage_line, device_layout, fd_sender, line_encoder, open_pty, parse_grid,
        serial_port_sender, udp_sender, wait_for_reader,
    )

    if sum((udp is not None, pty, serial_device is not None)) != 1:
        raise InvalidDataError("choose exactly one link: --udp HOST:PORT, --pty or --serial DEVICE")
    rows, cols = parse_grid(device.grid)
    layout = device_layout(rows, cols, rate_hz=device.rate_hz, temperature_channels=device.temperature_channels,
                           electrostatic_channels=device.electrostatic_channels)
    if receive and serial_device is not None:
        raise InvalidDataError("--receive works with --udp or --pty")
    closers: list[Any] = []
    encode: Callable[..., bytes] | None = None
    damage_fn, receiver = None, None
    key = None
    if key_file is not None:
        from functools import partial

        from etouch_tools.record.emulate import udp_packet
        from etouch_tools.record.wire import read_key_file

        try:
            key = read_key_file(str(key_file))
        except (OSError, ValueError) as exc:
            raise InvalidDataError(f"--key-file {key_file}: {getattr(exc, 'strerror', None) or exc}") from None
        encode = partial(udp_packet, key=key)
    if udp is not None:
        host, _, port = udp.rpartition(":")
        if not host or not port.isdigit():
            raise InvalidDataError(f"--udp {udp!r}: expected HOST:PORT")
        if receive:
            receiver = CommandReceiver(udp=("127.0.0.1", device.receive_port))
            print(f"commands: {receiver.url}", flush=True)  # first line of stdout, for scripts
        send, close = udp_sender(host, int(port))
        closers.append(close)
        link = f"udp://{host}:{port}"
    else:
        encode, damage_fn = line_encoder(device.line_format, key=key), damage_line
        if pty:
            import os

            master, slave, path = open_pty()
            os.close(slave)  # the reader's end: its opening is what the emulator waits for
            send = fd_sender(master)
            # let the reader drain the last lines: closing a pty master discards what is unread
            closers += [lambda: time.sleep(1.0), lambda: os.close(master)]
            link = path
            print(f"serial device: {path}", flush=True)  # first line of stdout, for scripts
            err_console.print(f"waiting for a program to open {path} ...", highlight=False)
            if not wait_for_reader(master):
                raise InvalidDataError(f"{path}: nobody opened it within 10 minutes")
            receiver = CommandReceiver(fd=master) if receive else None
        else:
            send, close = serial_port_sender(serial_device, baud=device.baud)  # type: ignore[arg-type]
            closers.append(close)
            link = str(serial_device)
    emulator = Emulator(send, layout=layout, duration_s=device.duration_s, seed=device.seed, faults=faults, encode=encode,
                        script=device.script, loop_s=loop_s, first_sequence=device.first_sequence, damage_fn=damage_fn,
                        keep_send_times=receive)
    err_console.print(f"streaming {rows}x{cols} with {device.temperature_channels} temperature and {device.electrostatic_channels} "
                      f"electrostatic channels at {device.rate_hz:g} Hz for {device.duration_s:g} s to {link}", highlight=False)
    if device.delay_s:
        time.sleep(device.delay_s)
    try:
        report = emulator.run()
    except KeyboardInterrupt:  # Ctrl-C: report what was sent so far
        report = emulator.report
    finally:
        if receiver is not None:
            try:
                receiver.wait_quiet(device.receive_linger_s)
            except KeyboardInterrupt:
                pass
            receiver.close()
            receiver.fill(emulator.report)
        for close in closers:
            close()
    if report_json is not None:
        report_json.write_text(report.to_json())
    err_console.print(
        f"sent {report.packets_sent} packets for {report.frames_acquired} frames: dropped {len(report.dropped)}, "
        f"duplicated {len(report.duplicated)}, reordered {len(report.reordered)}, malformed {len(report.malformed)}, "
        f"undelivered {len(report.undelivered)}; worst lateness {report.late_s * 1000:.1f} ms",
        highlight=False,
    )
    if receiver is not None:
        err_console.print(f"received {len(report.commands)} commands from {report.commands_from} "
                          f"({report.commands_malformed} malformed)", highlight=False)
    sys.stdout.flush()
