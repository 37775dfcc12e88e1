"""The simulated skin's shape as options (`synth dataset`, `synth session`): the canonical skin
unless told otherwise. Its defaults are the canonical layout's, read from it, not restated."""

from __future__ import annotations

from dataclasses import astuple, dataclass

from etouch_tools.config import option
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import SkinLayout

_CANONICAL = SkinLayout.canonical()
_LAYOUT_HELP = (f"Skin layout option; the default is the canonical {_CANONICAL.rows}x{_CANONICAL.cols} skin with "
                f"{_CANONICAL.temperature_count} temperature and {_CANONICAL.electrostatic_count} electrostatic channels.")


@dataclass(frozen=True)
class SkinSpec:
    """Rows, columns, pitch, channel counts and frame rate of a simulated skin."""

    rows: int = option(_CANONICAL.rows, "Pressure grid rows. " + _LAYOUT_HELP)
    cols: int = option(_CANONICAL.cols, "Pressure grid columns.")
    pitch_mm: float = option(_CANONICAL.taxel_pitch_mm, "Distance between taxel centres, mm.")
    temperature_channels: int = option(_CANONICAL.temperature_count, "Number of temperature channels (degC).")
    electrostatic_channels: int = option(_CANONICAL.electrostatic_count, "Number of electrostatic proximity channels (0-1).")
    rate_hz: float = option(_CANONICAL.sample_rate_hz, "Frame rate, Hz.")

    def layout(self) -> SkinLayout:
        """The canonical layout itself when nothing differs from it, else a skin of this shape."""
        if (min(self.rows, self.cols) < 1 or self.pitch_mm <= 0 or self.rate_hz <= 0
                or min(self.temperature_channels, self.electrostatic_channels) < 0):
            raise InvalidDataError("the skin needs rows, cols, pitch and rate > 0 and channel counts >= 0")
        if astuple(self) == astuple(SkinSpec()):
            return SkinLayout.canonical()
        return SkinLayout(
            rows=self.rows, cols=self.cols, sample_rate_hz=self.rate_hz, sensor_model=f"etouch-sim-{self.rows}x{self.cols}",
            taxel_pitch_mm=self.pitch_mm, pressure_full_scale=_CANONICAL.pressure_full_scale,
            temperature_names=tuple(f"T{i:02d}" for i in range(self.temperature_channels)),
            electrostatic_names=tuple(f"E{i:02d}" for i in range(self.electrostatic_channels)),
        )
