"""The session panel of the view: metadata, layout, channels, and what the file lacks (markdown)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from etouch_tools import jsonio
from etouch_tools import wellknown as wk
from etouch_tools.errors import EtouchError

MAX_INFO_KEYS = 64  # metadata keys listed per record (a 10^5-class label map is not a 10^5-line panel)


def info_markdown(path: Path, plan: Any, report: Any) -> str:
    lines = [f"## {report.session_id or path.stem}", "", f"file `{path.name}`" + (" (truncated)" if report.truncated else "")]
    missing = report.missing_line()
    if missing:
        lines += ["", f"**Missing:** {missing.split(': ', 1)[1]}"]
    layout = plan.layout
    if layout is not None:
        lines += [
            "",
            f"skin `{layout.sensor_model}`: {layout.rows}x{layout.cols} taxels ({layout.pressure_unit}), "
            f"{layout.temperature_count} temperature, {layout.electrostatic_count} electrostatic channels, "
            f"{layout.sample_rate_hz:.5g} Hz (median)",
        ]
    if report.frames:
        lines.append(f"{report.frames} frames over {report.duration_s:.2f} s")
    lines += ["", "| channel | type | messages |", "|---|---|---|"]
    for topic, (msgtype, count) in sorted(plan.channels.items()):
        lines.append(f"| `{topic}` | {msgtype.rsplit('/', 1)[-1]} | {count} |")
    for name in (wk.METADATA_SESSION, wk.METADATA_PROVENANCE, wk.METADATA_LABEL_MAP):
        values = plan.metadata.get(name)
        if values:
            lines += ["", f"**{name}**", ""]
            keys = sorted(values)
            lines += [f"- {key}: {_short(values[key])}" for key in keys[:MAX_INFO_KEYS]]
            if len(keys) > MAX_INFO_KEYS:
                lines.append(f"- ... and {len(keys) - MAX_INFO_KEYS} more")
    others = sorted(set(plan.metadata) - {wk.METADATA_SESSION, wk.METADATA_PROVENANCE, wk.METADATA_LABEL_MAP})
    if others:
        lines += ["", "other metadata: " + ", ".join(f"`{n}`" for n in others)]
    if report.notes:
        lines += ["", "**Notes**", ""] + [f"- {note}" for note in report.notes]
    return "\n".join(lines) + "\n"


def _short(value: str, limit: int = 120) -> str:
    try:  # JSON-encoded values read better compact (parsed within the bounds of any JSON from a file)
        if value[:1] in "[{" and len(value) <= 1 << 16:
            value = json.dumps(jsonio.loads(value, where="metadata"), separators=(",", ":"))
    except EtouchError:
        pass
    return value if len(value) <= limit else value[: limit - 1] + "…"
