"""The only place that knows how etouch messages are encoded (ROS 2 CDR, little-endian).

General messages go through the rosbags typestore, built from the package's own `.msg`
files. Tactile frames, the bulk of every file, also have a vectorised path: all frames of a
session share one byte layout, so a batch encodes or decodes as one numpy structured array.
Tests check both paths give identical bytes.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError, SchemaMismatchError
from etouch_tools.session.cdr import CDR_LE_HEADER, CdrReader, CdrWriter, check_fits, check_stamp, own_msgdef
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel

_MSG_NAMES = ("TactileFrame", "SkinLayout", "TouchLabel", "SpikeRaster", "ClassEstimate", "BehaviourCommand")
# format 1's types that format 2 renamed, read from schemas/etouch_msgs/v1/ (BehaviourCommand kept its
# name and byte layout: the current definition decodes format 1's too)
_LEGACY_MSG_NAMES = ("EmotionEstimate",)


def msg_dir() -> Path:
    """The directory of the `.msg` files: inside the installed package, else the source tree."""
    installed = resources.files("etouch_tools") / "_schemas" / "etouch_msgs" / "msg"
    if installed.is_dir():
        return Path(str(installed))
    source = Path(__file__).resolve().parents[2] / "schemas" / "etouch_msgs" / "msg"
    if source.is_dir():
        return source
    raise FileNotFoundError("etouch_msgs .msg files are missing from the installation")


@functools.cache
def typestore() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for folder, names in ((msg_dir(), _MSG_NAMES), (msg_dir().parent / "v1", _LEGACY_MSG_NAMES)):
        for name in names:
            types.update(get_types_from_msg((folder / f"{name}.msg").read_text(), f"etouch_msgs/msg/{name}"))
    store.register(types)
    return store


@functools.cache
def msgdef(msgtype: str) -> str:
    """Full ros2msg schema text (what MCAP embeds): our commented `.msg`, then its dependencies."""
    own = (msg_dir() / f"{msgtype.rsplit('/', 1)[-1]}.msg").read_text()
    if (fast := own_msgdef(own)) is not None:  # without building the typestore (tested equal)
        return fast
    generated, _digest = typestore().generate_msgdef(msgtype, ros_version=2)
    _main, sep, deps = generated.partition("=" * 80 + "\n")
    return own.rstrip("\n") + "\n" + sep + deps if sep else own


def encode(msgtype: str, **fields: Any) -> bytes:
    """Encode one message; `header` may be given as (stamp_ns, frame_id)."""
    store = typestore()
    cls = store.types[msgtype]
    if isinstance(fields.get("header"), tuple):
        fields["header"] = make_header(*fields["header"])
    return bytes(store.serialize_cdr(cls(**fields), msgtype))


def decode(msgtype: str, raw: bytes | memoryview) -> Any:
    return typestore().deserialize_cdr(raw, msgtype)


def make_header(stamp_ns: int, frame_id: str) -> Any:
    check_stamp("header.stamp", stamp_ns)
    store = typestore()
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


# -- tactile frames: vectorised path ------------------------------------------------------------


@functools.cache
def frame_dtype(frame_id_len: int, taxels: int, temperatures: int, electrostatics: int) -> np.dtype:
    """numpy dtype of one CDR-encoded TactileFrame with these sizes (4-byte encapsulation first).

    CDR aligns each primitive to its size, counted from the end of the encapsulation header.
    """
    fields: list[tuple[str, str, int]] = []
    pos = 0

    def put(name: str, fmt: str, size: int, align: int) -> None:
        nonlocal pos
        pos = -(-pos // align) * align
        fields.append((name, fmt, pos + 4))
        pos += size

    put("sec", "<i4", 4, 4)
    put("nanosec", "<u4", 4, 4)
    put("frame_id_len", "<u4", 4, 4)
    put("frame_id", f"S{frame_id_len}", frame_id_len, 1)  # includes the NUL
    put("sequence", "<u8", 8, 8)
    put("rows", "<u2", 2, 2)
    put("cols", "<u2", 2, 2)
    put("pressure_len", "<u4", 4, 4)
    put("pressure", f"({taxels},)<f4", 4 * taxels, 4)
    put("temperature_len", "<u4", 4, 4)
    put("temperature", f"({temperatures},)<f4", 4 * temperatures, 4)
    put("electrostatic_len", "<u4", 4, 4)
    put("electrostatic", f"({electrostatics},)<f4", 4 * electrostatics, 4)
    fields.insert(0, ("encapsulation", "V4", 0))
    names, formats, offsets = zip(*fields)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": pos + 4})


def encode_frames(block: FrameBlock, *, frame_id: str) -> tuple[np.ndarray, int]:
    """Encode a block of frames; returns (buffer of n*itemsize bytes as uint8, itemsize)."""
    n, rows, cols = block.pressure_kpa.shape
    _check_grid(rows, cols)
    if n:
        for t in (int(np.min(block.log_time_ns)), int(np.max(block.log_time_ns))):
            check_stamp("a frame's time", t)
    fid = frame_id.encode() + b"\x00"
    dt = frame_dtype(len(fid), rows * cols, block.temperature_c.shape[1], block.electrostatic.shape[1])
    out = np.zeros(n, dt)
    out["encapsulation"] = np.frombuffer(CDR_LE_HEADER, "V4")[0]
    sec, nanosec = np.divmod(np.asarray(block.log_time_ns, np.int64), 1_000_000_000)
    out["sec"], out["nanosec"] = sec, nanosec
    out["frame_id_len"], out["frame_id"] = len(fid), fid
    out["sequence"] = block.sequence
    out["rows"], out["cols"] = rows, cols
    out["pressure_len"], out["pressure"] = rows * cols, block.pressure_kpa.reshape(n, -1)
    out["temperature_len"], out["temperature"] = block.temperature_c.shape[1], block.temperature_c
    out["electrostatic_len"], out["electrostatic"] = block.electrostatic.shape[1], block.electrostatic
    return out.view(np.uint8).reshape(-1), dt.itemsize


def decode_frames(raws: list[bytes]) -> FrameBlock:
    """Decode TactileFrame messages into one block (vectorised when their layout agrees)."""
    if not raws:
        raise ValueError("no messages")
    dt = _sniff_frame_dtype(raws[0])
    if dt is not None and all(len(r) == dt.itemsize for r in raws):
        arr = np.frombuffer(b"".join(raws), dt)
        if _uniform(arr, dt):
            return _block_from_struct(arr)
    return FrameBlock.concat([_decode_frame_slow(r) for r in raws])


def decode_frames_at(buf: bytes | bytearray, data_offsets: np.ndarray, length: int) -> FrameBlock:
    """Decode `length`-byte TactileFrame messages that sit at `data_offsets` in `buf` (a chunk's
    uncompressed records): a strided view when they are evenly spaced, else one gather; no
    per-message Python object either way."""
    offsets = np.asarray(data_offsets, np.int64)
    dt = _sniff_frame_dtype(bytes(buf[offsets[0] : offsets[0] + length]))
    if dt is not None:
        steps = np.diff(offsets)
        if len(offsets) == 1 or (steps[0] >= length and (steps == steps[0]).all()):
            step = int(steps[0]) if len(steps) else length
            arr = np.ndarray((len(offsets),), dt, buffer=buf, offset=int(offsets[0]), strides=(step,))
        else:
            u8 = np.frombuffer(buf, np.uint8)
            arr = u8[offsets[:, None] + np.arange(length)].view(dt).reshape(-1)
        if _uniform(arr, dt):
            return _block_from_struct(arr)
    return decode_frames([bytes(buf[o : o + length]) for o in offsets])


_SNIFFED: dict[tuple[int, bytes], np.dtype | None] = {}  # (length, frame_id length) -> dtype; `_uniform` re-checks the sizes


def _sniff_frame_dtype(raw: bytes) -> np.dtype | None:
    if raw[:4] != CDR_LE_HEADER or len(raw) < 16:
        return None
    key = (len(raw), bytes(raw[12:16]))
    if key in _SNIFFED:
        return _SNIFFED[key]
    dt = _sniff_slow(raw)
    if len(_SNIFFED) < 64:
        _SNIFFED[key] = dt
    return dt


def _sniff_slow(raw: bytes) -> np.dtype | None:
    fid_len = int.from_bytes(raw[12:16], "little")
    try:  # by hand, not the typestore: its 0.15 s build would be most of a short classify
        r = CdrReader(raw)
        r.header(), r.one("Q"), r.one("H"), r.one("H")
        sizes = [len(r.f32s()) for _ in range(3)]  # pressure, temperature, electrostatic
    except (ValueError, UnicodeDecodeError) as exc:
        raise SchemaMismatchError(f"cannot decode a TactileFrame: {exc}") from None
    dt = frame_dtype(fid_len, *sizes)
    return dt if dt.itemsize == len(raw) else None


def _uniform(arr: np.ndarray, dt: np.dtype) -> bool:
    first = arr[:1]
    sizes = {"pressure_len": "pressure", "temperature_len": "temperature", "electrostatic_len": "electrostatic"}
    if len(arr) and any(int(first[n][0]) != dt[f].shape[0] for n, f in sizes.items()):
        return False  # a cached dtype that does not fit these frames
    return all(
        (arr[name] == first[name]).all()
        for name in ("frame_id_len", "pressure_len", "temperature_len", "electrostatic_len", "rows", "cols")
    ) and bool((arr["rows"].astype(np.int64) * arr["cols"] == arr["pressure_len"]).all())


def _block_from_struct(arr: np.ndarray) -> FrameBlock:
    n = len(arr)
    rows, cols = (int(arr["rows"][0]), int(arr["cols"][0])) if n else (0, 0)
    t = arr["sec"].astype(np.int64) * 1_000_000_000 + arr["nanosec"].astype(np.int64)
    return FrameBlock(
        t,
        arr["sequence"].astype(np.uint64),
        np.ascontiguousarray(arr["pressure"]).reshape(n, rows, cols),
        np.ascontiguousarray(arr["temperature"]),
        np.ascontiguousarray(arr["electrostatic"]),
    )


def _decode_frame_slow(raw: bytes) -> FrameBlock:
    msg = decode(wk.MSG_TACTILE_FRAME, raw)
    if msg.rows * msg.cols != len(msg.pressure):
        raise SchemaMismatchError(f"frame {msg.sequence}: {len(msg.pressure)} pressure values for {msg.rows}x{msg.cols}")
    return FrameBlock(
        np.array([stamp_ns(msg.header)], np.int64),
        np.array([msg.sequence], np.uint64),
        np.asarray(msg.pressure, np.float32).reshape(1, msg.rows, msg.cols),
        np.asarray(msg.temperature, np.float32).reshape(1, -1),
        np.asarray(msg.electrostatic, np.float32).reshape(1, -1),
    )


# -- layout and labels ---------------------------------------------------------------------------


def _check_grid(rows: int, cols: int) -> None:
    check_fits("rows", rows, "H")
    check_fits("cols", cols, "H")
    check_fits("taxels (rows x cols)", rows * cols, "I")


def encode_layout(layout: SkinLayout, *, stamp_ns: int, frame_id: str) -> bytes:
    _check_grid(layout.rows, layout.cols)
    return encode(
        wk.MSG_SKIN_LAYOUT,
        header=(stamp_ns, frame_id),
        sensor_model=layout.sensor_model,
        rows=layout.rows,
        cols=layout.cols,
        taxel_pitch_mm=layout.taxel_pitch_mm,
        taxel_x_mm=np.asarray(layout.taxel_x_mm, np.float32),
        taxel_y_mm=np.asarray(layout.taxel_y_mm, np.float32),
        pressure_unit=layout.pressure_unit,
        pressure_full_scale=layout.pressure_full_scale,
        temperature_names=list(layout.temperature_names),
        temperature_unit=layout.temperature_unit,
        electrostatic_names=list(layout.electrostatic_names),
        electrostatic_unit=layout.electrostatic_unit,
        sample_rate_hz=layout.sample_rate_hz,
    )


def decode_layout(raw: bytes) -> SkinLayout:
    m = _fast_layout(raw) if bytes(raw[:4]) == CDR_LE_HEADER else decode(wk.MSG_SKIN_LAYOUT, raw)
    return SkinLayout(
        rows=int(m.rows),
        cols=int(m.cols),
        sample_rate_hz=float(m.sample_rate_hz),
        sensor_model=m.sensor_model,
        taxel_pitch_mm=float(m.taxel_pitch_mm),
        temperature_names=tuple(m.temperature_names),
        electrostatic_names=tuple(m.electrostatic_names),
        pressure_unit=m.pressure_unit,
        pressure_full_scale=float(m.pressure_full_scale),
        temperature_unit=m.temperature_unit,
        electrostatic_unit=m.electrostatic_unit,
        taxel_x_mm=tuple(float(v) for v in m.taxel_x_mm),
        taxel_y_mm=tuple(float(v) for v in m.taxel_y_mm),
    )


def _fast_layout(raw: bytes) -> SimpleNamespace:
    """SkinLayout fields by hand (the typestore's values; tested equal)."""
    r = CdrReader(raw)
    r.header()
    m = SimpleNamespace(sensor_model=r.string(), rows=r.one("H"), cols=r.one("H"), taxel_pitch_mm=r.one("f"))
    m.taxel_x_mm, m.taxel_y_mm, m.pressure_unit = r.f32s(), r.f32s(), r.string()
    m.pressure_full_scale, m.temperature_names, m.temperature_unit = r.one("f"), r.strings(), r.string()
    m.electrostatic_names, m.electrostatic_unit, m.sample_rate_hz = r.strings(), r.string(), r.one("d")
    return m


# The recorded pressure scale (`SkinLayout.pressure_peak`) is a metadata record beside the layout
# message, not a field of it: a streamed import learns it only after the last frame, when the
# layout was written long ago (a metadata record may come anywhere), and the message type stays
# the one every reader of format 2 knows. Files without the record read as "no peak recorded".
PRESSURE_SCALE_RULE = "recording_peak"  # session.model.recording_peak: the peak held for 50 ms


def encode_pressure_scale(peak: float) -> dict[str, str]:
    """The `pressure_scale` metadata record of an uncalibrated recording's peak (pressure_unit)."""
    if not (np.isfinite(peak) and peak > 0):
        raise InvalidDataError(f"a recorded pressure peak must be a positive number; got {peak}")
    return {"peak": repr(float(peak)), "rule": PRESSURE_SCALE_RULE}


def with_pressure_scale(layout: SkinLayout, record: dict[str, str] | None, *, where: str) -> SkinLayout:
    """The layout with the peak of its file's `pressure_scale` record (unchanged without one)."""
    if record is None:
        return layout
    try:
        peak = float(record.get("peak", ""))
    except ValueError:
        peak = float("nan")
    if not (np.isfinite(peak) and peak > 0):
        raise InvalidDataError(f"{where}: metadata {wk.METADATA_PRESSURE_SCALE}: peak {record.get('peak')!r} "
                               "is not a positive number")
    return replace(layout, pressure_peak=peak)


def _fast_label(raw: bytes) -> SimpleNamespace:
    r = CdrReader(raw)
    r.header()
    m = SimpleNamespace(class_name=r.string(), class_id=r.one("B"), start_time_ns=r.one("Q"), end_time_ns=r.one("Q"))
    m.source, m.gesture = r.one("B"), r.string()
    return m


UNKNOWN_CLASS_ID = 255  # TouchLabel.class_id on the wire for a class without an id (-1 in memory)


def encode_label(label: TouchLabel, *, frame_id: str) -> bytes:
    check_stamp("label start", label.start_time_ns)
    check_stamp("label end", label.end_time_ns)
    check_fits("label source", label.source, "B")
    return encode(
        wk.MSG_TOUCH_LABEL,
        header=(label.start_time_ns, frame_id),
        class_name=label.class_name,
        # your own class names have no built-in id: a writer that gives none writes "unknown"
        class_id=label.class_id if 0 <= label.class_id < UNKNOWN_CLASS_ID else UNKNOWN_CLASS_ID,
        start_time_ns=label.start_time_ns,
        end_time_ns=label.end_time_ns,
        source=label.source,
        gesture=label.gesture,
    )


def decode_label(raw: bytes) -> TouchLabel:
    m = _fast_label(raw) if bytes(raw[:4]) == CDR_LE_HEADER else decode(wk.MSG_TOUCH_LABEL, raw)
    return TouchLabel(
        class_name=m.class_name,
        class_id=-1 if int(m.class_id) == UNKNOWN_CLASS_ID else int(m.class_id),
        start_time_ns=int(m.start_time_ns),
        end_time_ns=int(m.end_time_ns),
        source=int(m.source),
        gesture=m.gesture,
    )


def encode_spike_raster(*, stamp_ns: int, frame_id: str, layer: str, window_start_ns: int, window_end_ns: int,
                        step_ns: int, step_count: int, neuron_count: int, spike_count: int, spikes_packed: bytes) -> bytes:
    """One SpikeRaster: the same bytes as `encode` (tested), ~10x faster."""
    w = CdrWriter(stamp_ns, frame_id).string(layer)
    w.pack("QQQIII", window_start_ns, window_end_ns, step_ns, step_count, neuron_count, spike_count, align=8)
    return w.octets(spikes_packed).bytes()


def encode_class_estimate(*, stamp_ns: int, frame_id: str, window_start_ns: int, window_end_ns: int, class_name: str,
                          class_id: int, confidence: float, class_names: list[str], probabilities: np.ndarray,
                          model_id: str) -> bytes:
    """One ClassEstimate: the same bytes as `encode` (tested), and as format 1's EmotionEstimate."""
    w = CdrWriter(stamp_ns, frame_id).pack("QQ", window_start_ns, window_end_ns, align=8).string(class_name)
    w.pack("B", class_id, align=1).pack("f", confidence, align=4)
    return w.strings(class_names).f32s(probabilities).string(model_id).bytes()


def encode_behaviour_command(*, stamp_ns: int, frame_id: str, class_name: str, confidence: float, grip_force_n: float,
                             response_delay_s: float, interaction_intensity: float, response: str) -> bytes:
    """One BehaviourCommand: the same bytes as `encode` (tested)."""
    w = CdrWriter(stamp_ns, frame_id).string(class_name)
    w.pack("ffff", confidence, grip_force_n, response_delay_s, interaction_intensity, align=4)
    return w.string(response).bytes()


# -- spike rasters (SpikeRaster.spikes_packed) ------------------------------------------------


def pack_spikes(spikes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, steps, neurons) bool -> ((B, nbytes) uint8 packed rows, (B,) spike counts).

    Bit index = step * neurons + neuron, little-endian within each byte (numpy.packbits
    bitorder="little"), as SpikeRaster.msg documents.
    """
    b = spikes.shape[0]
    flat = np.ascontiguousarray(spikes, dtype=bool).reshape(b, -1)
    return np.packbits(flat, axis=1, bitorder="little"), flat.sum(axis=1, dtype=np.int64)


def unpack_spikes(packed: np.ndarray | bytes, *, step_count: int, neuron_count: int) -> np.ndarray:
    """One SpikeRaster's spikes_packed -> (steps, neurons) bool."""
    bits = np.unpackbits(np.frombuffer(bytes(packed), np.uint8), bitorder="little", count=step_count * neuron_count)
    return bits.astype(bool).reshape(step_count, neuron_count)


def unpack_raster(msg: Any, path: Any, log_time_ns: int) -> np.ndarray:
    """A decoded SpikeRaster message -> (steps, neurons) bool; its byte count checked against its sizes."""
    steps, neurons = int(msg.step_count), int(msg.neuron_count)
    packed = np.asarray(msg.spikes_packed, dtype=np.uint8)
    need = (steps * neurons + 7) // 8
    if len(packed) != need:
        raise InvalidDataError(
            f"{path}: {msg.layer} raster at {log_time_ns} ns has {len(packed)} bytes, "
            f"{steps} steps x {neurons} neurons need {need}"
        )
    return unpack_spikes(packed, step_count=steps, neuron_count=neurons)
