"""The live Foxglove view of a recording (`record --view foxglove[:PORT]`).

A Foxglove WebSocket server (the `foxglove-sdk` package, extra `[foxglove]`) publishes the
session's own topics with their own encoding: ROS 2 CDR messages, the `.msg` schemas the file
embeds, the same bytes the file gets. So Foxglove shows a live session as it shows the file, and
one layout (`docs/foxglove-layout.json`) serves both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from etouch_tools import wellknown as wk
from etouch_tools.app.fanout import LiveFrames, Sink
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.netbind import DEFAULT_BIND, exposed_line, reachable_addresses, url_host
from etouch_tools.session import codec
from etouch_tools.session.model import SkinLayout

FOXGLOVE_EXTRA_HINT = "pip install 'etouch-tools[foxglove]'"
DEFAULT_PORT = 8765  # Foxglove's own default
LIVE_TOPICS = (wk.TOPIC_LAYOUT, wk.TOPIC_FRAME, wk.TOPIC_INPUT_SPIKES, wk.TOPIC_HIDDEN_SPIKES, wk.TOPIC_CLASS,
               wk.TOPIC_BEHAVIOUR)


def parse_port(text: str) -> int:
    """`foxglove` (port 8765) or `foxglove:PORT` (0: any free port)."""
    _, _, port = text.partition(":")
    if not port:
        return DEFAULT_PORT
    if not port.isdigit() or int(port) > 65535:
        raise InvalidDataError(f"--view {text!r}: expected foxglove or foxglove:PORT")
    return int(port)


def require_foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise EtouchError(f"--view foxglove needs the foxglove-sdk package, which is not installed: {FOXGLOVE_EXTRA_HINT}") from None
    return foxglove


class FoxgloveLive(Sink):
    name = "foxglove"
    option = "--view foxglove"
    wants_decisions = True

    def __init__(self, *, host: str = DEFAULT_BIND, port: int = DEFAULT_PORT, class_names: Sequence[str] = ()) -> None:
        foxglove = require_foxglove()
        self.host = host
        self.context = foxglove.Context()  # ours alone: nothing global is touched
        try:
            self.server = foxglove.start_server(name="etouch-tools record", host=host, port=port, context=self.context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own untyped errors for a taken port
            raise EtouchError(f"--view foxglove: cannot serve on {host}:{port} ({exc})") from None
        self.port = int(self.server.port)
        topics = LIVE_TOPICS if class_names else (wk.TOPIC_LAYOUT, wk.TOPIC_FRAME)
        self.channels = {t: self._channel(foxglove, t) for t in topics}
        self.messages_sent = 0

    def _channel(self, foxglove: Any, topic: str) -> Any:
        msgtype = wk.TOPIC_TYPES[topic]
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=codec.msgdef(msgtype).encode())
        return foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self.context)

    @property
    def url(self) -> str:
        return f"ws://{url_host(self.host)}:{self.port}"

    def announcement(self) -> str:
        line = f"foxglove: serving the live session on {self.url} (Foxglove: Open connection > Foxglove WebSocket; layout docs/foxglove-layout.json)"
        exposed = exposed_line(self.host, "", urls=[f"ws://{url_host(h)}:{self.port}" for h in reachable_addresses(self.host)])
        return line + (f";{exposed[1:]}" if exposed else "")  # one line: "...; bound to ADDR: the session is reachable ..."

    def _log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        channel = self.channels.get(topic)
        if channel is not None:
            channel.log(bytes(data), log_time=int(log_time_ns))
            self.messages_sent += 1

    def start(self, layout: SkinLayout) -> None:
        self._layout = layout

    def frames(self, frames: LiveFrames) -> None:
        block = frames.block
        if frames.first_index == 0:
            t0 = int(block.log_time_ns[0])
            self._log(wk.TOPIC_LAYOUT, codec.encode_layout(self._layout, stamp_ns=t0, frame_id="skin"), t0)
        buf, size = codec.encode_frames(block, frame_id="skin")
        rows = buf.reshape(-1, size)
        for k in range(len(block)):
            self._log(wk.TOPIC_FRAME, rows[k].tobytes(), int(block.log_time_ns[k]))

    def decision(self, decision: Any) -> None:
        for msg in decision.messages:
            self._log(msg.topic, msg.data, msg.log_time_ns)

    def close(self) -> None:
        self.server.stop()

    def summary(self) -> dict[str, Any]:
        return {"foxglove_url": self.url, "foxglove_messages_sent": self.messages_sent}
