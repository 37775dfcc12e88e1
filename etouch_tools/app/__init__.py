"""Applications that combine the stages: live recording with classify, view and send; the demo.

    from etouch_tools.app import LiveConfig, record_live, run_demo

The layer above `classify` and `view`; `record` and `view` stay leaves that know nothing of it.
"""

from etouch_tools.app.demo import DemoResult, run_demo
from etouch_tools.app.fanout import FanOut, LiveFrames, Sink
from etouch_tools.app.live import LiveConfig, LiveResult, record_live

__all__ = ["DemoResult", "FanOut", "LiveConfig", "LiveFrames", "LiveResult", "Sink", "record_live", "run_demo"]
