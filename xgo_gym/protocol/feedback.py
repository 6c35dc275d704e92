"""Decoded feedback: what the robot reports about itself, and the layouts it arrives in.

Two sources fill the same :class:`Feedback` value:

* the **automatic stream** (register 0x08 = 1): a layout's ``rate_hz`` holds a robot's own rate
  (the vendor document says 50 frames a second, :data:`DOCUMENTED_STREAM_RATE`). The default
  robot profile's layout, :data:`DEFAULT_LAYOUT`, is the stock firmware R-1.1.6's bare 45-byte
  packet (battery, legs, attitude, acceleration, the stock odometry's x and y; about 47 a second;
  the virtual board emits it, the client decodes it). ``xgo-gym probe`` infers a robot's layout
  and writes it into that robot's profile (:mod:`xgo_gym.protocol.profile`), in the format of
  :meth:`FeedbackLayout.from_dict`.
* **polled reads** of documented registers only (:data:`POLLED_REGISTERS`): battery, status,
  attitude and IMU (and 0x0B's odometry for a caller that asks). Fields that no documented register
  holds (legs, wheels, odometer) stay NaN.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from operator import attrgetter
from pathlib import Path
from typing import Any

from xgo_gym.checks import is_finite_number
from xgo_gym.errors import ProtocolError
from xgo_gym.files import read_user_json
from xgo_gym.profiles import read_shipped_profile
from xgo_gym.protocol.frames import (
    BARE,
    FRAMINGS,
    HEADER,
    MAX_PAYLOAD_LENGTH,
    OVERHEAD,
    TAIL,
    FrameType,
    Framing,
)

NAN = float("nan")
_NAN_AFTER = (NAN,)  # what a field a layout lacks decodes from (see FeedbackLayout.decode)
#: Frames per second of the 0x08 stream, as the vendor document gives it ("at a frequency of 50Hz").
DOCUMENTED_STREAM_RATE = 50.0
#: The stream rates a layout may declare, frames per second.
STREAM_RATE_RANGE = (1.0, 1000.0)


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
    odom_x: float = NAN
    """The stock firmware's odometry x (stream and 0x0B), in its own units: see :data:`ODOMETRY_FIELDS`."""
    odom_y: float = NAN
    """The stock firmware's odometry y (stream and 0x0B)."""
    heading: float = NAN
    """The stock firmware's odometry heading (0x0B), rad: the yaw its odometry last used."""
    distance: float = NAN
    """The stock firmware's odometry distance (0x0B), in its own units."""

    @property
    def fallen(self) -> bool:
        """Whether the board reports the fallen state."""
        return self.status == 0

    def as_dict(self) -> dict[str, float]:
        """The fields as a plain dict."""
        return {name: getattr(self, name) for name in FEEDBACK_FIELDS}


FEEDBACK_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Feedback))
#: The stock firmware's odometry (R-1.1.6): each control tick of ``dt`` ms it adds
#: ``dt * s * cos(yaw) / 1000`` to x (``sin`` for y) and ``dt * s / 1000`` to the distance, where
#: ``s`` is half the sum of wheel 21's encoder position (ticks, 1024 a turn) and wheel 11's speed
#: register (mm/s), and ``yaw`` is the fused yaw *in degrees* handed to ``cos`` and ``sin`` as if it
#: were radians. The values are what the wire carries, reproduced, not a position: the firmware's
#: own source calls them protocol-compatible only. A host that needs motion differences them.
ODOMETRY_FIELDS: tuple[str, ...] = ("odom_x", "odom_y", "heading", "distance")
#: What the stock wheel-speed register reads per unit of true speed: 0.275, a bench measurement
#: (wheels rolled by hand: the encoders said 0.878 m, the register's integral 0.242 m).
STOCK_SPEED_REGISTER_RATIO = 0.275


def values_of(names: tuple[str, ...] | list[str]) -> Callable[[Feedback], tuple[float, ...]]:
    """A function giving a packet's values of ``names``, always as a tuple (one C call for two
    names or more: the env and the plausibility check use it every step)."""
    if len(names) > 1:
        return attrgetter(*names)
    return lambda feedback: tuple(getattr(feedback, name) for name in names)


#: struct format characters a layout may use.
_FIELD_TYPES = frozenset("bBhHiIf")


@dataclass(frozen=True)
class LayoutField:
    """One field of a stream layout: which :class:`Feedback` attribute, how it is stored.

    Attributes:
        name: a :class:`Feedback` attribute, or a placeholder starting with ``_`` for bytes whose
            meaning is unknown (skipped when decoding).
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
        rate_hz: frames per second the robot streams (what ``xgo-gym probe`` measured; the virtual
            board streams at it).
        framing: a :class:`~xgo_gym.protocol.frames.Framing`, or its name (``"framed"`` or
            ``"bare"``: :data:`~xgo_gym.protocol.frames.FRAMINGS`); a bare frame has no TYPE or
            ADDR (both are :data:`~xgo_gym.protocol.frames.BARE`).
    """

    def __init__(
        self,
        fields: tuple[LayoutField, ...] | list[LayoutField],
        frame_type: int = FrameType.READ_REPLY,
        addr: int = 0x08,
        byte_order: str = "<",
        rate_hz: float = DOCUMENTED_STREAM_RATE,
        framing: Framing | str = "framed",
    ) -> None:
        self.fields = tuple(fields)
        for field in self.fields:
            if field.name not in FEEDBACK_FIELDS and not field.name.startswith("_"):
                raise ProtocolError(
                    f"layout field {field.name!r} is not a Feedback field (nor a placeholder named '_...')"
                )
            if field.type not in _FIELD_TYPES or len(field.type) != 1:
                raise ProtocolError(
                    f"layout field {field.name!r}: type must be one of {sorted(_FIELD_TYPES)}"
                )
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ProtocolError("a layout names each field once")
        if byte_order not in "<>" or len(byte_order) != 1:
            raise ProtocolError("byte_order must be '<' or '>'")
        low, high = STREAM_RATE_RANGE
        if not is_finite_number(rate_hz) or not low <= rate_hz <= high:
            raise ProtocolError(
                f"a layout's rate_hz must be {low:g}..{high:g} frames per second, got {rate_hz!r}"
            )
        if not isinstance(framing, Framing):
            if framing not in FRAMINGS:
                raise ProtocolError(
                    f"a layout's framing must be one of {', '.join(FRAMINGS)}, got {framing!r}"
                )
            framing = FRAMINGS[framing]
        self.framing = framing
        self.frame_type = int(frame_type) if framing.checked else BARE
        self.addr = int(addr) if framing.checked else BARE
        self.byte_order = byte_order
        self.rate_hz = float(rate_hz)
        self._struct = struct.Struct(byte_order + "".join(f.type for f in self.fields))
        if not 1 <= self._struct.size <= MAX_PAYLOAD_LENGTH:
            raise ProtocolError(f"a layout's payload must be 1..{MAX_PAYLOAD_LENGTH} bytes")
        self._scales = tuple(f.scale for f in self.fields)
        # For each of Feedback's fields, its value's position among the unpacked values and its
        # scale; a field the layout lacks reads the NaN appended after them (NaN x 1 is NaN).
        index = {name: i for i, name in enumerate(names)}
        missing = (len(self.fields), 1.0)
        self._placed = tuple(
            (index[name], self._scales[index[name]]) if name in index else missing for name in FEEDBACK_FIELDS
        )
        # Placeholders ("_..."): bytes of unknown meaning, decoded into nothing, encoded as zero.
        positions = [
            FEEDBACK_FIELDS.index(f.name) if f.name in FEEDBACK_FIELDS else None for f in self.fields
        ]
        if None in positions:
            self._select = lambda values: [0.0 if i is None else values[i] for i in positions]
        else:
            self._select = lambda values: [values[i] for i in positions]
        self._inverse_scales = tuple(1.0 / f.scale for f in self.fields)
        self._integer_positions = tuple(i for i, f in enumerate(self.fields) if f.type != "f")
        length = self._struct.size + OVERHEAD
        self._frame_head = HEADER + bytes((length, self.frame_type, self.addr)) if framing.checked else HEADER
        self._frame_sum = length + self.frame_type + self.addr if framing.checked else None

    def __reduce__(self):
        # Rebuilt from its description: the compiled struct and selector do not pickle.
        return FeedbackLayout, (
            self.fields, self.frame_type, self.addr, self.byte_order, self.rate_hz, self.framing
        )  # fmt: skip

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FeedbackLayout) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True))

    def __repr__(self) -> str:
        names = ", ".join(f"{f.name}:{f.type}" for f in self.fields)
        return f"FeedbackLayout({self.describe_frames()}, {self.byte_order}, {self.rate_hz:g} Hz, [{names}])"

    def describe_frames(self) -> str:
        """How the frames look on the wire, for messages: ``TYPE 0x12 ADDR 0x08 LEN 66``."""
        return self.framing.describe(self.frame_type, self.addr, self.payload_size)

    @property
    def payload_size(self) -> int:
        """Payload bytes of one feedback frame."""
        return self._struct.size

    @property
    def offsets(self) -> tuple[int, ...]:
        """Each field's byte offset in the payload, in :attr:`fields` order."""
        sizes = [struct.calcsize(f.type) for f in self.fields]
        return tuple(sum(sizes[:i]) for i in range(len(sizes)))

    @property
    def frame_size(self) -> int:
        """Bytes of one whole feedback frame on the wire."""
        return self._struct.size + self.framing.overhead

    @property
    def bare_payload_size(self) -> int | None:
        """The payload size a parser must take bare frames of (``None``: the frames are framed)."""
        return None if self.framing.checked else self._struct.size

    def matches(self, frame_type: int, addr: int, payload: bytes) -> bool:
        """Whether a frame is a feedback frame of this layout."""
        return frame_type == self.frame_type and addr == self.addr and len(payload) == self.payload_size

    def decode(self, payload: bytes) -> Feedback:
        """The :class:`Feedback` held by one frame's payload."""
        if len(payload) != self._struct.size:
            raise ProtocolError(f"feedback payload must be {self._struct.size} bytes, got {len(payload)}")
        raw = self._struct.unpack(payload) + _NAN_AFTER
        return Feedback(*[raw[i] * scale for i, scale in self._placed])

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
        if self._frame_sum is None:
            return b"".join((self._frame_head, payload, TAIL))
        checksum = 255 - ((self._frame_sum + sum(payload)) & 0xFF)
        return b"".join((self._frame_head, payload, bytes((checksum,)), TAIL))

    def to_dict(self) -> dict[str, Any]:
        """The layout as plain data (the JSON format of :meth:`from_dict`)."""
        frame = (
            {"frame_type": self.frame_type, "addr": self.addr}
            if self.framing.checked
            else {"framing": self.framing.name}
        )
        return {
            **frame,
            "byte_order": self.byte_order,
            "rate_hz": self.rate_hz,
            "fields": [
                {"name": f.name, "type": f.type, "scale": f.scale, "wire_unit": f.wire_unit}
                for f in self.fields
            ],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FeedbackLayout:
        """Build a layout from plain data, as written by :meth:`to_dict`.

        Raises :class:`ProtocolError` naming the first key that is missing or wrong.
        """
        if not isinstance(data, Mapping):
            raise ProtocolError(f"a feedback layout must be a JSON object, got {type(data).__name__}")
        unknown = set(data) - {"frame_type", "addr", "byte_order", "rate_hz", "framing", "fields"}
        if unknown:
            raise ProtocolError(f"unknown key {sorted(unknown)[0]!r} in a feedback layout")
        framing = data.get("framing", "framed")
        if framing not in FRAMINGS:
            raise ProtocolError(f"a layout's framing must be one of {', '.join(FRAMINGS)}, got {framing!r}")
        framing = FRAMINGS[framing]
        if not framing.checked and ("frame_type" in data or "addr" in data):
            raise ProtocolError(
                "a layout of bare frames has no 'frame_type' or 'addr': its frames carry neither"
            )
        for key in ("frame_type", "addr"):
            value = data.get(key, 0)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
                raise ProtocolError(f"layout {key!r} must be a byte (0..255), got {value!r}")
        entries = data.get("fields")
        if not isinstance(entries, list) or not entries:
            raise ProtocolError("layout 'fields' must be a non-empty list")
        fields_ = []
        for i, entry in enumerate(entries):
            if not isinstance(entry, Mapping) or set(entry) - {"name", "type", "scale", "wire_unit"}:
                raise ProtocolError(
                    f"layout fields[{i}] must be an object with name, type, scale (and wire_unit)"
                )
            scale = entry.get("scale", 1.0)
            if not is_finite_number(scale) or scale == 0:
                raise ProtocolError(
                    f"layout fields[{i}] 'scale' must be a finite non-zero number, got {scale!r}"
                )
            if not isinstance(entry.get("name"), str) or not isinstance(entry.get("type"), str):
                raise ProtocolError(f"layout fields[{i}] needs a string 'name' and 'type'")
            fields_.append(
                LayoutField(entry["name"], entry["type"], float(scale), str(entry.get("wire_unit", "")))
            )
        return cls(
            fields_,
            frame_type=data.get("frame_type", FrameType.READ_REPLY),
            addr=data.get("addr", 0x08),
            byte_order=data.get("byte_order", "<"),
            rate_hz=data.get("rate_hz", DOCUMENTED_STREAM_RATE),
            framing=framing,
        )

    @classmethod
    def from_json(cls, path: str | Path) -> FeedbackLayout:
        """Load a layout from a JSON file (for a layout captured on a real robot)."""
        return cls.from_dict(read_user_json(path, ProtocolError, "feedback layout file"))


#: The stream layout of the shipped default profile, the stock firmware's: 41 payload bytes in a
#: 45-byte bare frame, about 2.1 kB/s at 47 a second (18 % of a 115200-baud link).
DEFAULT_LAYOUT = FeedbackLayout.from_dict(read_shipped_profile()["stream"])

#: Each feedback field that a documented read register holds, and that register: what polled
#: mode can read. Legs, wheels and odometer are held by no documented register.
FIELD_REGISTERS: dict[str, str] = {
    "battery": "battery",
    "status": "status",
    "roll": "roll_angle",
    "pitch": "pitch_angle",
    "yaw": "yaw_angle",
    **{name: "imu" for name in ("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z")},
}
DOCUMENTED_FIELDS: tuple[str, ...] = tuple(FIELD_REGISTERS)
#: The stock odometry's register (0x0B): read only for a caller that asks for its fields
#: (:meth:`~xgo_gym.rider.Rider.start_feedback`'s ``also``), not with every poll.
FIELD_REGISTERS.update({name: "odometry" for name in ODOMETRY_FIELDS})
#: The documented read registers that polled mode uses, in address order.
POLLED_REGISTERS: tuple[str, ...] = ("battery", "status", "roll_angle", "pitch_angle", "yaw_angle", "imu")
#: Every register :func:`registers_for` may name, in address order.
_REGISTER_ORDER: tuple[str, ...] = (
    "battery",
    "status",
    "odometry",
    "roll_angle",
    "pitch_angle",
    "yaw_angle",
    "imu",
)


def registers_for(fields_: set[str] | frozenset[str] | tuple[str, ...]) -> tuple[str, ...]:
    """The documented registers that hold ``fields_``, in address order."""
    wanted = {FIELD_REGISTERS[f] for f in fields_ if f in FIELD_REGISTERS}
    return tuple(name for name in _REGISTER_ORDER if name in wanted)


def fill_from_registers(
    feedback: Feedback, values: Mapping[str, Any], imu_order: str = "accel_gyro"
) -> Feedback:
    """Set the fields of ``feedback`` held by the decoded registers in ``values``; returns it.
    ``imu_order`` says what 0x65's second triple is: a gyroscope, or (``"accel_attitude"``) the
    attitude, which then fills roll, pitch and yaw where no attitude register was read."""
    if "battery" in values:
        feedback.battery = float(values["battery"])
    if "status" in values:
        feedback.status = float(values["status"])
    if "roll_angle" in values:
        feedback.roll = values["roll_angle"]
    if "pitch_angle" in values:
        feedback.pitch = values["pitch_angle"]
    if "yaw_angle" in values:
        feedback.yaw = values["yaw_angle"]
    if "imu" in values:
        imu = values["imu"]
        feedback.accel_x, feedback.accel_y, feedback.accel_z = imu[:3]
        if imu_order != "accel_attitude":
            feedback.gyro_x, feedback.gyro_y, feedback.gyro_z = imu[3:]
        else:
            for name, value in zip(("roll_angle", "pitch_angle", "yaw_angle"), imu[3:]):
                if name not in values:
                    setattr(feedback, name.partition("_")[0], value)
    if "odometry" in values:
        feedback.odom_x, feedback.odom_y, feedback.heading, feedback.distance = values["odometry"]
    return feedback


def feedback_from_registers(values: Mapping[str, Any], imu_order: str = "accel_gyro") -> Feedback:
    """A :class:`Feedback` from decoded register values (keys of :data:`POLLED_REGISTERS`);
    fields no given register holds are NaN."""
    return fill_from_registers(Feedback(), values, imu_order)
