"""The Rerun view of session files: one recording per file, with its layout embedded.

    from etouch_tools.view import export_rrd
    report = export_rrd("session.etouch.mcap", "session.rrd")   # report.missing_line() says what is lacking

`view_session(path, connect)` logs to any sink: `connect(rec, blueprint)` calls `rec.save`,
`rec.spawn`, `rec.connect_grpc` or `rec.serve_grpc`. rerun is imported only when a view is made.
"""

from __future__ import annotations

from etouch_tools.view.export import ViewReport, export_rrd, recording_id_for, view_session
from etouch_tools.view.rerun_log import event_line

__all__ = ["ViewReport", "event_line", "export_rrd", "recording_id_for", "view_session"]
