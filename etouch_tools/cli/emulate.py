"""`etouch-tools emulate`: a software e-skin device on UDP or a serial line, with optional faults."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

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
    from etouch_tools.record.emulate import emulate_device

    report = emulate_device(device, faults, udp=udp, pty=pty, serial_device=serial_device, loop_s=loop_s,
                            key_file=key_file, receive=receive, on_line=_first_lines,
                            say=lambda line: err_console.print(line, highlight=False))
    if report_json is not None:
        report_json.write_text(report.to_json())
    err_console.print(
        f"sent {report.packets_sent} packets for {report.frames_acquired} frames: dropped {len(report.dropped)}, "
        f"duplicated {len(report.duplicated)}, reordered {len(report.reordered)}, malformed {len(report.malformed)}, "
        f"undelivered {len(report.undelivered)}; worst lateness {report.late_s * 1000:.1f} ms",
        highlight=False,
    )
    if receive:
        err_console.print(f"received {len(report.commands)} commands from {report.commands_from} "
                          f"({report.commands_malformed} malformed)", highlight=False)
    sys.stdout.flush()


def _first_lines(line: str) -> None:
    print(line, flush=True)  # the first lines of stdout (the commands' URL, the pty's path), for scripts
