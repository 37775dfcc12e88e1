"""Writing session files: MCAP, profile ros2, zstd chunks, flushed at least once a second.

Through the package's own MCAP writer (`session.mcap_out.IndexedWriter`): frames, all of one size,
go in as numpy-built runs of records (the bytes of one message at a time, tested), and a chunk
reaches the OS as soon as it is full.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, BinaryIO

from mcap.records import Channel, Message, Schema
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.session import codec
from etouch_tools.session.mcap_out import CHUNK_SIZE_BYTES, IndexedWriter
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel

FLUSH_INTERVAL_S = 1.0


class SessionWriter:
    """Writes one session file. Use as a context manager; `close()` writes the summary.

    Frames are checked (finite, layout shape) before they are written. Chunks are closed
    and handed to the OS at least every `flush_interval_s`, so a killed process loses
    at most about that much.
    """

    def __init__(
        self,
        path_or_stream: Path | str | BinaryIO,
        *,
        frame_id: str = "skin",
        flush_interval_s: float = FLUSH_INTERVAL_S,
        fsync: bool = False,
        chunk_size_bytes: int = CHUNK_SIZE_BYTES,
    ) -> None:
        if isinstance(path_or_stream, (str, Path)):
            self._stream: BinaryIO = open(path_or_stream, "wb")  # noqa: SIM115 (closed in close())
            self._owns_stream = True
        else:
            self._stream, self._owns_stream = path_or_stream, False
        self.frame_id = frame_id
        self._flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._last_flush = time.monotonic()
        # chunks close on size only (no time span), as a recorder's flushes already bound them in time
        self._writer = IndexedWriter(self._stream, chunk_size_bytes=chunk_size_bytes, chunk_span_ns=None)
        self._writer.start(Profile.ROS2, f"etouch-tools {__version__}")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.layout: SkinLayout | None = None
        self._pressure_peak_written = False
        self.frames_written = 0
        self.closed = False

    # -- context manager -----------------------------------------------------------------------

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- records -------------------------------------------------------------------------------

    def channel_id(self, topic: str, msgtype: str | None = None) -> int:
        """The channel for a topic, registered (with its schema) on first use."""
        if topic not in self._channels:
            msgtype = msgtype or wk.TOPIC_TYPES[topic]
            if msgtype not in self._schemas:
                sid = len(self._schemas) + 1  # ids from 1 (0 means "no schema")
                self._writer.add_schema(Schema(id=sid, name=msgtype, encoding=SchemaEncoding.ROS2,
                                               data=codec.msgdef(msgtype).encode()))
                self._schemas[msgtype] = sid
            cid = len(self._channels) + 1
            self._writer.add_channel(Channel(id=cid, topic=topic, message_encoding=MessageEncoding.CDR,
                                             schema_id=self._schemas[msgtype], metadata={}))
            self._channels[topic] = cid
        return self._channels[topic]

    def write_raw(self, topic: str, data: bytes, *, log_time_ns: int, msgtype: str | None = None) -> None:
        """Write one already-encoded message; log_time = publish_time, as everywhere here."""
        channel = self.channel_id(topic, msgtype)
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        t = int(log_time_ns)
        codec.check_stamp("log time", t)
        self._writer.add_message(Message(channel_id=channel, sequence=seq, log_time=t, publish_time=t, data=bytes(data)))
        self._writer.close_if_full()
        self._maybe_flush()

    def write(self, topic: str, *, log_time_ns: int, **fields: Any) -> None:
        """Encode and write one message of the topic's type; header is stamped log_time_ns."""
        fields.setdefault("header", (int(log_time_ns), self.frame_id))
        self.write_raw(topic, codec.encode(wk.TOPIC_TYPES[topic], **fields), log_time_ns=log_time_ns)

    def write_layout(self, layout: SkinLayout, *, log_time_ns: int) -> None:
        self.layout = layout
        data = codec.encode_layout(layout, stamp_ns=log_time_ns, frame_id=self.frame_id)
        self.write_raw(wk.TOPIC_LAYOUT, data, log_time_ns=log_time_ns)
        if layout.pressure_peak > 0:  # e.g. a segment cut from an imported recording: its parent's peak
            self.write_pressure_peak(layout.pressure_peak)

    def write_pressure_peak(self, peak: float) -> None:
        """Record an uncalibrated recording's peak (`session.model.recording_peak`), once; may come
        after the frames (an import knows it only then). Readers see it as `layout().pressure_peak`."""
        if self._pressure_peak_written:
            raise InvalidDataError("the pressure peak of this session is already recorded")
        self._writer.add_metadata(wk.METADATA_PRESSURE_SCALE, codec.encode_pressure_scale(peak))
        self._pressure_peak_written = True
        if self.layout is not None:
            self.layout = replace(self.layout, pressure_peak=float(peak))

    def write_frames(self, block: FrameBlock) -> None:
        """Write a block of frames (checked: finite values, the layout's shape)."""
        if self.layout is not None:
            self.layout.check_block(block)
        bad = block.nonfinite_rows()
        if len(bad):
            raise InvalidDataError(f"frame {int(block.sequence[bad[0]])} holds NaN or infinite values")
        buf, size = codec.encode_frames(block, frame_id=self.frame_id)
        if len(block):
            seq = self._sequence.get(wk.TOPIC_FRAME, 0)
            self._writer.add_equal_messages(self.channel_id(wk.TOPIC_FRAME), buf.reshape(-1, size), block.log_time_ns,
                                            first_sequence=seq, after_run=self._after_run)
            self._sequence[wk.TOPIC_FRAME] = seq + len(block)
        self.frames_written += len(block)

    def _after_run(self) -> None:
        self._writer.close_if_full()
        self._maybe_flush()

    def write_label(self, label: TouchLabel, *, topic: str = wk.TOPIC_LABEL_TRUTH) -> None:
        data = codec.encode_label(label, frame_id=self.frame_id)
        self.write_raw(topic, data, log_time_ns=label.start_time_ns)

    def write_metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record; values that are not strings are stored as JSON."""
        self._writer.add_metadata(name, metadata_values(values))

    def write_attachment(self, name: str, data: bytes, *, media_type: str, log_time_ns: int) -> None:
        self._writer.write_attachment(name, data, media_type=media_type, log_time_ns=log_time_ns)

    # -- durability ----------------------------------------------------------------------------

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()
            self._last_flush = now

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS (and to disk when fsync is on)."""
        self._writer.close_chunk()
        self._stream.flush()
        if self._fsync and hasattr(self._stream, "fileno"):
            os.fsync(self._stream.fileno())

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._stream.flush()
        if self._owns_stream:
            self._stream.close()


def metadata_values(values: dict[str, Any]) -> dict[str, str]:
    """A metadata record's values as MCAP stores them: strings, anything else as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}


def session_metadata(
    *,
    session_id: str,
    source: str,
    layout: SkinLayout,
    generator: str = "",
    seed: int | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The `session` metadata record every file carries."""
    return {
        "session_id": session_id,
        "source": source,
        "skin_model": layout.sensor_model,
        "sample_rate_hz": str(layout.sample_rate_hz),
        "generator": generator,
        "seed": "" if seed is None else str(seed),
        "tool_version": __version__,
        **extra,
    }

