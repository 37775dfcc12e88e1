"""Entity paths, timelines and colours of the Rerun view of a session (tests and docs name these)."""

from __future__ import annotations

APP_ID = "etouch-tools"

# Timelines: seconds since the session start (first frame), and the frame index in the file.
TIMELINE_TIME = "time"
TIMELINE_FRAME = "frame"

PRESSURE = "/skin/pressure"
TEMPERATURE = "/skin/temperature"
ELECTROSTATIC = "/skin/electrostatic"
INPUT_SPIKES = "/snn/input_spikes"
HIDDEN_SPIKES = "/snn/hidden_spikes"
ESTIMATE = "/class/estimate"
TRUTH = "/class/truth"
PROBABILITIES = "/class/probabilities"
GRIP_FORCE = "/behaviour/grip_force_n"
RESPONSE_DELAY = "/behaviour/response_delay_s"
INTENSITY = "/behaviour/interaction_intensity"
RESPONSE = "/behaviour/response"
EVENTS = "/behaviour/events"
INFO = "/session/info"

# Truth lane value for time no label covers (a gap between labelled segments).
UNLABELLED = "unlabelled"

# 0xRRGGBBAA per emotion, in wellknown.EMOTIONS order.
EMOTION_COLORS = {
    "stress": 0xE53935FF,
    "neutral": 0x78909CFF,
    "comfort": 0x43A047FF,
    "affection": 0xD81B60FF,
}
OTHER_COLOR = 0xFFB300FF
# Your own classes (not the emotions) take these, in label-map order, skipping the emotions' hues.
CLASS_COLORS = (0xFFB300FF, 0x1E88E5FF, 0x8E24AAFF, 0x00ACC1FF, 0x7CB342FF, 0xF4511EFF, 0x3949ABFF, 0xC0CA33FF,
                0x6D4C41FF, 0x00897BFF, 0xFDD835FF, 0x5E35B1FF, 0x039BE5FF, 0xEC407AFF, 0x546E7AFF, 0x9E9D24FF)


UNLABELLED_COLOR = 0x616161FF
FIXED_COLORS = {**EMOTION_COLORS, UNLABELLED: UNLABELLED_COLOR}


class ClassColors:
    """Colour per class name, the same in every lane and plot of one view: an emotion keeps its
    own colour; other names take `CLASS_COLORS` in the order they are first met (label map first)."""

    def __init__(self, names: list[str] | tuple[str, ...] = ()) -> None:
        self._colors: dict[str, int] = {}
        self._rank: dict[str, int] = {}  # order first met: linear in the names, however many
        self._own = 0  # names met that are not fixed
        for name in names:
            self.color(name)

    def color(self, name: str) -> int:
        if name not in self._colors:
            if name in FIXED_COLORS:
                self._colors[name] = FIXED_COLORS[name]
            else:
                self._colors[name] = CLASS_COLORS[self._own % len(CLASS_COLORS)]
                self._own += 1
            self._rank[name] = len(self._rank)
        return self._colors[name]

    def order(self, names: list[str] | set[str]) -> list[str]:
        """Names in label-map order (names not yet met last, by name)."""
        last = len(self._rank)
        return sorted(names, key=lambda n: (self._rank.get(n, last), n))


# A lane (truth, estimate, gesture) shows at most this many distinct states; the rest are one
# state, OTHER_STATE, with a note (a file of 10^6 distinct labels stays a view, not a hang).
MAX_LANE_STATES = 64
OTHER_STATE = "other (more than 64)"


def cap_states(values: list[str], order: list[str], *, limit: int = MAX_LANE_STATES) -> tuple[list[str], list[str], int]:
    """(values with names past the first `limit` of `order` as OTHER_STATE, the states shown, how
    many distinct names were folded into OTHER_STATE)."""
    shown = list(dict.fromkeys(order))
    if len(shown) <= limit:
        return values, shown, 0
    keep = set(shown[:limit])
    return [v if v in keep else OTHER_STATE for v in values], [*shown[:limit], OTHER_STATE], len(shown) - limit

# Input-raster colours by modality (pressure taxels, then temperature, then electrostatic).
PRESSURE_SPIKE_COLOR = 0xFF8F00FF
TEMPERATURE_SPIKE_COLOR = 0xE53935FF
ELECTROSTATIC_SPIKE_COLOR = 0x1E88E5FF
HIDDEN_SPIKE_COLOR = 0x8E24AAFF

# Response lanes get colours from this cycle, in order of first appearance.
RESPONSE_COLORS = (0x26A69AFF, 0x5C6BC0FF, 0xFFA726FF, 0xAB47BCFF, 0x8D6E63FF, 0x29B6F6FF, 0xD4E157FF, 0xEC407AFF)

PRESSURE_COLORMAP = "Inferno"
