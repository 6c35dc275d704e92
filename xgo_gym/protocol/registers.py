"""The XGO Rider's register map, as data.

Every register of the vendor's "Double wheel foot memory table 2024-11", plus 0x36 (body roll,
used by the vendor library but missing from that table). The client encodes with this table and
the virtual board decodes with it, so the two cannot drift apart.

Each register is its own size: a read of an address returns that register's bytes. Values are SI
on the Python side (m, m/s, rad, rad/s); the codecs convert to the robot's degrees and millimetres.

What differs from robot to robot is taken from the shipped default robot profile (the stock
firmware R-1.1.6's, :mod:`xgo_gym.profiles`): the signs of the speed and yaw-rate bytes, what 0x65
holds and in which units, and the scale of the int16 attitude registers; ``docs/robot.md``
tabulates the stock registers, with their sources.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum

from xgo_gym.errors import RegisterError
from xgo_gym.profiles import read_shipped_profile
from xgo_gym.protocol.codecs import (
    AlphanumericName,
    Choice,
    Codec,
    FixedAscii,
    Float32LE,
    ImuCodec,
    Int16BE,
    LinearU8,
    OnOff,
    Rgb,
    UInt8,
)

DEG = math.pi / 180.0

MAX_SPEED = 1.5
"""m/s at byte 0xFF (the vendor library's limit; the physical top speed is ~1.0-1.3 m/s)."""
MAX_YAW_RATE = 360.0 * DEG
"""rad/s at byte 0xFF (360 deg/s, the vendor library's limit)."""
HEIGHT_RANGE = (0.060, 0.120)
"""m at bytes 0x00 and 0xFF: the vendor library's nominal 60..120 mm (the real span is ~40 mm)."""
MAX_ROLL = 17.0 * DEG
"""rad at byte 0xFF (17 deg)."""

#: The per-robot assumptions of the shipped default profile (``xgo_gym/profiles/rider_default.json``):
#: +1 speed sign, a byte above 0x80 on 0x30 drives forward (vendor document and library; two
#: third-party micro:bit extensions negate it); +1 yaw-rate sign, a byte above 0x80 on 0x32 turns
#: left, counter-clockwise seen from above, as the vendor library and demos do (the vendor table's
#: wording is ambiguous); the IMU floats of 0x65 in m/s^2 and deg/s, accelerometer first; the int16
#: attitude registers 0x66-0x68 in 0.01 deg. A robot that differs gets a profile of its own
#: (:mod:`xgo_gym.protocol.profile`), and the registers below are rebuilt from it.
_DEFAULT = read_shipped_profile()
SPEED_SIGN: int = _DEFAULT["speed_sign"]
YAW_RATE_SIGN: int = _DEFAULT["yaw_rate_sign"]
IMU_ORDER: str = _DEFAULT["imu_order"]
IMU_ACCEL_SCALE: float = _DEFAULT["imu_accel_scale"]
IMU_GYRO_SCALE: float = _DEFAULT["imu_gyro_scale"]
ATTITUDE_INT16_SCALE: float = _DEFAULT["attitude_int16_scale"]
#: What the six floats of 0x65 hold, and in which order: accelerometer then gyroscope, the
#: reverse, or (the stock firmware R-1.1.6) accelerometer then attitude (roll, pitch, yaw in
#: degrees), with no gyroscope at all.
IMU_ORDERS = ("accel_gyro", "gyro_accel", "accel_attitude")

#: Action ids of register 0x3E and what they do.
ACTIONS = {
    1: "swinging",
    2: "ups and downs",
    3: "forward and backward",
    4: "four-sided serpentine",
    5: "lift and rotate",
    6: "circular shake",
    255: "default posture (also stands a fallen robot up)",
}
DEFAULT_POSTURE = 255
#: Payload byte with which the board acknowledges entering firmware-update mode (0x05 = 1).
FIRMWARE_UPDATE_ACK = 0x55


class Access(Enum):
    """What a host may do with a register."""

    READ = "read"
    WRITE = "write"


class RiderMode(IntEnum):
    """The values of register 0x02 (the firmware's mode), as the stock firmware R-1.1.6 sets them.
    A mode with bit 7 set only yields to a forced change (a stop, a re-arm)."""

    FALLEN = 0
    """Tilted over or fallen (stock: pitch beyond +28/-34 deg with |roll| > 60 deg, or a runaway)."""
    BALANCING = 1
    LOW_BATTERY = 250
    ACTUATOR_FAULT = 251
    CONTROL_FAULT = 252
    WAITING_UPRIGHT = 253
    """Waiting for an upright start: after power-on, until the IMU is calibrated."""
    MANUAL_STOP = 254
    CALIBRATION = 255
    """Leg calibration (0x04 = 1): torque released."""

    @classmethod
    def describe(cls, value: float) -> str:
        """``value`` as a message names it: ``"mode 253 (waiting upright)"``, or unknown."""
        try:
            return f"mode {int(value)} ({cls(int(value)).name.lower().replace('_', ' ')})"
        except ValueError:
            return f"mode {value!r}, which no firmware documents"


#: The former name of :class:`RiderMode` (FALLEN and BALANCING were all that was known).
RiderStatus = RiderMode


class PerformanceMode(IntEnum):
    """Values of register 0x03."""

    NORMAL = 0
    CYCLE_1 = 1
    CYCLE_2 = 2


@dataclass(frozen=True)
class Register:
    """One register of the driver board.

    Attributes:
        address: first byte address.
        name: identifier used by the client and the virtual board.
        access: whether the host reads or writes it.
        codec: converts between the SI value and the register's bytes.
        description: what the vendor document says it does.
        initial: the board's power-on bytes, where the vendor document gives them.
        explicit_only: writing it can harm the robot (calibration, firmware update, Bluetooth
            name); only dedicated client calls may write it, never a generic write.
    """

    address: int
    name: str
    access: Access
    codec: Codec
    description: str
    initial: bytes | None = None
    explicit_only: bool = False

    @property
    def size(self) -> int:
        """The register's size in bytes (the maximum, for the Bluetooth name)."""
        return self.codec.size

    def encode(self, value) -> bytes:
        """The bytes to write for ``value``; raises :class:`RegisterError` if it is read-only."""
        if self.access is not Access.WRITE:
            raise RegisterError(f"register 0x{self.address:02X} ({self.name}) is read-only")
        return self.codec.encode(value)

    def decode(self, data: bytes):
        """The value held in ``data``."""
        return self.codec.decode(data)


def _setpoint(limit: float, sign: int, unit: str, wire_scale: float, wire_unit: str) -> LinearU8:
    return LinearU8(-sign * limit, sign * limit, unit, wire_scale, wire_unit)


HEIGHT_CODEC = LinearU8(*HEIGHT_RANGE, "m", 1000.0, "mm")
ROLL_CODEC = _setpoint(MAX_ROLL, +1, "rad", 1 / DEG, "deg")

_R, _W = Access.READ, Access.WRITE


def robot_dependent_registers(
    speed_sign: int = SPEED_SIGN,
    yaw_rate_sign: int = YAW_RATE_SIGN,
    imu_order: str = IMU_ORDER,
    imu_accel_scale: float = IMU_ACCEL_SCALE,
    imu_gyro_scale: float = IMU_GYRO_SCALE,
    attitude_int16_scale: float = ATTITUDE_INT16_SCALE,
) -> tuple[Register, ...]:
    """The registers whose meaning depends on the robot: set-point signs, IMU units and order,
    int16 attitude scale. The IMU register's value is always accelerometer xyz then gyroscope xyz
    in SI units; ``imu_order`` says in which order the wire carries the two triples."""
    accel, gyro = (imu_accel_scale,) * 3, (imu_gyro_scale,) * 3
    imu_scales = {
        "accel_gyro": accel + gyro,
        "gyro_accel": gyro + accel,
        "accel_attitude": accel + (DEG,) * 3,
    }[imu_order]
    int16 = Int16BE(attitude_int16_scale, "rad")
    return (
        Register(
            0x30,
            "speed",
            _W,
            _setpoint(MAX_SPEED, speed_sign, "m/s", 1.0, "m/s"),
            "forward speed set-point",
            b"\x80",
        ),
        Register(
            0x32,
            "yaw_rate",
            _W,
            _setpoint(MAX_YAW_RATE, yaw_rate_sign, "rad/s", 1 / DEG, "deg/s"),
            "yaw-rate set-point, left positive",
            b"\x80",
        ),
        Register(
            0x65,
            "imu",
            _R,
            ImuCodec(imu_scales, imu_order),
            "accelerometer xyz, then gyroscope xyz or attitude (imu_order), six float32 LE",
        ),
        Register(0x66, "roll_angle_int16", _R, int16, "roll, int16 BE"),
        Register(0x67, "pitch_angle_int16", _R, int16, "pitch, int16 BE"),
        Register(0x68, "yaw_angle_int16", _R, int16, "yaw, int16 BE"),
    )


_DEPENDENT = {r.name: r for r in robot_dependent_registers()}

REGISTERS: tuple[Register, ...] = (
    Register(0x01, "battery", _R, UInt8(0, 100, "%"), "battery level, 0-100 %", b"\xff"),
    Register(0x02, "status", _R, UInt8(), "the firmware's mode (RiderMode): 1 balancing, 0 fallen", b"\x01"),
    Register(
        0x03, "performance_mode", _W, Choice((0, 1, 2)), "0 normal, 1/2 cycle built-in motions", b"\x00"
    ),
    Register(
        0x04, "calibration", _W, OnOff(), "1 enter calibration, 0 exit and store", b"\x00", explicit_only=True
    ),
    Register(
        0x05, "firmware_update", _W, Choice((1,)), "1 enter firmware update mode", b"\x00", explicit_only=True
    ),
    Register(0x06, "set_origin", _W, Choice((1,)), "1: current heading := 0, odometer := 0", b"\x00"),
    Register(0x07, "firmware", _R, FixedAscii(10), "firmware version, e.g. 'R-1.2.3'"),
    Register(0x08, "feedback", _W, OnOff(), "automatic data feedback at 50 Hz", b"\x00"),
    Register(0x0A, "heading_hold", _W, OnOff(), "static steering ring: keep the heading", b"\x01"),
    Register(
        0x0B,
        "odometry",
        _R,
        Float32LE(4, (1.0, 1.0, DEG, 1.0), "odometry units, rad"),
        "odometry x, y, heading (deg on the wire), distance: four float32 LE (stock R-1.1.6)",
    ),
    Register(
        0x13,
        "bluetooth_name",
        _W,
        AlphanumericName(20),
        "Bluetooth name, letters and digits",
        explicit_only=True,
    ),
    _DEPENDENT["speed"],
    _DEPENDENT["yaw_rate"],
    Register(0x35, "height", _W, HEIGHT_CODEC, "body height set-point", b"\x80"),
    Register(0x36, "roll", _W, ROLL_CODEC, "body roll set-point (not in the vendor table)", b"\x80"),
    Register(0x39, "periodic_roll", _W, UInt8(), "0 stop, 1-255 slowest to fastest roll rocking", b"\x00"),
    Register(
        0x3E, "action", _W, Choice(tuple(ACTIONS)), "run built-in action 1-6, 255 default posture", b"\x00"
    ),
    Register(0x61, "roll_balance", _W, OnOff(), "self-stabilizing roll mode", b"\x00"),
    Register(0x62, "roll_angle", _R, Float32LE(scale=DEG, unit="rad"), "roll, float32 LE degrees"),
    Register(0x63, "pitch_angle", _R, Float32LE(scale=DEG, unit="rad"), "pitch, float32 LE degrees"),
    Register(0x64, "yaw_angle", _R, Float32LE(scale=DEG, unit="rad"), "yaw, float32 LE degrees"),
    _DEPENDENT["imu"],
    _DEPENDENT["roll_angle_int16"],
    _DEPENDENT["pitch_angle_int16"],
    _DEPENDENT["yaw_angle_int16"],
    Register(0x69, "led_1", _W, Rgb(), "LED 1 (front left) colour", b"\x00\x00\x00"),
    Register(0x6A, "led_2", _W, Rgb(), "LED 2 (rear left) colour", b"\x00\x00\x00"),
    Register(0x6B, "led_3", _W, Rgb(), "LED 3 (rear right) colour", b"\x00\x00\x00"),
    Register(0x6C, "led_4", _W, Rgb(), "LED 4 (front right) colour", b"\x00\x00\x00"),
    Register(
        0xA0, "max_forward", _W, UInt8(), "forward limit: byte / 255 of the full range (stock)", b"\xff"
    ),
    Register(0xA1, "max_turn", _W, UInt8(), "turn limit: byte / 255 of the full range (stock)", b"\xff"),
    Register(
        0x82, "periodic_height", _W, UInt8(), "0 stop, 1-255 slowest to fastest height bobbing", b"\x00"
    ),
)

BY_ADDRESS: dict[int, Register] = {r.address: r for r in REGISTERS}
BY_NAME: dict[str, Register] = {r.name: r for r in REGISTERS}
#: The default robot's set-point codecs.
SPEED_CODEC = BY_NAME["speed"].codec
YAW_RATE_CODEC = BY_NAME["yaw_rate"].codec
LED_ADDRESSES = (0x69, 0x6A, 0x6B, 0x6C)


def register(key: int | str) -> Register:
    """Look a register up by address or name; raises :class:`RegisterError` if unknown."""
    table = BY_NAME if isinstance(key, str) else BY_ADDRESS
    try:
        return table[key]
    except KeyError:
        shown = key if isinstance(key, str) else f"0x{key:02X}" if isinstance(key, int) else repr(key)
        raise RegisterError(f"unknown register {shown}") from None
