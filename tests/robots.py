"""Robot profiles that differ from the shipped default (the stock firmware's) in every assumed way, for the virtual Rider
to impersonate: each is a robot the project's tools must handle without knowing it beforehand."""

from __future__ import annotations

import copy
import math

from xgo_gym.profiles import read_shipped_profile

DEG = math.pi / 180.0
G = 9.80665


#: The layout the project declared before the stock firmware was published (an invention: a framed
#: 66-byte stream with status, wheel speeds, gyroscope and odometer, spanning reads), shipped as the
#: rich simulation profile: a robot that differs from the stock one in nearly every way, and the
#: base of the test robots below.
INVENTED = read_shipped_profile("rider_rich")


def _profile(name: str, stream, **changes):
    data = copy.deepcopy(INVENTED)
    data.update(name=name, stream=stream, **changes)
    return data


def _field(name, type_, scale, unit=""):
    return {"name": name, "type": type_, "scale": scale, "wire_unit": unit}


INT16_BIG_ENDIAN = _profile(
    "int16 big-endian stream at 100 frames/s",
    {
        "frame_type": 0x12,
        "addr": 0x08,
        "byte_order": ">",
        "rate_hz": 100.0,
        "fields": [
            _field("battery", "B", 1.0, "%"),
            _field("status", "B", 1.0),
            _field("left_leg", "h", 0.01 * DEG, "0.01 deg"),
            _field("right_leg", "h", 0.01 * DEG, "0.01 deg"),
            _field("left_wheel_speed", "h", 0.01, "0.01 rad/s"),
            _field("right_wheel_speed", "h", 0.01, "0.01 rad/s"),
            _field("roll", "h", 0.01 * DEG, "0.01 deg"),
            _field("pitch", "h", 0.01 * DEG, "0.01 deg"),
            _field("yaw", "h", 0.01 * DEG, "0.01 deg"),
            _field("accel_x", "h", 0.01, "0.01 m/s^2"),
            _field("accel_y", "h", 0.01, "0.01 m/s^2"),
            _field("accel_z", "h", 0.01, "0.01 m/s^2"),
            _field("gyro_x", "h", 0.01 * DEG, "0.01 deg/s"),
            _field("gyro_y", "h", 0.01 * DEG, "0.01 deg/s"),
            _field("gyro_z", "h", 0.01 * DEG, "0.01 deg/s"),
            _field("odometer", "i", 0.001, "mm"),
        ],
    },
)

REORDERED_OTHER_ADDRESS = _profile(
    "TYPE 0x15 ADDR 0x80, fields reordered",
    {
        "frame_type": 0x15,
        "addr": 0x80,
        "byte_order": "<",
        "fields": [
            _field("odometer", "f", 1.0, "m"),
            _field("gyro_z", "f", DEG, "deg/s"),
            _field("gyro_y", "f", DEG, "deg/s"),
            _field("gyro_x", "f", DEG, "deg/s"),
            _field("yaw", "f", DEG, "deg"),
            _field("pitch", "f", DEG, "deg"),
            _field("roll", "f", DEG, "deg"),
            _field("right_wheel_speed", "f", DEG, "deg/s"),
            _field("left_wheel_speed", "f", DEG, "deg/s"),
            _field("accel_z", "f", 1.0, "m/s^2"),
            _field("accel_y", "f", 1.0, "m/s^2"),
            _field("accel_x", "f", 1.0, "m/s^2"),
            _field("right_leg", "f", DEG, "deg"),
            _field("left_leg", "f", DEG, "deg"),
            _field("status", "B", 1.0),
            _field("battery", "B", 1.0, "%"),
        ],
    },
)

IMU_IN_G_AND_RAD = _profile(
    "IMU in g and rad/s, gyro first in 0x65, obeys TYPE 0x00 writes only",
    {
        "frame_type": 0x12,
        "addr": 0x08,
        "byte_order": "<",
        "fields": [
            _field("battery", "B", 1.0, "%"),
            _field("status", "B", 1.0),
            _field("roll", "f", 1.0, "rad"),
            _field("pitch", "f", 1.0, "rad"),
            _field("yaw", "f", 1.0, "rad"),
            _field("gyro_x", "f", 1.0, "rad/s"),
            _field("gyro_y", "f", 1.0, "rad/s"),
            _field("gyro_z", "f", 1.0, "rad/s"),
            _field("accel_x", "f", G, "g"),
            _field("accel_y", "f", G, "g"),
            _field("accel_z", "f", G, "g"),
            _field("left_leg", "f", 1.0, "rad"),
            _field("right_leg", "f", 1.0, "rad"),
            _field("left_wheel_speed", "f", 2 * math.pi / 60, "rpm"),
            _field("right_wheel_speed", "f", 2 * math.pi / 60, "rpm"),
            _field("odometer", "f", 0.01, "cm"),
        ],
    },
    imu_order="gyro_accel",
    imu_accel_scale=G,
    imu_gyro_scale=1.0,
    write_types=[0],
)

REVERSED_SPEED = _profile(
    "reversed speed sign, int16 attitude in 0.1 deg",
    INVENTED["stream"],
    speed_sign=-1,
    attitude_int16_scale=0.1 * DEG,
)

#: Obeys only the vendor library's write TYPE: the client's documented 0x00 goes unheard.
REVERSED_YAW = _profile(
    "reversed yaw-rate sign, obeys TYPE 0x01 writes only",
    INVENTED["stream"],
    yaw_rate_sign=-1,
    write_types=[1],
)

NO_STREAM = _profile("no stream at all", None)

#: Framed as the one public XGO stream parser (the Mini2 dog's) reads its stream: no LEN, TYPE,
#: ADDR or checksum around the payload.
BARE_FRAMES = _profile(
    "bare stream frames (55 00, payload, 00 AA)",
    {key: value for key, value in INVENTED["stream"].items() if key not in ("frame_type", "addr")}
    | {"framing": "bare"},
)

#: Like the one public XGO stream parser (the Mini2 dog's): battery, legs, attitude and
#: acceleration only; no status, gyro, wheels or odometer.
PARTIAL_STREAM = _profile(
    "partial stream: battery, legs, attitude, acceleration",
    {
        "frame_type": 0x12,
        "addr": 0x08,
        "byte_order": "<",
        "fields": [
            _field("battery", "B", 1.0, "%"),
            _field("left_leg", "B", 0.01, "0.01 rad"),
            _field("right_leg", "B", 0.01, "0.01 rad"),
            _field("roll", "f", DEG, "deg"),
            _field("pitch", "f", DEG, "deg"),
            _field("yaw", "f", DEG, "deg"),
            _field("accel_x", "f", 1.0, "m/s^2"),
            _field("accel_y", "f", 1.0, "m/s^2"),
            _field("accel_z", "f", 1.0, "m/s^2"),
        ],
    },
)

#: The stock firmware R-1.1.6, as its manufacturer published it: a bare 45-byte stream (battery,
#: legs, attitude, acceleration, odometry x and y), 0x65 = acceleration then attitude, reads that
#: never span.
STOCK = read_shipped_profile()

ROBOTS = {
    "stock": STOCK,
    "invented": INVENTED,
    "int16_big_endian": INT16_BIG_ENDIAN,
    "reordered_other_address": REORDERED_OTHER_ADDRESS,
    "imu_in_g_and_rad": IMU_IN_G_AND_RAD,
    "reversed_speed": REVERSED_SPEED,
    "reversed_yaw": REVERSED_YAW,
    "no_stream": NO_STREAM,
    "bare_frames": BARE_FRAMES,
    "partial_stream": PARTIAL_STREAM,
}
