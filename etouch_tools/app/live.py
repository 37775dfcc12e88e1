"""Live recording with classify, view and send: `etouch-tools record` as one library call.

    from etouch_tools.app import LiveConfig, record_live
    result = record_live(LiveConfig(output="s.mcap", source="udp://0.0.0.0:5600", classify=True,
                                    send="udp://192.0.2.7:5601", views=("rerun",)))

The recorder (`record/`) writes the session; everything else hangs off one `FanOut`: the live
classifier first (its decisions feed the others), then the viewers and the command sender.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from etouch_tools.app.fanout import FanOut, Sink
from etouch_tools.config import option
from etouch_tools.errors import InvalidDataError
from etouch_tools.record.recorder import RecordOptions, RecordResult, Status
from etouch_tools.session.model import SkinLayout

DEFAULT_SCRIPT = "neutral:5,stress:5,comfort:10,affection:10"
FAST_SIM_WAIT_S = 5.0  # the simulator with --fast waits this long on a full sink queue (no device waits on it)


@dataclass
class LiveConfig:
    """One recording and what runs beside it. Each default lives here once (the CLI shows them)."""

    output: Path | str
    source: str = option("sim", "sim, udp://HOST:PORT (listen) or serial:///dev/ttyX?baud=N.")
    script: str = option(DEFAULT_SCRIPT, "Simulator only: CLASS:SECONDS segments in order, e.g. neutral:5,stress:5.")
    seed: int = option(0, "Simulator only: seed of the synthetic touch (recorded in the file).")
    fast: bool = option(False, "Simulator only: generate as fast as possible instead of in real time.")
    duration_s: float | None = None  # stop after this many seconds of frames
    wait_s: float | None = None  # live: give up when no frame arrived within this long
    layout: SkinLayout | None = None  # None: from the device's first frames (or the canonical skin)
    split_s: float | None = None
    max_size_bytes: int | None = None
    fsync: bool = option(False, "fsync at every flush (once a second): survives power loss, not only a killed process.")
    classify: bool = option(False, "Also run the SNN live and write the spike, class and behaviour channels.")
    model_dir: str | None = None  # with classify: None is the shipped model
    hop_s: float | None = None  # with classify: a decision every this many seconds (None: a quarter window)
    views: tuple[str, ...] = ()  # live viewers: rerun (spawn), rerun+http://..., OUT.rrd, foxglove[:PORT]
    bind: str = option("127.0.0.1", "Address a served view (foxglove, the native viewer of --view rerun) listens on; anything "
                        "but 127.0.0.1 makes the session reachable from the network.")
    send: str | None = None  # with classify: udp://HOST:PORT or serial:///dev/ttyX?baud=N
    overwrite: bool = option(False, "Replace an existing output file.")  # else refused before anything is recorded
    session_extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class LiveResult:
    record: RecordResult
    live: dict[str, Any]  # what the live consumers report (classified windows, commands, views)
    notes: list[str] = field(default_factory=list)  # for the console: where a view is served, ...


def record_live(config: LiveConfig, *, stop: threading.Event | None = None,
                on_status: Callable[[Status], None] | None = None,
                on_ready: Callable[[list[str]], None] | None = None) -> LiveResult:
    """Record until stopped (the event), `duration_s` passes or the device disconnects.

    Bad options (a `--send` without `--classify`, an unknown view, a link that cannot be opened)
    raise before anything is recorded; a consumer failing later never stops the recording.
    `on_ready(lines)` gets what the user must know before it starts (where a view is served)."""
    from etouch_tools.record.recorder import LiveRecorder, record_sim
    from etouch_tools.record.sources import open_source, parse_source

    spec = parse_source(config.source)
    check_output(config)
    if config.send and not config.classify:
        raise InvalidDataError("--send sends the live decisions: it needs --classify")
    lossless = spec.kind == "sim" and config.fast
    fanout, notes = build_fanout(config, wait_when_full_s=FAST_SIM_WAIT_S if lossless else 0.0)
    if on_ready is not None and notes:
        on_ready(notes)
    options = RecordOptions(split_s=config.split_s, max_size_bytes=config.max_size_bytes, fsync=config.fsync,
                            stop=stop or threading.Event(), on_status=on_status, tap=fanout if fanout.sinks else None,
                            on_note=(lambda line: on_ready([line])) if on_ready is not None else None)
    try:
        if spec.kind == "sim":
            from etouch_tools.synth import parse_script

            result = record_sim(Path(config.output), script=parse_script(config.script), seed=config.seed,
                                options=options, layout=config.layout, realtime=not config.fast,
                                duration_s=config.duration_s)
        else:
            recorder = LiveRecorder(open_source(spec), Path(config.output), source_kind=spec.kind, options=options,
                                    layout=config.layout, duration_s=config.duration_s, wait_s=config.wait_s,
                                    session_extra=config.session_extra)
            result = recorder.run()
    finally:
        fanout.close()
    return LiveResult(result, fanout.summary(), notes)


def check_output(config: LiveConfig) -> None:
    """The recording's first file may be written: an existing one is refused unless `overwrite`."""
    from etouch_tools.outpath import first_output
    from etouch_tools.session.atomic import OutputExistsError

    target = first_output(config.output, split=config.split_s is not None or config.max_size_bytes is not None)
    if (target.exists() or target.is_symlink()) and not config.overwrite:
        raise OutputExistsError(f"{target}: exists; pass --overwrite to replace it")


def build_fanout(config: LiveConfig, *, wait_when_full_s: float) -> tuple[FanOut, list[str]]:
    """The classifier (when asked), then each view, then the sender: every link opened now, so a
    bad one is one error before the recording starts."""
    from etouch_tools.app.classifier import LiveClassifier

    sinks: list[Sink] = []
    notes: list[str] = []
    fanout = FanOut([], wait_when_full_s=wait_when_full_s)
    classifier = LiveClassifier(fanout, model_dir=config.model_dir, hop_s=config.hop_s) if config.classify else None
    if classifier is not None:
        sinks.append(classifier)
    class_names = classifier.class_names if classifier is not None else ()
    responses = classifier.responses() if classifier is not None else ()
    try:
        for view in config.views:
            sink, note = open_view(view, class_names=class_names, responses=responses, bind=config.bind)
            sinks.append(sink)
            notes += [note] if note else []
        if config.send:
            from etouch_tools.app.send import CommandSender

            limit = classifier.options.behaviour.max_grip_force_n if classifier is not None else None
            sinks.append(CommandSender(config.send, max_grip_force_n=limit))
    except BaseException:
        for sink in sinks:
            sink.close()
        raise
    fanout.attach(sinks)
    return fanout, notes


def open_view(text: str, *, class_names: tuple[str, ...], responses: tuple[str, ...], bind: str) -> tuple[Sink, str]:
    """One `--view` value: `rerun` (the native viewer), a `rerun+http://` URL, `OUT.rrd`, or
    `foxglove[:PORT]` (a Foxglove WebSocket server; port 8765 by default)."""
    if text == "foxglove" or text.startswith("foxglove:"):
        from etouch_tools.app.foxglove_live import FoxgloveLive, parse_port

        sink = FoxgloveLive(host=bind, port=parse_port(text), class_names=class_names)
        return sink, sink.announcement()
    if text == "rerun" or text.startswith("rerun+") or text.endswith(".rrd"):
        from etouch_tools.app.rerun_live import RerunLive
        from etouch_tools.view.targets import RerunTarget

        from etouch_tools.netbind import exposed_line, reachable_addresses, url_host
        from etouch_tools.view.targets import VIEWER_PORT

        target = RerunTarget.parse("spawn" if text == "rerun" else text, bind=bind)
        note = exposed_line(bind, "rerun: the native viewer's gRPC server",
                            urls=[f"rerun+http://{url_host(h)}:{VIEWER_PORT}/proxy" for h in reachable_addresses(bind)]
                            ) if target.kind == "spawn" else None
        return RerunLive(target, class_names=class_names, responses=responses), note or ""
    raise InvalidDataError(f"--view {text!r}: use rerun, rerun+http://HOST:PORT/proxy, OUT.rrd or foxglove[:PORT]")
