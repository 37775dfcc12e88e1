"""The hand-written CDR paths (session.cdr) against the rosbags typestore they stand in for."""

from __future__ import annotations

import dataclasses

import pytest

from etouch_tools import wellknown as wk
from etouch_tools.session import codec
from etouch_tools.session.cdr import CdrReader, own_msgdef
from etouch_tools.session.model import SkinLayout, TouchLabel


@pytest.mark.parametrize("name", codec._MSG_NAMES)
def test_msgdef_without_typestore_matches_generated(name):
    own = (codec.msg_dir() / f"{name}.msg").read_text()
    generated, _digest = codec.typestore().generate_msgdef(f"etouch_msgs/msg/{name}", ros_version=2)
    _main, sep, deps = generated.partition("=" * 80 + "\n")
    assert own_msgdef(own) == own.rstrip("\n") + "\n" + sep + deps


def test_msgdef_with_other_nested_types_is_left_to_the_typestore():
    assert own_msgdef("std_msgs/Header header\ngeometry_msgs/Point p\n") is None


def _typestore_layout(raw: bytes) -> SkinLayout:
    m = codec.decode(wk.MSG_SKIN_LAYOUT, raw)
    return dataclasses.replace(
        SkinLayout.canonical(), rows=int(m.rows), cols=int(m.cols), sample_rate_hz=float(m.sample_rate_hz),
        sensor_model=m.sensor_model, taxel_pitch_mm=float(m.taxel_pitch_mm), temperature_names=tuple(m.temperature_names),
        electrostatic_names=tuple(m.electrostatic_names), pressure_unit=m.pressure_unit,
        pressure_full_scale=float(m.pressure_full_scale), temperature_unit=m.temperature_unit,
        electrostatic_unit=m.electrostatic_unit, taxel_x_mm=tuple(float(v) for v in m.taxel_x_mm),
        taxel_y_mm=tuple(float(v) for v in m.taxel_y_mm),
    )


def test_layout_decodes_as_the_typestore_does():
    layout = dataclasses.replace(SkinLayout.canonical(), taxel_x_mm=tuple(float(i) for i in range(144)),
                                 taxel_y_mm=tuple(0.5 * i for i in range(144)), pressure_full_scale=123.5)
    raw = codec.encode_layout(layout, stamp_ns=1_500_000_001, frame_id="skin")
    assert codec.decode_layout(raw) == _typestore_layout(raw) == layout


@pytest.mark.parametrize("label", [
    TouchLabel(class_name="stress", class_id=1, start_time_ns=10**12, end_time_ns=2 * 10**12, source=0, gesture="slow stroke"),
    TouchLabel(class_name="mine", class_id=-1, start_time_ns=3, end_time_ns=4, source=2, gesture=""),
])
def test_label_decodes_as_the_typestore_does(label):
    raw = codec.encode_label(label, frame_id="skin")
    m = codec.decode(wk.MSG_TOUCH_LABEL, raw)
    assert codec.decode_label(raw) == label
    assert (m.class_name, m.start_time_ns, m.end_time_ns, m.gesture) == (label.class_name, label.start_time_ns,
                                                                          label.end_time_ns, label.gesture)


def test_cut_message_is_a_value_error():
    raw = codec.encode_label(TouchLabel(class_name="stress", class_id=1, start_time_ns=0, end_time_ns=1, source=0,
                                        gesture="g"), frame_id="skin")
    with pytest.raises(ValueError):
        codec._fast_label(raw[:-3])
    with pytest.raises(ValueError):
        CdrReader(b"\x00\x00\x00\x00" + raw[4:])
