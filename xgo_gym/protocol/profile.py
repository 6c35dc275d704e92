"""Robot profiles: every per-robot assumption about the wire, in one JSON file.

What a robot puts on the wire differs from firmware to firmware: the stream's layout, framing and
rate, the signs of the set-point bytes, what 0x65 holds and in which units, whether reads span. A
:class:`RobotProfile` holds all of it::

    {
     "name": "my Rider",
     "stream": {"frame_type": 18, "addr": 8, "byte_order": "<", "rate_hz": 50.0, "fields": [...]},
                                    or null; rate_hz (frames per second) may be left out: 50;
                                    "framing": "bare" for 55 00 | payload | 00 AA frames (then
                                    no frame_type or addr)
     "speed_sign": 1,               +1: a byte above 0x80 on 0x30 drives forward (the IMU's +x)
     "yaw_rate_sign": 1,            +1: a byte above 0x80 on 0x32 turns left (+z, up)
     "imu_order": "accel_gyro",     what 0x65's six floats hold: "accel_gyro", "gyro_accel", or
                                    "accel_attitude" (accelerometer, then roll, pitch, yaw in deg)
     "imu_accel_scale": 1.0,        wire value x scale = m/s^2
     "imu_gyro_scale": 0.01745...,  wire value x scale = rad/s
     "attitude_int16_scale": ...,   int16 count of 0x66-0x68 x scale = rad
     "write_types": [0, 1],         the write TYPEs the robot obeys; the client sends the first
                                    (0x00 documented, 0x01 the vendor's library)
     "read_replies": "fixed",       "fixed": each read answers its own register, unreadable
                                    addresses get no reply; "spanning": reads continue onwards
     "evidence": {...}              optional: what ``xgo-gym probe`` saw, per item (ignored here)
    }

Across format changes a profile keeps loading. The keys of the first published format (``stream``,
the two signs, the IMU scales and the int16 attitude scale) are required; a key added later
(:data:`ADDED_KEYS`: ``imu_order``, ``write_types``, ``read_replies``) is optional, and a file written before it
existed loads with the value stated there and a :class:`~xgo_gym.errors.ProfileFormatWarning`
that names the key. ``name`` and ``evidence`` only describe, and are optional.

``stream`` uses :meth:`FeedbackLayout.to_dict`'s format, or ``null`` for a robot that streams
nothing. The shipped default (``xgo_gym/profiles/rider_default.json``) is the stock firmware
R-1.1.6, as its manufacturer published it; ``rider_rich.json`` is a richer stream for simulation
(:data:`RICH_PROFILE`); ``xgo-gym probe`` writes a profile for a real robot. The client, both environment
backends, the hardware tools and the virtual board take a profile, so the simulator can play any
robot and every path is tested against robots that differ from the default.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from xgo_gym.checks import is_finite_number
from xgo_gym.errors import ProfileError, ProfileFormatWarning, ProtocolError
from xgo_gym.files import read_user_file
from xgo_gym.profiles import DEFAULT_PROFILE_NAME, read_shipped_profile, shipped_profile_path
from xgo_gym.protocol.feedback import (
    DOCUMENTED_FIELDS,
    ODOMETRY_FIELDS,
    Feedback,
    FeedbackLayout,
    fill_from_registers,
)
from xgo_gym.protocol.frames import WRITE_TYPES, FrameType
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.registers import IMU_ORDERS, REGISTERS, Access, Register, robot_dependent_registers

#: Keys a profile file may hold.
PROFILE_KEYS = (
    "name",
    "stream",
    "speed_sign",
    "yaw_rate_sign",
    "imu_order",
    "imu_accel_scale",
    "imu_gyro_scale",
    "attitude_int16_scale",
    "write_types",
    "read_replies",
    "evidence",
)
#: Write TYPEs a robot obeys when its profile does not say: both, the documented one sent.
DEFAULT_WRITE_TYPES = (FrameType.WRITE, FrameType.WRITE_ALT)
#: The keys of the format first published: every profile file holds them.
_REQUIRED = (
    "stream",
    "speed_sign",
    "yaw_rate_sign",
    "imu_accel_scale",
    "imu_gyro_scale",
    "attitude_int16_scale",
)
#: The rule across format changes: a key added after the first format is optional, and a file
#: written before it existed loads with the value below (what the project assumed when the file
#: was written), with a :class:`ProfileFormatWarning` that names the key.
ADDED_KEYS: dict[str, Any] = {
    "imu_order": "accel_gyro",
    "write_types": [int(t) for t in DEFAULT_WRITE_TYPES],
    "read_replies": "spanning",
}
#: How a robot answers reads: ``"fixed"``, each address its own register's bytes whatever count
#: was asked, and no reply at all for an address it cannot read (the stock firmware R-1.1.6);
#: ``"spanning"``, as many bytes as asked, continuing through the registers that follow.
READ_REPLIES = ("fixed", "spanning")


@dataclass(frozen=True)
class RobotProfile:
    """What one robot puts on the wire (see the module docstring for the JSON format).

    Attributes:
        stream: the 0x08 stream's layout, or ``None`` if the robot streams nothing.
        speed_sign: +1 if a speed byte above 0x80 drives forward, -1 if it drives backward.
        yaw_rate_sign: +1 if a yaw-rate byte above 0x80 turns left, -1 if right.
        imu_order: ``"accel_gyro"`` or ``"gyro_accel"``: the order of 0x65's two triples.
        imu_accel_scale: accelerometer wire value times this is m/s^2.
        imu_gyro_scale: gyroscope wire value times this is rad/s.
        attitude_int16_scale: an int16 attitude count times this is rad.
        write_types: the TYPEs of write frame the robot obeys (0x00, 0x01 or both); the client
            sends the first. The virtual board impersonating the robot ignores the others.
        read_replies: ``"fixed"`` or ``"spanning"`` (:data:`READ_REPLIES`): how the robot answers
            a read, and whether it answers one of an address it cannot read.
        name: a description.
        evidence: what the probe measured, per item (kept, not interpreted).
    """

    stream: FeedbackLayout | None
    speed_sign: int = 1
    yaw_rate_sign: int = 1
    imu_order: str = "accel_gyro"
    imu_accel_scale: float = 1.0
    imu_gyro_scale: float = math.pi / 180.0
    attitude_int16_scale: float = 0.01 * math.pi / 180.0
    write_types: tuple[int, ...] = DEFAULT_WRITE_TYPES
    read_replies: str = "spanning"
    name: str = ""
    evidence: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        # The register table of this robot, built once: the client and the board look it up.
        dependent = robot_dependent_registers(
            self.speed_sign,
            self.yaw_rate_sign,
            self.imu_order,
            self.imu_accel_scale,
            self.imu_gyro_scale,
            self.attitude_int16_scale,
        )
        replaced = {r.name: r for r in dependent}
        table = tuple(replaced.get(r.name, r) for r in REGISTERS)
        object.__setattr__(self, "registers", {r.name: r for r in table})
        object.__setattr__(self, "registers_by_address", {r.address: r for r in table})

    registers: dict[str, Register] = field(init=False, repr=False, compare=False)
    """This robot's registers by name (the generic table, with the robot-dependent ones rebuilt)."""
    registers_by_address: dict[int, Register] = field(init=False, repr=False, compare=False)

    @property
    def streamed_fields(self) -> frozenset[str]:
        """The feedback fields the stream carries (none without a stream)."""
        return frozenset(f.name for f in self.stream.fields) if self.stream is not None else frozenset()

    def provided_fields(self, source: str) -> frozenset[str]:
        """The feedback fields a source delivers: ``"polled"`` the documented registers' fields,
        ``"stream"`` the stream's fields completed by polling the documented registers."""
        # 0x0B's odometry is in every robot's table: a caller that needs it reads it (Rider's ``also``).
        if source == "polled":
            return self.documented_fields | frozenset(ODOMETRY_FIELDS)
        if source == "stream":
            return self.streamed_fields | self.documented_fields | frozenset(ODOMETRY_FIELDS)
        raise ProfileError(f'feedback source must be "stream" or "polled", got {source!r}')

    @property
    def documented_fields(self) -> frozenset[str]:
        """The fields this robot's documented read registers hold: no gyroscope where 0x65 holds
        the attitude instead (``imu_order`` ``"accel_attitude"``)."""
        gyro = {"gyro_x", "gyro_y", "gyro_z"} if self.imu_order == "accel_attitude" else set()
        return frozenset(DOCUMENTED_FIELDS) - gyro

    def split_reply(self, addr: int, payload: bytes) -> dict[str, bytes]:
        """A read reply's payload, register by register: a reply to a read that spanned adjacent
        registers holds each one's bytes in turn (a trailing partial register is left out)."""
        parts: dict[str, bytes] = {}
        position = 0
        while position < len(payload) and addr in self.registers_by_address:
            reg = self.registers_by_address[addr]
            chunk = payload[position : position + reg.size]
            if len(chunk) < reg.size:
                break
            parts[reg.name] = chunk
            position += reg.size
            addr += 1
        return parts

    def decode_feedback(self, data: bytes) -> Feedback:
        """The :class:`Feedback` held by recorded wire bytes: a stream frame of this robot's
        layout and/or read replies of documented registers (a span reply holds several)."""
        feedback = Feedback()
        values: dict[str, Any] = {}
        bare = self.stream.bare_payload_size if self.stream is not None else None
        for frame in FrameParser(bare_payload_size=bare).feed(data):
            if self.stream is not None and self.stream.matches(frame.type, frame.addr, frame.payload):
                decoded = self.stream.decode(frame.payload)
                for name in self.streamed_fields:
                    setattr(feedback, name, getattr(decoded, name))
                continue
            if frame.type == FrameType.READ_REPLY:
                for name, chunk in self.split_reply(frame.addr, frame.payload).items():
                    if self.registers[name].access is Access.READ:
                        values[name] = self.registers[name].decode(chunk)
        return fill_from_registers(feedback, values, self.imu_order)

    # ------------------------------------------------------------------ plain data

    def to_dict(self) -> dict[str, Any]:
        """The profile as plain data (the JSON file's content)."""
        data: dict[str, Any] = {
            "name": self.name,
            "stream": self.stream.to_dict() if self.stream is not None else None,
            "speed_sign": self.speed_sign,
            "yaw_rate_sign": self.yaw_rate_sign,
            "imu_order": self.imu_order,
            "imu_accel_scale": self.imu_accel_scale,
            "imu_gyro_scale": self.imu_gyro_scale,
            "attitude_int16_scale": self.attitude_int16_scale,
            "write_types": [int(t) for t in self.write_types],
            "read_replies": self.read_replies,
        }
        if self.evidence:
            data["evidence"] = self.evidence
        return data

    @classmethod
    def from_dict(cls, data: Any, source: str = "robot profile") -> RobotProfile:
        """Build and validate a profile; :class:`ProfileError` names ``source`` and the bad key."""
        if not isinstance(data, Mapping):
            raise ProfileError(f"{source}: must be a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(PROFILE_KEYS))
        if unknown:
            raise ProfileError(f"{source}: unknown key {unknown[0]!r} (known: {', '.join(PROFILE_KEYS)})")
        missing = [key for key in _REQUIRED if key not in data]
        if missing:
            raise ProfileError(f"{source}: missing key {missing[0]!r}")
        absent = {key: value for key, value in ADDED_KEYS.items() if key not in data}
        if absent:
            warnings.warn(
                f"{source} was written before the profile format had "
                + ", ".join(f"{key!r} (loaded as {value!r})" for key, value in absent.items())
                + ": check that this robot matches, and save the profile again to keep the value",
                ProfileFormatWarning,
                stacklevel=2,
            )
            data = {**data, **absent}
        for key in ("speed_sign", "yaw_rate_sign"):
            if data[key] not in (1, -1) or isinstance(data[key], bool):
                raise ProfileError(f"{source}: {key!r} must be 1 or -1, got {data[key]!r}")
        if data["imu_order"] not in IMU_ORDERS:
            raise ProfileError(
                f"{source}: 'imu_order' must be one of {list(IMU_ORDERS)}, got {data['imu_order']!r}"
            )
        for key in ("imu_accel_scale", "imu_gyro_scale", "attitude_int16_scale"):
            value = data[key]
            if not is_finite_number(value) or value <= 0:
                raise ProfileError(f"{source}: {key!r} must be a positive number, got {value!r}")
        write_types = data["write_types"]
        if (
            not isinstance(write_types, list)
            or not write_types
            or any(not isinstance(t, int) or isinstance(t, bool) or t not in WRITE_TYPES for t in write_types)
            or len(set(write_types)) != len(write_types)
        ):
            raise ProfileError(
                f"{source}: 'write_types' must list 0 (TYPE 0x00), 1 (TYPE 0x01) or both, each once, "
                f"the one to send first; got {write_types!r}"
            )
        if data["read_replies"] not in READ_REPLIES:
            raise ProfileError(
                f"{source}: 'read_replies' must be one of {list(READ_REPLIES)}, got {data['read_replies']!r}"
            )
        name = data.get("name", "")
        if not isinstance(name, str):
            raise ProfileError(f"{source}: 'name' must be a string, got {name!r}")
        evidence = data.get("evidence", {})
        if not isinstance(evidence, Mapping):
            raise ProfileError(f"{source}: 'evidence' must be an object")
        stream = None
        if data["stream"] is not None:
            try:
                stream = FeedbackLayout.from_dict(data["stream"])
            except ProtocolError as exc:
                raise ProfileError(f"{source}: 'stream': {exc}") from None
        return cls(
            stream=stream,
            speed_sign=int(data["speed_sign"]),
            yaw_rate_sign=int(data["yaw_rate_sign"]),
            imu_order=data["imu_order"],
            imu_accel_scale=float(data["imu_accel_scale"]),
            imu_gyro_scale=float(data["imu_gyro_scale"]),
            attitude_int16_scale=float(data["attitude_int16_scale"]),
            write_types=tuple(FrameType(t) for t in write_types),
            read_replies=data["read_replies"],
            name=name,
            evidence=dict(evidence),
        )

    @classmethod
    def load(cls, path: str | Path) -> RobotProfile:
        """Read a profile file; a missing, unreadable or malformed file is a :class:`ProfileError`."""
        text = read_user_file(path, ProfileError, "robot profile")
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ProfileError(f"robot profile {path} is not valid JSON: {exc}") from None
        return cls.from_dict(data, source=f"robot profile {path}")

    def save(self, path: str | Path) -> Path:
        """Write the profile as JSON; returns the path."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def default(cls) -> RobotProfile:
        """The shipped default profile (the project's assumptions)."""
        return DEFAULT_PROFILE


DEFAULT_PROFILE = RobotProfile.from_dict(
    read_shipped_profile(DEFAULT_PROFILE_NAME), source=str(shipped_profile_path(DEFAULT_PROFILE_NAME))
)


#: A rich stream for simulation and for robots that send more than the stock firmware: status,
#: legs, wheel speeds, attitude, accelerometer, gyroscope and odometer (the layout the project
#: declared before the stock firmware was published; no robot is known to send it). The
#: ``"stream"`` observation set needs it, or a robot profile like it.
RICH_PROFILE = RobotProfile.from_dict(
    read_shipped_profile("rider_rich"), source=str(shipped_profile_path("rider_rich"))
)


#: The shipped profiles by the names scripts take them in place of a file: the stock robot's
#: (the default) and the rich simulation stream's.
NAMED_PROFILES: dict[str, RobotProfile] = {"stock": DEFAULT_PROFILE, "rich": RICH_PROFILE}


def named_profile(name: str) -> RobotProfile:
    """A profile a script's user names: ``stock``, ``rich`` (:data:`NAMED_PROFILES`), or a file."""
    return NAMED_PROFILES.get(name) or resolve_profile(name)


def resolve_profile(profile: RobotProfile | Mapping[str, Any] | str | Path | None) -> RobotProfile:
    """A profile from what a user passes: ``None`` (the default), a path, plain data or a profile."""
    if profile is None:
        return DEFAULT_PROFILE
    if isinstance(profile, RobotProfile):
        return profile
    if isinstance(profile, Mapping):
        return RobotProfile.from_dict(profile)
    if isinstance(profile, (str, Path)):
        return RobotProfile.load(profile)
    raise ProfileError(f"a robot profile is a path, a dict or a RobotProfile, got {type(profile).__name__}")
