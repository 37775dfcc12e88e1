"""The one way a session is logged to Rerun, for files (`view`) and live (`record --view`) alike.

`RerunLog` wraps one `RecordingStream` and knows the entities, their static parts, the two
timelines and the colours; the file export calls it block by block over a file, the live viewer
item by item as the recording runs, so both show the same views with the same values. The heat
map's colour range follows one rule (`PressureScale`): a file view logs the whole session's once,
a live view logs it as it grows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from etouch_tools.session.model import FrameBlock, SkinLayout
from etouch_tools.view import entities as ent

SCALE_STEP = 1.1  # a live view re-logs the colour range when the top grew by this factor


class PressureScale:
    """Top of the heat map's colour scale: the highest 99th percentile of one frame's taxels
    (one stuck or spiking taxel does not set it; independent of how frames are grouped), else the
    layout's full scale, else 1."""

    def __init__(self, layout: SkinLayout | None = None) -> None:
        self.highest_kpa = 0.0
        self.full_scale = layout.pressure_full_scale if layout is not None else 0.0

    def update(self, pressure_kpa: np.ndarray) -> None:
        flat = np.asarray(pressure_kpa, np.float64).reshape(len(pressure_kpa), -1)
        if not flat.size:
            return
        flat = np.where(np.isfinite(flat), flat, np.nan)
        with np.errstate(all="ignore"):
            per_frame = np.nanpercentile(flat, 99.0, axis=1) if np.isnan(flat).any() else np.percentile(flat, 99.0, axis=1)
        if np.isfinite(per_frame).any():
            self.highest_kpa = max(self.highest_kpa, float(np.nanmax(per_frame)))

    @property
    def top_kpa(self) -> float:
        return self.highest_kpa if self.highest_kpa > 0 else (self.full_scale or 1.0)


class RerunLog:
    """Logs a session's entities to `rec`; times are relative to `start_ns` (the first frame)."""

    def __init__(self, rec: Any, *, start_ns: int, class_names: Sequence[str] = ()) -> None:
        import rerun as rr

        self.rr, self.rec, self.start_ns = rr, rec, int(start_ns)
        self.colors = ent.ClassColors(list(class_names))

    # -- primitives ----------------------------------------------------------------------------------

    def indexes(self, times_ns: np.ndarray, frames: np.ndarray | None) -> list[Any]:
        rel = (np.asarray(times_ns, np.int64) - self.start_ns).astype("timedelta64[ns]")
        cols = [self.rr.TimeColumn(ent.TIMELINE_TIME, duration=rel)]
        if frames is not None:
            cols.append(self.rr.TimeColumn(ent.TIMELINE_FRAME, sequence=np.asarray(frames, np.int64)))
        return cols

    def send(self, entity: str, times_ns: np.ndarray, columns: Any, frames: np.ndarray | None) -> None:
        self.rec.send_columns(entity, indexes=self.indexes(times_ns, frames), columns=columns, strict=True)

    def static(self, entity: str, archetype: Any) -> None:
        self.rec.log(entity, archetype, static=True, strict=True)

    # -- frames --------------------------------------------------------------------------------------

    def frame_statics(self, block: FrameBlock, layout: SkinLayout | None) -> None:
        """Image format, colour map and series names, from the first block."""
        rr = self.rr
        fmt = rr.components.ImageFormat(width=block.cols, height=block.rows, channel_datatype="F32")
        self.static(ent.PRESSURE, rr.DepthImage.from_fields(format=fmt, colormap=ent.PRESSURE_COLORMAP, meter=1.0))
        k, m = block.temperature_c.shape[1], block.electrostatic.shape[1]
        t_names = list(layout.temperature_names) if layout and layout.temperature_count == k else _names("T", k)
        e_names = list(layout.electrostatic_names) if layout and layout.electrostatic_count == m else _names("E", m)
        if k:
            self.static(ent.TEMPERATURE, rr.SeriesLines(names=t_names, widths=[1.0] * k))
        if m:
            self.static(ent.ELECTROSTATIC, rr.SeriesLines(names=e_names, widths=[1.0] * m))

    def frames(self, block: FrameBlock, frames: np.ndarray) -> None:
        """One block of frames as columns: pressure image, temperature and electrostatic series."""
        rr = self.rr
        n = len(block)
        pressure = np.ascontiguousarray(block.pressure_kpa, dtype=np.float32).reshape(n, -1)
        self.send(ent.PRESSURE, block.log_time_ns, rr.DepthImage.columns(buffer=pressure.view(np.uint8)), frames)
        if block.temperature_c.shape[1]:
            self.send(ent.TEMPERATURE, block.log_time_ns, rr.Scalars.columns(scalars=block.temperature_c), frames)
        if block.electrostatic.shape[1]:
            self.send(ent.ELECTROSTATIC, block.log_time_ns, rr.Scalars.columns(scalars=block.electrostatic), frames)

    def pressure_range(self, top_kpa: float, *, at_ns: int | None = None, frame: int | None = None) -> None:
        """The colour range: static (a whole file) or from `at_ns` on (live, as it grows)."""
        if at_ns is None:
            self.static(ent.PRESSURE, self.rr.DepthImage.from_fields(depth_range=[0.0, top_kpa]))
            return
        self.send(ent.PRESSURE, np.array([at_ns], np.int64),
                  self.rr.DepthImage.columns(depth_range=np.array([[0.0, top_kpa]], np.float64)),
                  None if frame is None else np.array([frame], np.int64))

    # -- estimates -----------------------------------------------------------------------------------

    def state_config(self, entity: str, values: list[str], *, hidden: frozenset[str] = frozenset()) -> None:
        colors = np.array([self.colors.color(v) for v in values], dtype=np.uint32)
        self.static(entity, self.rr.StateConfiguration(values=values, labels=[v.title() for v in values], colors=colors,
                                                       visible=[v not in hidden for v in values]))

    def estimate_statics(self, class_names: Sequence[str], *, extra_states: Sequence[str] = ()) -> None:
        """Lane colours and probability series in the model's class order (a class keeps its colour)."""
        names = [str(n) for n in class_names]
        for name in names:
            self.colors.color(name)
        self.state_config(ent.ESTIMATE, list(dict.fromkeys([*self.colors.order(set(names)), *extra_states])))
        colors = np.array([self.colors.color(n) for n in names], dtype=np.uint32)
        self.static(ent.PROBABILITIES, self.rr.SeriesLines(names=names, colors=colors, widths=[2.0] * len(names)))

    def estimates(self, times_ns: np.ndarray, states: list[str], probabilities: np.ndarray, frames: np.ndarray | None) -> None:
        rr = self.rr
        self.send(ent.ESTIMATE, times_ns, rr.StateChange.columns(state=states), frames)
        self.send(ent.PROBABILITIES, times_ns, rr.Scalars.columns(scalars=np.asarray(probabilities, np.float64)), frames)

    # -- behaviour -----------------------------------------------------------------------------------

    def behaviour_statics(self, responses: Sequence[str]) -> None:
        """Step plots and the response lane (colours in the order given: the behaviour map's)."""
        rr = self.rr
        for entity, label in ((ent.GRIP_FORCE, "grip force (N)"), (ent.RESPONSE_DELAY, "response delay (s)"),
                              (ent.INTENSITY, "interaction intensity (0-1)")):
            self.static(entity, rr.SeriesLines(names=[label], widths=[2.0], interpolation_mode="StepAfter"))
        palette = {g: ent.RESPONSE_COLORS[i % len(ent.RESPONSE_COLORS)] for i, g in enumerate(dict.fromkeys(responses))}
        self.static(ent.RESPONSE, rr.StateConfiguration(
            values=list(palette), labels=[g.replace("_", " ") or "(none)" for g in palette],
            colors=np.array(list(palette.values()), dtype=np.uint32)))

    def behaviour(self, times_ns: np.ndarray, commands: list[Any], frames: np.ndarray | None, *,
                  responses: list[str] | None = None) -> None:
        """BehaviourCommand messages (decoded) at their decision times; `responses`: the lane's
        states (default: each command's response)."""
        rr = self.rr
        for entity, fieldname in ((ent.GRIP_FORCE, "grip_force_n"), (ent.RESPONSE_DELAY, "response_delay_s"),
                                  (ent.INTENSITY, "interaction_intensity")):
            values = np.array([float(getattr(m, fieldname)) for m in commands], np.float64)
            self.send(entity, times_ns, rr.Scalars.columns(scalars=values), frames)
        states = [str(m.response) for m in commands] if responses is None else responses
        self.send(ent.RESPONSE, times_ns, rr.StateChange.columns(state=states), frames)
        lines = [event_line(int(t) - self.start_ns, m) for t, m in zip(np.asarray(times_ns).tolist(), commands)]
        levels = ["WARN" if str(m.class_name) == "stress" else "INFO" for m in commands]
        self.send(ent.EVENTS, times_ns, rr.TextLog.columns(text=lines, level=levels), frames)


def event_line(rel_time_ns: int, msg: Any) -> str:
    """One readable line per behaviour decision, starting with its time since the session start."""
    return (
        f"{rel_time_ns / 1e9:7.2f} s  {str(msg.class_name):<9} (conf {float(msg.confidence):.2f})  "
        f"grip {float(msg.grip_force_n):.2f} N  delay {float(msg.response_delay_s):.2f} s  "
        f"intensity {float(msg.interaction_intensity):.2f}  response: {str(msg.response).replace('_', ' ') or '-'}"
    )


def _names(prefix: str, count: int) -> list[str]:
    return [f"{prefix}{i:02d}" for i in range(count)]
