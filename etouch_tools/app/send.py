"""Commands back to the robot as they are decided (`record --classify --send URL`).

Each decision becomes one command packet (`record.commands`) on a link that never blocks: what
the link cannot take is dropped and counted. The sink also keeps the loop's latency: from the
arrival of the frame that completed the window to the command leaving, with the SNN's share.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from etouch_tools.app.fanout import Sink
from etouch_tools.record.commands import CommandLink, UnsafeCommand, encode_command, open_link, parse_target


class CommandSender(Sink):
    name = "send"
    option = "--send"
    wants_frames = False
    wants_decisions = True
    inline = True  # its link never blocks: sent from the classifier's thread, as soon as decided

    def __init__(self, url: str, *, max_grip_force_n: float | None = None) -> None:
        self.link: CommandLink = open_link(parse_target(url))
        self.max_grip_force_n = max_grip_force_n  # the classifier's configured limit, checked again here
        self.latency_ns: list[int] = []  # frame arrival -> command sent, per sent live decision
        self.snn_ns: list[int] = []

    def decision(self, decision: Any) -> None:
        try:
            packet = encode_command(decision.command(), max_grip_force_n=self.max_grip_force_n)
        except UnsafeCommand:
            self.link.stats.drop("outside the limits")  # never sent; counted in the summary
            return
        sent = self.link.send(packet)
        if sent and decision.received_mono_ns is not None:
            self.latency_ns.append(time.monotonic_ns() - decision.received_mono_ns)
            self.snn_ns.append(decision.snn_ns)

    def close(self) -> None:
        self.link.close()

    def summary(self) -> dict[str, Any]:
        stats = self.link.stats
        out: dict[str, Any] = {"commands_to": self.link.url, "commands_sent": stats.sent, "commands_dropped": stats.dropped}
        if stats.refused:
            out["commands_refused"] = stats.refused
        if stats.errors:
            out["commands_drop_reasons"] = dict(stats.errors)
        if self.latency_ns:
            out["command_latency_ms"] = percentiles_ms(self.latency_ns)
            out["snn_ms"] = percentiles_ms(self.snn_ns)
        return out


def percentiles_ms(values_ns: list[int]) -> dict[str, float]:
    v = np.asarray(values_ns, np.float64) / 1e6
    return {"n": int(len(v)), "p50": round(float(np.percentile(v, 50)), 4), "p99": round(float(np.percentile(v, 99)), 4),
            "max": round(float(v.max()), 4)}
