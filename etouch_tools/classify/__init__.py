"""Classification of session files: the SNN slid over each session, written back as annotated channels.

    from etouch_tools.classify import classify_file, ClassifyOptions
    report = classify_file("s.mcap", "s.etouch.mcap", load_model(None), ClassifyOptions(hop_s=1.0))
"""

from etouch_tools.classify.behaviour import RESPONSES, BehaviourCommand, BehaviourConfig, BehaviourGenerator
from etouch_tools.classify.core import ClassifyOptions, classify_file, default_output, plan
from etouch_tools.classify.report import FileReport
from etouch_tools.classify.windows import pack_spikes, unpack_spikes

__all__ = [
    "RESPONSES",
    "BehaviourCommand",
    "BehaviourConfig",
    "BehaviourGenerator",
    "ClassifyOptions",
    "FileReport",
    "classify_file",
    "default_output",
    "pack_spikes",
    "plan",
    "unpack_spikes",
]
