"""Decoded feedback: what the robot reports about itself, and the layouts it arrives in.

Two sources fill the same :class:`Feedback` value:

* the **automatic stream** (register 0x08 = 1): one frame every 20 ms. The vendor does not publish
  its layout for the Rider, so the project declares one, :data:`DEFAULT_LAYOUT` (the virtual board
  emits it, the client decodes it). **It is an assumption until captured on a real robot.** A
  captured layout can replace it without code changes: :meth:`FeedbackLayout.from_dict` reads the
  same table from JSON.
* **polled reads** of documented registers only (:data:`POLLED_REGISTERS`): battery, status,
  attitude and IMU. Fields that no documented register holds (legs, wheels, odometer) stay NaN.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from xgo_gym.errors import ProtocolError
from xgo_gym.protocol.frames import HEADER, MAX_PAYLOAD_LENGTH, OVERHEAD, TAIL, FrameType
from xgo_gym.protocol.registers import DEG, IMU_ACCEL_SCALE, IMU_GYRO_SCALE

NAN = float("nan")


@dataclass(slots=True)
class Feedback:
    """One feedback packet, in SI units. Fields the source did not report are NaN.

    Angles follow the robot's IMU: roll about x (forward), pitch about y (left), yaw about z (up).
    """

    battery: float = NAN
    """State of charge, percent."""
    status: float = NAN
    """Working status byte (0 fallen, 1 balancing)."""
    left_leg: float = NAN
    """Left leg servo angle, rad."""
    right_leg: float = NAN
    """Right leg servo angle, rad."""
    left_wheel_speed: float = NAN
    """Left wheel angular speed, rad/s, positive rolling forward."""
    right_wheel_speed: float = NAN
    """Right wheel angular speed, rad/s, positive rolling forward."""
    roll: float = NAN
    pitch: float = NAN
    yaw: float = NAN
    accel_x: float = NAN
    accel_y: float = NAN
    accel_z: float = NAN
    gyro_x: float = NAN
    gyro_y: float = NAN
    gyro_z: float = NAN
    odometer: float = NAN
    """Distance travelled forward since the last set-origin (0x06), m."""

    @property
    def fallen(self) -> bool:
        """Whether the board reports the fallen state."""
        return self.status == 0

    def as_dict(self) -> dict[str, float]:
        """The fields as a plain dict."""
        return {name: getattr(self, name) for name in FEEDBACK_FIELDS}


FEEDBACK_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Feedback))

#: struct format characters a layout may use.
_FIELD_TYPES = frozenset("bBhHiIf")


@dataclass(frozen=True)
class LayoutField:
    """One field of a stream layout: which :class:`Feedback` attribute, how it is stored.

    Attributes:
        name: a :class:`Feedback` attribute.
        type: a struct format character (``B``, ``b``, ``H``, ``h``, ``I``, ``i``, ``f``).
        scale: wire value times ``scale`` is the SI value.
        wire_unit: the unit on the wire (documentation).
    """

    name: str
    type: str
    scale: float = 1.0
    wire_unit: str = ""


class FeedbackLayout:
    """A table-driven description of the automatic feedback frame.

    Args:
        fields: the payload's fields in order.
        frame_type: TYPE byte of feedback frames.
        addr: ADDR byte of feedback frames.
        byte_order: ``"<"`` little-endian or ``">"`` big-endian.
    """

    def __init__(
        self,
        fields: tuple[LayoutField, ...] | list[LayoutField],
        frame_type: int = FrameType.READ_REPLY,
        addr: int = 0x08,
        byte_order: str = "<",
    ) -> None:
        self.fields = tuple(fields)
        for field in self.fields:
            if field.name not in FEEDBACK_FIELDS:
                raise ProtocolError(f"layout field {field.name!r} is not a Feedback field")
            if field.type not in _FIELD_TYPES or len(field.type) != 1:
                raise ProtocolError(
                    f"layout field {field.name!r}: type must be one of {sorted(_FIELD_TYPES)}"
                )
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ProtocolError("a layout names each field once")
        if byte_order not in "<>" or len(byte_order) != 1:
            raise ProtocolError("byte_order must be '<' or '>'")
        self.frame_type = int(frame_type)
        self.addr = int(addr)
        self.byte_order = byte_order
        self._struct = struct.Struct(byte_order + "".join(f.type for f in self.fields))
        if not 1 <= self._struct.size <= MAX_PAYLOAD_LENGTH:
            raise ProtocolError(f"a layout's payload must be 1..{MAX_PAYLOAD_LENGTH} bytes")
        self._scales = tuple(f.scale for f in self.fields)
        # Positions of each layout field among Feedback's fields, for building the value fast.
        index = {name: i for i, name in enumerate(names)}
        self._order = tuple(index.get(name, -1) for name in FEEDBACK_FIELDS)
        positions = [FEEDBACK_FIELDS.index(f.name) for f in self.fields]
        self._select = lambda values: [values[i] for i in positions]
        self._inverse_scales = tuple(1.0 / f.scale for f in self.fields)
        self._integer_positions = tuple(i for i, f in enumerate(self.fields) if f.type != "f")
        length = self._struct.size + OVERHEAD
        self._frame_head = HEADER + bytes((length, self.frame_type, self.addr))
        self._frame_sum = length + self.frame_type + self.addr

    @property
    def payload_size(self) -> int:
        """Payload bytes of one feedback frame."""
        return self._struct.size

    @property
    def frame_size(self) -> int:
        """Bytes of one whole feedback frame on the wire."""
        return self._struct.size + 8

    def matches(self, frame_type: int, addr: int, payload: bytes) -> bool:
        """Whether a frame is a feedback frame of this layout."""
        return frame_type == self.frame_type and addr == self.addr and len(payload) == self.payload_size

    def decode(self, payload: bytes) -> Feedback:
        """The :class:`Feedback` held by one frame's payload."""
        if len(payload) != self._struct.size:
            raise ProtocolError(f"feedback payload must be {self._struct.size} bytes, got {len(payload)}")
        raw = self._struct.unpack(payload)
        values = [v * s for v, s in zip(raw, self._scales)]
        return Feedback(*[values[i] if i >= 0 else NAN for i in self._order])

    def encode(self, feedback: Feedback) -> bytes:
        """The payload for ``feedback`` (used by the virtual board)."""
        return self.encode_values(tuple(getattr(feedback, name) for name in FEEDBACK_FIELDS))

    def encode_values(self, values: tuple[float, ...]) -> bytes:
        """The payload for values given in :data:`FEEDBACK_FIELDS` order (no Feedback object)."""
        wire = [v * s for v, s in zip(self._select(values), self._inverse_scales)]
        for i in self._integer_positions:
            value = wire[i]
            wire[i] = round(value) if math.isfinite(value) else 0
        try:
            return self._struct.pack(*wire)
        except struct.error as exc:
            raise ProtocolError(f"feedback value out of range for the layout: {exc}") from None

    def encode_frame(self, values: tuple[float, ...]) -> bytes:
        """A whole feedback frame for values in :data:`FEEDBACK_FIELDS` order."""
        payload = self.encode_values(values)
        checksum = 255 - ((self._frame_sum + sum(payload)) & 0xFF)
        return b"".join((self._frame_head, payload, bytes((checksum,)), TAIL))

    def to_dict(self) -> dict[str, Any]:
        """The layout as plain data (the JSON format of :meth:`from_dict`)."""
        return {
            "frame_type": self.frame_type,
            "addr": self.addr,
            "byte_order": self.byte_order,
            "fields": [
                {"name": f.name, "type": f.type, "scale": f.scale, "wire_unit": f.wire_unit}
                for f in self.fields
            ],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FeedbackLayout:
        """Build a layout from plain data, as written by :meth:`to_dict`."""
        try:
            fields_ = [LayoutField(**f) for f in data["fields"]]
            return cls(
                fields_,
                frame_type=data.get("frame_type", FrameType.READ_REPLY),
                addr=data.get("addr", 0x08),
                byte_order=data.get("byte_order", "<"),
            )
        except (KeyError, TypeError) as exc:
            raise ProtocolError(f"malformed feedback layout: {exc}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> FeedbackLayout:
        """Load a layout from a JSON file (for a layout captured on a real robot)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ProtocolError(f"feedback layout file not found: {path}") from None
        except json.JSONDecodeError as exc:
            raise ProtocolError(f"feedback layout {path} is not valid JSON: {exc}") from None
        return cls.from_dict(data)


#: The project's declared stream layout: 58 payload bytes, a 66-byte frame, ~3.3 kB/s at 50 Hz
#: (29 % of a 115200-baud link). Assumed, not captured: see the module docstring.
DEFAULT_LAYOUT = FeedbackLayout(
    (
        LayoutField("battery", "B", 1.0, "%"),
        LayoutField("status", "B", 1.0, ""),
        LayoutField("left_leg", "f", DEG, "deg"),
        LayoutField("right_leg", "f", DEG, "deg"),
        LayoutField("left_wheel_speed", "f", DEG, "deg/s"),
        LayoutField("right_wheel_speed", "f", DEG, "deg/s"),
        LayoutField("roll", "f", DEG, "deg"),
        LayoutField("pitch", "f", DEG, "deg"),
        LayoutField("yaw", "f", DEG, "deg"),
        LayoutField("accel_x", "f", IMU_ACCEL_SCALE, "m/s^2"),
        LayoutField("accel_y", "f", IMU_ACCEL_SCALE, "m/s^2"),
        LayoutField("accel_z", "f", IMU_ACCEL_SCALE, "m/s^2"),
        LayoutField("gyro_x", "f", IMU_GYRO_SCALE, "deg/s"),
        LayoutField("gyro_y", "f", IMU_GYRO_SCALE, "deg/s"),
        LayoutField("gyro_z", "f", IMU_GYRO_SCALE, "deg/s"),
        LayoutField("odometer", "f", 1.0, "m"),
    )
)

#: The documented read registers that polled mode uses, in the order it reads them.
POLLED_REGISTERS: tuple[str, ...] = (
    "battery",
    "status",
    "roll_angle",
    "pitch_angle",
    "yaw_angle",
    "imu",
)


def feedback_from_registers(values: Mapping[str, Any]) -> Feedback:
    """Build a :class:`Feedback` from decoded register values (keys of :data:`POLLED_REGISTERS`)."""
    ax, ay, az, gx, gy, gz = values["imu"]
    return Feedback(
        battery=float(values["battery"]),
        status=float(values["status"]),
        roll=values["roll_angle"],
        pitch=values["pitch_angle"],
        yaw=values["yaw_angle"],
        accel_x=ax,
        accel_y=ay,
        accel_z=az,
        gyro_x=gx,
        gyro_y=gy,
        gyro_z=gz,
    )
