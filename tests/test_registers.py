"""The register map and its codecs: completeness, round trips, neutral and rounding."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from xgo_gym.errors import ProtocolError, RegisterError
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.registers import (
    BY_ADDRESS,
    BY_NAME,
    DEG,
    HEIGHT_CODEC,
    REGISTERS,
    ROLL_CODEC,
    SPEED_CODEC,
    YAW_RATE_CODEC,
    Access,
    register,
)

#: Every address of the vendor's "Double wheel foot memory table 2024-11", plus 0x36 (roll).
VENDOR_TABLE = {
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
    0x07,
    0x08,
    0x0A,
    0x13,
    0x30,
    0x32,
    0x35,
    0x39,
    0x3E,
    0x82,
    0x61,
    0x62,
    0x63,
    0x64,
    0x65,
    0x66,
    0x67,
    0x68,
    0x69,
    0x6A,
    0x6B,
    0x6C,
}


#: What the stock firmware R-1.1.6 adds to the vendor's table: odometry (0x0B), forward and turn limits.
STOCK_ADDITIONS = {0x0B, 0xA0, 0xA1}


def test_table_covers_the_vendor_document_roll_and_the_stock_additions():
    assert set(BY_ADDRESS) == VENDOR_TABLE | {0x36} | STOCK_ADDITIONS
    assert len(BY_NAME) == len(REGISTERS) == len(BY_ADDRESS)


def test_sizes_match_the_vendor_document():
    sizes = {0x07: 10, 0x13: 20, 0x62: 4, 0x63: 4, 0x64: 4, 0x65: 24, 0x66: 2, 0x69: 3}
    for address, size in sizes.items():
        assert BY_ADDRESS[address].size == size


def test_only_the_dangerous_registers_are_explicit_only():
    assert {r.address for r in REGISTERS if r.explicit_only} == {0x04, 0x05, 0x13}


@pytest.mark.parametrize(
    ("codec", "limit", "wire"),
    [(SPEED_CODEC, 1.5, 1.5), (YAW_RATE_CODEC, 360 * DEG, 360), (ROLL_CODEC, 17 * DEG, 17)],
)
def test_symmetric_setpoints_have_neutral_0x80_and_full_scale_ends(codec, limit, wire):
    assert codec.to_byte(0.0) == NEUTRAL_BYTE
    assert codec.to_byte(limit) == 0xFF
    assert codec.to_byte(-limit) == 0x01
    assert codec.from_byte(0x00) == codec.from_byte(0x01) == pytest.approx(-limit)
    assert codec.from_byte(NEUTRAL_BYTE) == 0.0
    assert codec.maximum * codec.wire_scale == pytest.approx(wire)


def test_setpoints_round_instead_of_truncating():
    # The vendor library truncates: int(85 * (0 + 1.5)) = 127 = 0x7F for zero.
    step = SPEED_CODEC.step
    assert SPEED_CODEC.to_byte(0.51 * step) == 0x81  # past half a step rounds up
    assert SPEED_CODEC.to_byte(0.49 * step) == 0x80  # less than half a step stays neutral
    assert SPEED_CODEC.to_byte(-0.49 * step) == 0x80
    assert SPEED_CODEC.to_byte(-0.51 * step) == 0x7F
    assert SPEED_CODEC.to_byte(2.9 * step) == 0x83  # truncation would give 0x82


def test_height_spans_the_nominal_60_to_120_mm():
    assert HEIGHT_CODEC.to_byte(0.060) == 1
    assert HEIGHT_CODEC.to_byte(0.120) == 255
    assert HEIGHT_CODEC.to_byte(0.090) == NEUTRAL_BYTE


def test_out_of_range_setpoint_is_an_error_that_names_both_units():
    with pytest.raises(ProtocolError, match=r"deg/s"):
        YAW_RATE_CODEC.to_byte(10.0)
    assert YAW_RATE_CODEC.to_byte(10.0, clip=True) == 0xFF


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "fast", None])
def test_non_finite_or_non_numeric_setpoint_is_an_error(bad):
    with pytest.raises(ProtocolError):
        SPEED_CODEC.to_byte(bad)


@pytest.mark.parametrize("codec", [SPEED_CODEC, YAW_RATE_CODEC, HEIGHT_CODEC, ROLL_CODEC])
@given(fraction=st.floats(0.0, 1.0))
def test_linear_setpoints_round_trip_within_half_a_step(codec, fraction):
    value = codec.minimum + fraction * (codec.maximum - codec.minimum)
    decoded = codec.decode(codec.encode(value))
    assert abs(decoded - value) <= abs(codec.step) / 2 + 1e-12


@pytest.mark.parametrize("codec", [SPEED_CODEC, YAW_RATE_CODEC, HEIGHT_CODEC, ROLL_CODEC])
def test_every_setpoint_byte_round_trips(codec):
    for byte in range(1, 256):  # 0x00 lies beyond the range and decodes as 0x01
        assert codec.to_byte(codec.from_byte(byte)) == byte


# One valid SI value per register: every codec must give it back from its own bytes.
SAMPLES = {
    "battery": 87,
    "status": 1,
    "performance_mode": 2,
    "calibration": True,
    "firmware_update": 1,
    "set_origin": 1,
    "firmware": "R-1.2.3",
    "feedback": True,
    "heading_hold": False,
    "bluetooth_name": "Rider42",
    "speed": 0.0,
    "yaw_rate": 0.0,
    "height": 0.090,
    "roll": 0.0,
    "periodic_roll": 200,
    "action": 255,
    "roll_balance": True,
    "roll_angle": 3.5 * DEG,
    "pitch_angle": -1.25 * DEG,
    "yaw_angle": 179.0 * DEG,
    "imu": (0.125, -0.25, 9.75, 0.5 * DEG, -2.0 * DEG, 90.0 * DEG),
    "odometry": (12.5, -3.25, 45.0 * DEG, 1024.0),
    "max_forward": 128,
    "max_turn": 255,
    "roll_angle_int16": 12.0 * DEG,  # the stock registers hold whole degrees
    "pitch_angle_int16": -5.0 * DEG,
    "yaw_angle_int16": 179.0 * DEG,
    "led_1": (255, 0, 0),
    "led_2": (0, 255, 0),
    "led_3": (0, 0, 255),
    "led_4": (255, 255, 255),
    "periodic_height": 1,
}


def test_every_register_has_a_sample():
    assert set(SAMPLES) == set(BY_NAME)


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_every_register_codec_round_trips(name):
    reg = register(name)
    value = SAMPLES[name]
    data = reg.codec.encode(value)
    assert len(data) == reg.size or name == "bluetooth_name"
    if isinstance(value, str):
        assert reg.decode(data) == value
    else:
        assert reg.decode(data) == pytest.approx(value, rel=1e-6, abs=1e-6)


def test_floats_are_little_endian_degrees():
    assert register("yaw_angle").decode(bytes.fromhex("0000b442")) == pytest.approx(90 * DEG)


def test_int16_attitude_is_big_endian_whole_degrees():
    assert register("roll_angle_int16").codec.encode(-3.0 * DEG) == (-3).to_bytes(2, "big", signed=True)


def test_firmware_string_is_nul_padded():
    assert register("firmware").codec.encode("R-1.2.3") == b"R-1.2.3\x00\x00\x00"
    assert register("firmware").decode(b"R-1.2.3\x00\x00\x00") == "R-1.2.3"


def test_read_only_registers_refuse_encoding():
    with pytest.raises(RegisterError, match="read-only"):
        register("battery").encode(50)


@pytest.mark.parametrize("key", [0x00, 0x31, 0xFF, "warp_drive"])
def test_unknown_registers_are_errors(key):
    with pytest.raises(RegisterError, match="unknown register"):
        register(key)


@pytest.mark.parametrize(
    ("name", "bad"),
    [
        ("action", 7),
        ("action", 0),
        ("performance_mode", 3),
        ("led_1", (256, 0, 0)),
        ("led_1", (1, 2)),
        ("led_1", "red"),
        ("bluetooth_name", "x" * 21),
        ("bluetooth_name", "my rider"),
        ("bluetooth_name", "Rider_1"),
        ("bluetooth_name", ""),
        ("periodic_roll", 256),
        ("feedback", 2),
        ("set_origin", 0),
    ],
)
def test_invalid_values_are_refused(name, bad):
    with pytest.raises(ProtocolError):
        register(name).encode(bad)


def test_decoding_checks_the_length():
    with pytest.raises(ProtocolError, match="expects 4 bytes"):
        register("roll_angle").decode(b"\x00\x00")


def test_access_of_every_register_is_read_or_write():
    readable = {r.name for r in REGISTERS if r.access is Access.READ}
    assert readable == {
        "battery",
        "status",
        "firmware",
        "roll_angle",
        "pitch_angle",
        "yaw_angle",
        "imu",
        "odometry",
        "roll_angle_int16",
        "pitch_angle_int16",
        "yaw_angle_int16",
    }
