"""Names every part of etouch-tools agrees on: topics, message types, classes, the canonical skin."""

from __future__ import annotations

# Topics of a session file (see docs/session-format.md).
TOPIC_LAYOUT = "/etouch/skin/layout"
TOPIC_FRAME = "/etouch/skin/frame"
TOPIC_LABEL_TRUTH = "/etouch/label/truth"
TOPIC_INPUT_SPIKES = "/etouch/snn/input_spikes"
TOPIC_HIDDEN_SPIKES = "/etouch/snn/hidden_spikes"
TOPIC_CLASS = "/etouch/class"
TOPIC_BEHAVIOUR = "/etouch/behaviour"

# Topics written by `classify`; re-classifying replaces them.
ANNOTATED_TOPICS = (TOPIC_INPUT_SPIKES, TOPIC_HIDDEN_SPIKES, TOPIC_CLASS, TOPIC_BEHAVIOUR)

# ROS 2 message types (package schemas/etouch_msgs).
MSG_TACTILE_FRAME = "etouch_msgs/msg/TactileFrame"
MSG_SKIN_LAYOUT = "etouch_msgs/msg/SkinLayout"
MSG_TOUCH_LABEL = "etouch_msgs/msg/TouchLabel"
MSG_SPIKE_RASTER = "etouch_msgs/msg/SpikeRaster"
MSG_CLASS_ESTIMATE = "etouch_msgs/msg/ClassEstimate"
MSG_BEHAVIOUR_COMMAND = "etouch_msgs/msg/BehaviourCommand"

TOPIC_TYPES = {
    TOPIC_LAYOUT: MSG_SKIN_LAYOUT,
    TOPIC_FRAME: MSG_TACTILE_FRAME,
    TOPIC_LABEL_TRUTH: MSG_TOUCH_LABEL,
    TOPIC_INPUT_SPIKES: MSG_SPIKE_RASTER,
    TOPIC_HIDDEN_SPIKES: MSG_SPIKE_RASTER,
    TOPIC_CLASS: MSG_CLASS_ESTIMATE,
    TOPIC_BEHAVIOUR: MSG_BEHAVIOUR_COMMAND,
}

# Session format version (docs/session-format.md, "What changed"), written as `format_version` in the
# `provenance` record of classify's output: the formats differ only in classify's channels.
FORMAT_VERSION = 2

# Format 1's names, still read: the topic and message type of the class estimates
# (schemas/etouch_msgs/v1/; BehaviourCommand kept its type name and byte layout, its fields were renamed).
LEGACY_TOPICS = {"/etouch/emotion": TOPIC_CLASS}
LEGACY_TYPES = {"etouch_msgs/msg/EmotionEstimate": MSG_CLASS_ESTIMATE}

# The four emotion classes, in label-id order.
EMOTIONS = ("stress", "neutral", "comfort", "affection")
LABEL_MAP = {str(i): name for i, name in enumerate(EMOTIONS)}

# TouchLabel.source values.
LABEL_SOURCE_SYNTHETIC = 0
LABEL_SOURCE_ANNOTATOR = 1
LABEL_SOURCE_IMPORTED = 2

# The canonical skin: the model's input (192 features per frame).
CANONICAL_ROWS = 12
CANONICAL_COLS = 12
CANONICAL_TEMPERATURE_CHANNELS = 24   # two thermal pads per 12-taxel module
CANONICAL_ELECTROSTATIC_CHANNELS = 24
CANONICAL_SAMPLE_RATE_HZ = 200.0
CANONICAL_FEATURES = (
    CANONICAL_ROWS * CANONICAL_COLS + CANONICAL_TEMPERATURE_CHANNELS + CANONICAL_ELECTROSTATIC_CHANNELS
)

# Metadata record names.
METADATA_SESSION = "session"
METADATA_LABEL_MAP = "label_map"
METADATA_PROVENANCE = "provenance"
METADATA_RECORDER = "recorder"
METADATA_PRESSURE_SCALE = "pressure_scale"  # an uncalibrated recording's peak, set at import (SkinLayout.pressure_peak)
