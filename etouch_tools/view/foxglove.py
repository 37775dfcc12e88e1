"""The Foxglove layout of a session: the same views as the Rerun blueprint, on the file's topics.

`docs/foxglove-layout.json` is `session_layout()` (regenerate with
`python scripts/make_foxglove_layout.py`). It reads a session file or the live server of
`record --view foxglove` alike: both carry the same topics, CDR with the `.msg` schemas. Two user
scripts (TypeScript, run by Foxglove) derive what Foxglove panels need from the etouch messages:
the heat map as a `foxglove.RawImage` (scaled by the one colour rule of the Rerun views,
`view.rerun_log.PressureScale`: the highest 99th percentile of one frame so far), and the behaviour
decisions as `foxglove.Log` lines. Building the layout needs `foxglove-sdk` (extra `[foxglove]`).
"""

from __future__ import annotations

import json
from typing import Any

from etouch_tools import wellknown as wk

PRESSURE_IMAGE_TOPIC = "/foxglove_script/etouch/pressure_image"
BEHAVIOUR_LOG_TOPIC = "/foxglove_script/etouch/behaviour_log"

# Time of a ROS 2 message as Foxglove hands it to a script ({sec, nsec}; `nanosec` is the .msg name).
PRESSURE_IMAGE_SCRIPT = f"""\
// The pressure grid of each /etouch/skin/frame as a 32FC1 image, 0-1: scaled by the highest 99th
// percentile of one frame's taxels so far (the colour rule of the etouch-tools Rerun views).
import {{ Input }} from "./types.ts";
import {{ RawImage }} from "@foxglove/schemas";

export const inputs = ["{wk.TOPIC_FRAME}"];
export const output = "{PRESSURE_IMAGE_TOPIC}";

let topKpa = 0;

function percentile99(values: ArrayLike<number>): number {{
  const sorted = Array.from(values).sort((a, b) => a - b);
  const pos = 0.99 * (sorted.length - 1);
  const lo = Math.floor(pos);
  const hi = Math.min(lo + 1, sorted.length - 1);
  return sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo);
}}

export default function script(event: Input<"{wk.TOPIC_FRAME}">): RawImage {{
  const frame = event.message;
  const stamp = frame.header.stamp;
  const n = frame.rows * frame.cols;
  if (n > 0) {{
    topKpa = Math.max(topKpa, percentile99(frame.pressure));
  }}
  const scale = topKpa > 0 ? 1 / topKpa : 1;
  const pixels = new Float32Array(n);
  for (let i = 0; i < n; i++) {{
    pixels[i] = Math.min(1, Math.max(0, frame.pressure[i] * scale));
  }}
  return {{
    timestamp: {{ sec: stamp.sec, nsec: stamp.nsec ?? stamp.nanosec }},
    frame_id: frame.header.frame_id,
    width: frame.cols,
    height: frame.rows,
    encoding: "32FC1",
    step: frame.cols * 4,
    data: new Uint8Array(pixels.buffer),
  }};
}}
"""

BEHAVIOUR_LOG_SCRIPT = f"""\
// One log line per behaviour decision (/etouch/behaviour), as in the Rerun view's decision log;
// a stress answer is a warning.
import {{ Input }} from "./types.ts";
import {{ Log }} from "@foxglove/schemas";

export const inputs = ["{wk.TOPIC_BEHAVIOUR}"];
export const output = "{BEHAVIOUR_LOG_TOPIC}";

export default function script(event: Input<"{wk.TOPIC_BEHAVIOUR}">): Log {{
  const m = event.message;
  const stamp = m.header.stamp;
  const response = m.response.replace(/_/g, " ") || "-";
  return {{
    timestamp: {{ sec: stamp.sec, nsec: stamp.nsec ?? stamp.nanosec }},
    level: m.class_name === "stress" ? 3 : 2,
    message: `${{m.class_name}} (conf ${{m.confidence.toFixed(2)}})  grip ${{m.grip_force_n.toFixed(2)}} N  ` +
      `delay ${{m.response_delay_s.toFixed(2)}} s  intensity ${{m.interaction_intensity.toFixed(2)}}  response: ${{response}}`,
    name: "behaviour",
    file: "",
    line: 0,
  }};
}}
"""


def session_layout(class_names: tuple[str, ...] = wk.EMOTIONS) -> Any:
    """Rows: skin (heat map, temperature, proximity) | classes (truth, estimate, response lanes;
    probabilities) | behaviour (grip force, delay, intensity; the decision log)."""
    import foxglove.layouts as fl

    def plot(title: str, series: list[tuple[str, str]], **config: Any) -> Any:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=value, label=label) for value, label in series], **config))

    def row(*items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=p, content=c) for p, c in items])

    frame, estimate, behaviour = wk.TOPIC_FRAME, wk.TOPIC_CLASS, wk.TOPIC_BEHAVIOUR
    heat_map = fl.ImagePanel(title="Pressure (0-1 of the highest so far)", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=PRESSURE_IMAGE_TOPIC, color_mode="colormap", color_map="turbo",
                                      min_value=0.0, max_value=1.0)))
    channels = [fl.PlotSeries(value=f"{frame}.temperature", label="temperature (°C)", array_expansion="byIndex")]
    temperature = fl.PlotPanel(title="Temperature (°C)", config=fl.PlotConfig(paths=channels, show_legend=False))
    proximity = fl.PlotPanel(title="Electrostatic (0-1)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{frame}.electrostatic", label="proximity", array_expansion="byIndex")],
        show_legend=False, min_y_value=0.0, max_y_value=1.0))
    lanes = fl.StateTransitionsPanel(title="Class: truth, estimate, response", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value=f"{wk.TOPIC_LABEL_TRUTH}.class_name", label="truth"),
        fl.StateTransitionsSeries(value=f"{estimate}.class_name", label="estimate"),
        fl.StateTransitionsSeries(value=f"{behaviour}.response", label="response"),
    ]))
    probabilities = plot("Class probabilities", [(f"{estimate}.probabilities[{k}]", name) for k, name in enumerate(class_names)],
                         min_y_value=0.0, max_y_value=1.0)
    commands = plot("Behaviour commands", [(f"{behaviour}.grip_force_n", "grip force (N)"),
                                           (f"{behaviour}.response_delay_s", "response delay (s)"),
                                           (f"{behaviour}.interaction_intensity", "interaction intensity (0-1)")])
    log = fl.LogPanel(title="Behaviour decisions", config=fl.LogConfig(topic_to_render=BEHAVIOUR_LOG_TOPIC))
    content = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1.2, content=row((1.0, heat_map), (1.5, temperature), (1.5, proximity))),
        fl.SplitItem(proportion=1.0, content=row((1.5, lanes), (1.0, probabilities))),
        fl.SplitItem(proportion=1.0, content=row((1.0, commands), (1.2, log))),
    ])
    scripts = {"pressure_image": fl.UserScript(name="etouch pressure image", source_code=PRESSURE_IMAGE_SCRIPT),
               "behaviour_log": fl.UserScript(name="etouch behaviour log", source_code=BEHAVIOUR_LOG_SCRIPT)}
    return fl.Layout(content=content, user_scripts=scripts)


def layout_json(class_names: tuple[str, ...] = wk.EMOTIONS) -> str:
    """The layout as the file `docs/foxglove-layout.json` holds it (indented, stable)."""
    return json.dumps(json.loads(session_layout(class_names).to_json()), indent=2, ensure_ascii=False) + "\n"
