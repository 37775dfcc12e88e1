"""Tactile test bags written with rosbags' own writers (not this project's writer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

T0_NS = 1_700_000_000_000_000_000


def pressure_values(n: int, rows: int, cols: int, *, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.round(rng.random((n, rows * cols), dtype=np.float32) * 100, 2).astype(np.float32)


def write_multiarray_bag(path: Path, *, n: int = 300, rows: int = 16, cols: int = 16, rate_hz: float = 100.0,
                         storage: str = "mcap", dims: bool = True, values: np.ndarray | None = None,
                         temperature_topic: bool = False, times_ns: np.ndarray | None = None) -> np.ndarray:
    """A ROS 2 bag folder with /skin/pressure (std_msgs/Float32MultiArray); returns the values.
    `times_ns`: each message's log time (default: from T0_NS at `rate_hz`)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    F = ts.types["std_msgs/msg/Float32MultiArray"]
    L = ts.types["std_msgs/msg/MultiArrayLayout"]
    D = ts.types["std_msgs/msg/MultiArrayDimension"]
    values = pressure_values(n, rows, cols) if values is None else values
    dim = [D(label="rows", size=rows, stride=rows * cols), D(label="cols", size=cols, stride=cols)] if dims else []
    layout = L(dim=dim, data_offset=0)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    period_ns = int(round(1e9 / rate_hz))
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection("/skin/pressure", F.__msgtype__, typestore=ts)
        if temperature_topic:
            Temp = ts.types["sensor_msgs/msg/Temperature"]
            tconn = w.add_connection("/skin/temperature", Temp.__msgtype__, typestore=ts)
        for i in range(len(values)):
            t = T0_NS + i * period_ns if times_ns is None else int(times_ns[i])
            w.write(conn, t, ts.serialize_cdr(F(layout=layout, data=values[i]), F.__msgtype__))
            if temperature_topic and i % 10 == 0:
                msg = Temp(header=_header(ts, t), temperature=30.0 + i / 100, variance=0.0)
                w.write(tconn, t, ts.serialize_cdr(msg, Temp.__msgtype__))
    return values


def write_image_bag(path: Path, *, encoding: str = "mono16", n: int = 50, rows: int = 8, cols: int = 12,
                    pad_bytes: int = 0, zero_stamps: bool = False, proximity: bool = False) -> np.ndarray:
    """A ROS 2 .db3 bag with /skin/image (sensor_msgs/Image); returns the pixels (n, rows, cols)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image = ts.types["sensor_msgs/msg/Image"]
    dtype = {"mono8": np.uint8, "mono16": np.uint16, "32FC1": np.float32}[encoding]
    rng = np.random.default_rng(1)
    pixels = (rng.random((n, rows, cols)) * (200 if encoding == "mono8" else 4000)).astype(dtype)
    step = cols * np.dtype(dtype).itemsize + pad_bytes
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection("/skin/image", Image.__msgtype__, typestore=ts)
        if proximity:  # 4 electrodes at a quarter of the image rate, as Float64MultiArray (field 'data')
            P = ts.types["std_msgs/msg/Float64MultiArray"]
            L = ts.types["std_msgs/msg/MultiArrayLayout"]
            pconn = w.add_connection("/skin/proximity", P.__msgtype__, typestore=ts)
        for i in range(n):
            if proximity and i % 4 == 0:
                reading = np.full(4, i / n, np.float64)
                w.write(pconn, T0_NS + i * 20_000_000, ts.serialize_cdr(P(layout=L(dim=[], data_offset=0), data=reading), P.__msgtype__))
            t = T0_NS + i * 20_000_000
            rowbytes = np.zeros((rows, step), np.uint8)
            rowbytes[:, : cols * np.dtype(dtype).itemsize] = pixels[i].view(np.uint8).reshape(rows, -1)
            msg = Image(header=_header(ts, 0 if zero_stamps else t + 5_000), height=rows, width=cols, encoding=encoding,
                        is_bigendian=0, step=step, data=rowbytes.reshape(-1))
            w.write(conn, t, ts.serialize_cdr(msg, Image.__msgtype__))
    return pixels


def write_ros1_bag(path: Path, *, n: int = 120, rows: int = 4, cols: int = 6) -> np.ndarray:
    """A ROS 1 .bag with /skin/pressure (std_msgs/Float64MultiArray, no layout dims)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    F = ts.types["std_msgs/msg/Float64MultiArray"]
    L = ts.types["std_msgs/msg/MultiArrayLayout"]
    values = pressure_values(n, rows, cols, seed=2).astype(np.float64)
    with Writer(path) as w:
        conn = w.add_connection("/skin/pressure", F.__msgtype__, typestore=ts)
        for i in range(n):
            msg = F(layout=L(dim=[], data_offset=0), data=values[i])
            w.write(conn, T0_NS + i * 10_000_000, ts.serialize_ros1(msg, F.__msgtype__))
    return values


def _header(ts, t_ns: int):
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Header(stamp=Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000), frame_id="skin")


TAXEL_PKG = "arduino_magnetic_sensor"
TAXEL_ARRAY = f"{TAXEL_PKG}/msg/xSensorArray"
TAXEL_DATA = f"{TAXEL_PKG}/msg/xSensorData"
TAXEL_DEFS = {
    TAXEL_DATA: "geometry_msgs/Point point\nfloat32 force\nuint8 id\n",
    TAXEL_ARRAY: "std_msgs/Header header\nxSensorData[] points\n",
}


def taxel_typestore(*, ros1: bool):
    """A standard type store with the tactile driver's own types (an array of per-taxel structs)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    for name, text in TAXEL_DEFS.items():
        ts.register(get_types_from_msg(text, name))
    return ts


def write_taxel_struct_bag(path: Path, *, ros1: bool = False, storage: str = "mcap", n: int = 200, taxels: int = 64,
                           rate_hz: float = 100.0, forces: np.ndarray | None = None, topic: str = "/xServTopic",
                           chunk_threshold: int | None = None, frame_ids: list[str] | None = None,
                           compression: str | None = None) -> np.ndarray:
    """A bag of `xSensorArray` messages: `points[k]` holds taxel k's force and a Point (x=k, y=-k, z=force/100).

    ROS 1 (`.bag`) or ROS 2 (a bag folder, mcap or sqlite3). Returns the forces (n, taxels)."""
    ts = taxel_typestore(ros1=ros1)
    Arr, Data = ts.types[TAXEL_ARRAY], ts.types[TAXEL_DATA]
    Point = ts.types["geometry_msgs/msg/Point"]
    forces = pressure_values(n, 1, taxels, seed=3) if forces is None else forces
    period_ns = int(round(1e9 / rate_hz))
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def message(i: int):
        t = T0_NS + i * period_ns
        Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
        stamp = Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        frame_id = frame_ids[i % len(frame_ids)] if frame_ids else "skin"
        header = Header(seq=i, stamp=stamp, frame_id=frame_id) if ros1 else Header(stamp=stamp, frame_id=frame_id)
        points = [Data(point=Point(x=float(k), y=-float(k), z=float(forces[i, k]) / 100), force=float(forces[i, k]),
                       id=k % 256) for k in range(taxels)]
        return t, serialize(Arr(header=header, points=points), TAXEL_ARRAY)

    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
        if chunk_threshold:
            writer.chunk_threshold = chunk_threshold
        if compression:
            writer.set_compression(Writer1.CompressionFormat[compression.upper()])
        with writer as w:
            conn = w.add_connection(topic, TAXEL_ARRAY, typestore=ts)
            for i in range(len(forces)):
                t, raw = message(i)
                w.write(conn, t, raw)
        return forces
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, TAXEL_ARRAY, typestore=ts)
        for i in range(len(forces)):
            t, raw = message(i)
            w.write(conn, t, raw)
    return forces


def write_taxel_struct_bag_fast(path: Path, forces: np.ndarray, *, rate_hz: float = 100.0, storage: str = "mcap",
                                topic: str = "/xServTopic") -> None:
    """The ROS 2 bag of `write_taxel_struct_bag` for long benchmarks: one message serialized by rosbags
    with marker forces, the others made from it by writing each force and stamp where the markers sit
    (found by searching the bytes), all written with rosbags' own writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = taxel_typestore(ros1=False)
    Arr, Data, Point = ts.types[TAXEL_ARRAY], ts.types[TAXEL_DATA], ts.types["geometry_msgs/msg/Point"]
    n, taxels = forces.shape
    markers = (1_000_003.0 + np.arange(taxels) * 7).astype(np.float32)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    template = bytes(ts.serialize_cdr(Arr(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id="skin"),
        points=[Data(point=Point(x=float(k), y=-float(k), z=0.0), force=float(m), id=k % 256) for k, m in enumerate(markers)],
    ), TAXEL_ARRAY))
    offsets = np.array([template.index(m.tobytes()) for m in markers])
    period_ns = int(round(1e9 / rate_hz))
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, TAXEL_ARRAY, typestore=ts)
        for start in range(0, n, 10_000):
            k = min(10_000, n - start)
            table = np.tile(np.frombuffer(template, np.uint8), (k, 1))
            f32 = np.ascontiguousarray(forces[start : start + k], np.float32).view(np.uint8).reshape(k, taxels, 4)
            table[:, (offsets[:, None] + np.arange(4)).reshape(-1)] = f32.reshape(k, -1)
            t = T0_NS + (start + np.arange(k, dtype=np.int64)) * period_ns
            table[:, 4:8] = (t // 1_000_000_000).astype("<i4").view(np.uint8).reshape(k, 4)
            table[:, 8:12] = (t % 1_000_000_000).astype("<u4").view(np.uint8).reshape(k, 4)
            for i in range(k):
                w.write(conn, int(t[i]), table[i].tobytes())
