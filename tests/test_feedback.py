"""The declared feedback layout, captured layouts from JSON, and polled feedback."""

import json
import math
import pickle
import struct

import pytest

from xgo_gym.errors import ProtocolError
from xgo_gym.protocol.feedback import (
    DEFAULT_LAYOUT,
    FEEDBACK_FIELDS,
    ODOMETRY_FIELDS,
    Feedback,
    FeedbackLayout,
    LayoutField,
    feedback_from_registers,
)
from xgo_gym.protocol.frames import BARE, FrameType, encode_frame
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.protocol.registers import DEG

#: The rich simulation stream: every field but the stock odometry, framed, checksummed.
RICH_LAYOUT = RICH_PROFILE.stream


def sample_feedback() -> Feedback:
    return Feedback(
        battery=76,
        status=1,
        left_leg=10 * DEG,
        right_leg=-12 * DEG,
        left_wheel_speed=360 * DEG,
        right_wheel_speed=350 * DEG,
        roll=1.5 * DEG,
        pitch=-2.25 * DEG,
        yaw=45 * DEG,
        accel_x=0.5,
        accel_y=-0.25,
        accel_z=9.81,
        gyro_x=0.1,
        gyro_y=-0.2,
        gyro_z=0.3,
        odometer=1.234,
    )


def test_the_default_layout_is_the_stock_bare_45_byte_packet():
    assert [f.name for f in DEFAULT_LAYOUT.fields] == [
        "battery", "left_leg", "right_leg", "roll", "pitch", "yaw", "accel_x", "accel_y", "accel_z", "odom_x", "odom_y"
    ]  # fmt: skip
    assert (DEFAULT_LAYOUT.framing.name, DEFAULT_LAYOUT.frame_size, DEFAULT_LAYOUT.rate_hz) == (
        "bare",
        45,
        47.0,
    )


def test_the_rich_layout_covers_every_feedback_field_but_the_stock_odometry():
    assert [f.name for f in RICH_LAYOUT.fields] == [f for f in FEEDBACK_FIELDS if f not in ODOMETRY_FIELDS]
    assert RICH_LAYOUT.payload_size == 58
    assert RICH_LAYOUT.frame_size == 66


def test_the_rich_layout_round_trips_through_a_frame():
    fb = sample_feedback()
    frame = encode_frame(RICH_LAYOUT.frame_type, RICH_LAYOUT.addr, RICH_LAYOUT.encode(fb))
    (parsed,) = FrameParser().feed(frame)
    assert RICH_LAYOUT.matches(parsed.type, parsed.addr, parsed.payload)
    decoded = RICH_LAYOUT.decode(parsed.payload)
    for name in FEEDBACK_FIELDS:
        assert getattr(decoded, name) == pytest.approx(getattr(fb, name), rel=1e-6, nan_ok=True), name
    assert not decoded.fallen


def test_feedback_frames_use_type_0x12_at_write_only_address_0x08():
    # No read reply can ever carry ADDR 0x08: that register is write-only.
    assert RICH_LAYOUT.frame_type == FrameType.READ_REPLY
    assert RICH_LAYOUT.addr == 0x08
    assert not RICH_LAYOUT.matches(FrameType.READ_REPLY, 0x08, b"\x00" * 10)


def test_angles_travel_in_degrees():
    payload = RICH_LAYOUT.encode(Feedback(battery=0, status=0, pitch=math.pi / 2))
    pitch_offset = 2 + 4 * 5  # battery, status, then legs, wheels, roll
    assert struct.unpack_from("<f", payload, pitch_offset)[0] == pytest.approx(90.0)


def test_captured_layout_loads_from_json(tmp_path):
    captured = {
        "frame_type": 0x12,
        "addr": 0x08,
        "byte_order": "<",
        "fields": [
            {"name": "battery", "type": "B"},
            {"name": "roll", "type": "f", "scale": DEG, "wire_unit": "deg"},
            {"name": "odometer", "type": "h", "scale": 0.001, "wire_unit": "mm"},
        ],
    }
    path = tmp_path / "layout.json"
    path.write_text(json.dumps(captured))
    layout = FeedbackLayout.from_json(path)
    assert layout.payload_size == 1 + 4 + 2
    fb = layout.decode(layout.encode(Feedback(battery=50, roll=0.1, odometer=-1.5)))
    assert fb.battery == 50
    assert fb.roll == pytest.approx(0.1)
    assert fb.odometer == pytest.approx(-1.5)
    assert math.isnan(fb.pitch)  # not in the captured layout
    assert FeedbackLayout.from_dict(layout.to_dict()).to_dict() == layout.to_dict()


def test_a_layout_of_bare_frames_round_trips_and_has_no_type_or_address():
    data = {
        "framing": "bare",
        "byte_order": ">",
        "fields": [{"name": "battery", "type": "B"}, {"name": "roll", "type": "h", "scale": 0.01 * DEG}],
    }
    layout = FeedbackLayout.from_dict(data)
    assert layout.frame_size == 3 + 4 and layout.bare_payload_size == 3 and layout.frame_type == BARE
    assert FeedbackLayout.from_dict(layout.to_dict()) == layout and "frame_type" not in layout.to_dict()
    frame = layout.encode_frame(tuple(getattr(Feedback(battery=80, roll=0.2), n) for n in FEEDBACK_FIELDS))
    assert frame[:2] == b"\x55\x00" and frame[-2:] == b"\x00\xaa" and len(frame) == 7
    assert layout.decode(frame[2:-2]).roll == pytest.approx(0.2, abs=0.01 * DEG)
    assert pickle.loads(pickle.dumps(layout)) == layout and "bare frames of 7 bytes" in repr(layout)
    with pytest.raises(ProtocolError, match="has no 'frame_type' or 'addr'"):
        FeedbackLayout.from_dict({**data, "frame_type": 0x12})
    with pytest.raises(ProtocolError, match="framing must be one of framed, bare"):
        FeedbackLayout.from_dict({**data, "framing": "raw"})


@pytest.mark.parametrize(
    "fields",
    [
        [{"name": "velocity", "type": "f"}],
        [{"name": "roll", "type": "d"}],
        [{"name": "roll", "type": "f"}, {"name": "roll", "type": "f"}],
        [{"name": "roll"}],
        [],
    ],
)
def test_malformed_layouts_are_refused(fields):
    with pytest.raises(ProtocolError):
        FeedbackLayout.from_dict({"fields": fields})


def test_missing_or_broken_layout_file_is_a_clear_error(tmp_path):
    with pytest.raises(ProtocolError, match="not found"):
        FeedbackLayout.from_json(tmp_path / "nope.json")
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(ProtocolError, match="not valid JSON"):
        FeedbackLayout.from_json(broken)


def test_out_of_range_integer_field_is_a_protocol_error():
    layout = FeedbackLayout([LayoutField("battery", "B")])
    with pytest.raises(ProtocolError, match="out of range"):
        layout.encode(Feedback(battery=300))


def test_polled_feedback_uses_documented_registers_only():
    fb = feedback_from_registers(
        {
            "battery": 90,
            "status": 1,
            "roll_angle": 0.01,
            "pitch_angle": -0.02,
            "yaw_angle": 0.5,
            "imu": (0.0, 0.1, 9.8, 0.01, 0.02, 0.03),
        }
    )
    assert fb.battery == 90 and fb.pitch == -0.02 and fb.gyro_z == 0.03
    for name in ("left_leg", "right_leg", "left_wheel_speed", "right_wheel_speed", "odometer"):
        assert math.isnan(getattr(fb, name))
