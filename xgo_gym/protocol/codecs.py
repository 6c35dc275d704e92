"""Value codecs: physical values (SI units) to register bytes and back.

Each codec knows one wire representation. Angles and lengths are SI (rad, m) on the Python side and
degrees or millimetres on the wire, where the robot uses them; the conversion happens here and
nowhere else.
"""

from __future__ import annotations

import math
import string
import struct
from dataclasses import dataclass, field
from typing import Any

from xgo_gym.errors import ProtocolError

#: The byte that means "zero" on every linear set-point register.
NEUTRAL_BYTE = 0x80


class Codec:
    """Converts between a Python value and a fixed or bounded number of register bytes."""

    size: int
    """Number of bytes on the wire (the maximum, for variable-length codecs)."""
    unit: str = ""

    def encode(self, value: Any) -> bytes:
        """The wire bytes of ``value``; raises :class:`ProtocolError` on an invalid value."""
        raise NotImplementedError

    def decode(self, data: bytes) -> Any:
        """The value held by ``data``; raises :class:`ProtocolError` on a wrong length."""
        raise NotImplementedError

    def _check_length(self, data: bytes) -> None:
        if len(data) != self.size:
            raise ProtocolError(f"{type(self).__name__} expects {self.size} bytes, got {len(data)}")


@dataclass(frozen=True)
class LinearU8(Codec):
    """A set-point byte: linear in the value, :data:`NEUTRAL_BYTE` (0x80) at the middle of ``lo..hi``.

    ``hi`` is byte 0xFF and ``lo`` byte 0x01, so that the middle of the range (zero, for a
    symmetric range) sits exactly on 0x80 and one step is ``(hi - lo) / 254``. Byte 0x00 lies half
    a step beyond ``lo`` and decodes as ``lo``. Encoding rounds to the nearest step; the vendor
    library truncates instead and sends 0x7F for zero. Values outside ``lo..hi`` are an error
    unless ``clip`` is set, so that a caller's bug does not silently become full speed.

    Args:
        lo: physical value of byte 0x01 (SI).
        hi: physical value of byte 0xFF (SI).
        unit: SI unit of the physical value.
        wire_scale: multiply the SI value by this to get the robot's unit (for messages only).
        wire_unit: the robot's unit (for messages only).
    """

    lo: float
    hi: float
    unit: str = ""
    wire_scale: float = 1.0
    wire_unit: str = ""
    size: int = 1

    def __post_init__(self) -> None:
        # Derived once: to_byte runs for every set-point the environment sends.
        object.__setattr__(self, "step", (self.hi - self.lo) / 254.0)
        object.__setattr__(self, "neutral", (self.hi + self.lo) / 2.0)
        object.__setattr__(self, "minimum", min(self.lo, self.hi))
        object.__setattr__(self, "maximum", max(self.lo, self.hi))
        object.__setattr__(self, "_tolerance", 1e-9 * (self.maximum - self.minimum))

    step: float = field(init=False, repr=False, compare=False)
    """Physical value of one least significant bit (negative if ``hi < lo``)."""
    neutral: float = field(init=False, repr=False, compare=False)
    """The physical value of :data:`NEUTRAL_BYTE`."""
    minimum: float = field(init=False, repr=False, compare=False)
    """The smallest encodable value."""
    maximum: float = field(init=False, repr=False, compare=False)
    """The largest encodable value."""

    def to_byte(self, value: float, clip: bool = False) -> int:
        """The byte for ``value``; out of range is an error unless ``clip``."""
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ProtocolError(f"set-point must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise ProtocolError(f"set-point must be finite, got {value}")
        # A hair of tolerance so that limits computed in another unit still encode.
        tolerance = self._tolerance
        if not clip and not self.minimum - tolerance <= value <= self.maximum + tolerance:
            lo, hi = self.minimum * self.wire_scale, self.maximum * self.wire_scale
            raise ProtocolError(
                f"set-point {value:g} {self.unit} ({value * self.wire_scale:g} {self.wire_unit}) "
                f"is outside {self.minimum:g}..{self.maximum:g} {self.unit} "
                f"({lo:g}..{hi:g} {self.wire_unit})"
            )
        byte = NEUTRAL_BYTE + math.floor((value - self.neutral) / self.step + 0.5)
        return min(255, max(1, byte))

    def from_byte(self, byte: int) -> float:
        """The physical value of ``byte`` (no deadband: that is the firmware's business)."""
        return self.neutral + (max(1, byte) - NEUTRAL_BYTE) * self.step

    def encode(self, value: float) -> bytes:
        return bytes((self.to_byte(value),))

    def decode(self, data: bytes) -> float:
        self._check_length(data)
        return self.from_byte(data[0])


@dataclass(frozen=True)
class UInt8(Codec):
    """A plain unsigned byte within ``lo..hi`` (battery percent, status, a speed level)."""

    lo: int = 0
    hi: int = 255
    unit: str = ""
    size: int = 1

    def encode(self, value: int) -> bytes:
        if isinstance(value, bool) or not isinstance(value, int) or not self.lo <= value <= self.hi:
            raise ProtocolError(f"expected an integer in {self.lo}..{self.hi}, got {value!r}")
        return bytes((value,))

    def decode(self, data: bytes) -> int:
        self._check_length(data)
        return data[0]


@dataclass(frozen=True)
class OnOff(Codec):
    """A switch: ``False`` is 0x00, ``True`` is 0x01."""

    size: int = 1

    def encode(self, value: bool) -> bytes:
        if value not in (True, False, 0, 1):
            raise ProtocolError(f"expected True or False, got {value!r}")
        return b"\x01" if value else b"\x00"

    def decode(self, data: bytes) -> bool:
        self._check_length(data)
        return data[0] != 0


@dataclass(frozen=True)
class Choice(Codec):
    """One byte out of a fixed set of meaningful values (action ids, modes)."""

    choices: tuple[int, ...] = ()
    size: int = 1

    def encode(self, value: int) -> bytes:
        if isinstance(value, bool) or value not in self.choices:
            raise ProtocolError(f"expected one of {list(self.choices)}, got {value!r}")
        return bytes((value,))

    def decode(self, data: bytes) -> int:
        self._check_length(data)
        return data[0]


@dataclass(frozen=True)
class Float32LE(Codec):
    """Little-endian IEEE-754 floats, ``count`` of them; wire value times ``scale`` is SI.

    ``scale`` is one number for all values or one per value. With ``count == 1`` values are plain
    floats, otherwise tuples.
    """

    count: int = 1
    scale: float | tuple[float, ...] = 1.0
    unit: str = ""

    def __post_init__(self) -> None:
        scales = self.scale if isinstance(self.scale, tuple) else (self.scale,) * self.count
        if len(scales) != self.count:
            raise ValueError("one scale, or one per value")
        object.__setattr__(self, "_scales", scales)
        object.__setattr__(self, "_struct", struct.Struct(f"<{self.count}f"))

    # A Struct does not pickle: a copy (deepcopy, pickle) derives it again, as __post_init__ does.
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_scales", "_struct")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.__post_init__()

    @property
    def size(self) -> int:  # type: ignore[override]
        return 4 * self.count

    def encode(self, value: float | tuple[float, ...]) -> bytes:
        try:
            values = (float(value),) if self.count == 1 else tuple(map(float, value))
            if len(values) != self.count:
                raise ProtocolError(f"expected {self.count} values, got {len(values)}")
            return self._struct.pack(*(v / s for v, s in zip(values, self._scales)))
        except (OverflowError, TypeError, ValueError, struct.error) as exc:
            raise ProtocolError(f"cannot encode {value!r} as float32: {exc}") from None

    def decode(self, data: bytes) -> float | tuple[float, ...]:
        self._check_length(data)
        values = tuple(v * s for v, s in zip(self._struct.unpack(data), self._scales))
        return values[0] if self.count == 1 else values


class ImuCodec(Float32LE):
    """The six IMU floats of 0x65: the value is always the accelerometer's xyz, then the other
    triple (the gyroscope's xyz, or roll, pitch and yaw for ``"accel_attitude"``), in SI units.

    Args:
        scale: the six wire-to-SI scales, in wire order.
        order: ``"accel_gyro"`` (the wire carries the accelerometer first), ``"gyro_accel"`` or
            ``"accel_attitude"`` (the stock firmware's: accelerometer, then attitude in degrees).
    """

    def __init__(self, scale: tuple[float, ...], order: str = "accel_gyro") -> None:
        if order not in ("accel_gyro", "gyro_accel", "accel_attitude"):
            raise ValueError(
                f"IMU order must be 'accel_gyro', 'gyro_accel' or 'accel_attitude', got {order!r}"
            )
        super().__init__(6, tuple(scale), "m/s^2, rad/s")
        object.__setattr__(self, "order", order)

    def encode(self, value: tuple[float, ...]) -> bytes:
        values = tuple(value)
        if self.order == "gyro_accel" and len(values) == 6:
            values = values[3:] + values[:3]
        return super().encode(values)

    def decode(self, data: bytes) -> tuple[float, ...]:
        values = super().decode(data)
        return values[3:] + values[:3] if self.order == "gyro_accel" else values


@dataclass(frozen=True)
class Int16BE(Codec):
    """A big-endian signed 16-bit integer times ``scale`` (SI)."""

    scale: float = 1.0
    unit: str = ""
    size: int = 2

    def encode(self, value: float) -> bytes:
        try:
            raw = round(float(value) / self.scale)
        except (TypeError, ValueError, OverflowError):
            raw = None
        if raw is None or not -32768 <= raw <= 32767:
            raise ProtocolError(f"{value!r} {self.unit} does not fit an int16 at this scale")
        return struct.pack(">h", raw)

    def decode(self, data: bytes) -> float:
        self._check_length(data)
        return struct.unpack(">h", data)[0] * self.scale


@dataclass(frozen=True)
class FixedAscii(Codec):
    """A NUL-padded ASCII string of exactly ``size`` bytes (the firmware version)."""

    size: int = 10

    def encode(self, value: str) -> bytes:
        try:
            raw = value.encode("ascii")
        except (AttributeError, UnicodeEncodeError):
            raise ProtocolError(f"expected an ASCII string, got {value!r}") from None
        if len(raw) > self.size:
            raise ProtocolError(f"string longer than {self.size} bytes: {value!r}")
        return raw.ljust(self.size, b"\x00")

    def decode(self, data: bytes) -> str:
        self._check_length(data)
        return data.split(b"\x00", 1)[0].decode("ascii", errors="replace")


_NAME_CHARACTERS = frozenset(string.ascii_letters + string.digits)


@dataclass(frozen=True)
class AlphanumericName(Codec):
    """A name of 1..``size`` English letters and digits, sent without padding (Bluetooth name)."""

    size: int = 20

    def encode(self, value: str) -> bytes:
        if not isinstance(value, str) or not 1 <= len(value) <= self.size:
            raise ProtocolError(f"name must be 1..{self.size} characters, got {value!r}")
        bad = sorted(set(value) - _NAME_CHARACTERS)
        if bad:
            raise ProtocolError(
                f"name may hold only English letters and digits; {value!r} has {''.join(bad)!r}"
            )
        return value.encode("ascii")

    def decode(self, data: bytes) -> str:
        if not 1 <= len(data) <= self.size:
            raise ProtocolError(f"name must be 1..{self.size} bytes, got {len(data)}")
        return data.split(b"\x00", 1)[0].decode("ascii", errors="replace")


@dataclass(frozen=True)
class Rgb(Codec):
    """An LED colour: three bytes red, green, blue; (0, 0, 0) is off."""

    size: int = 3

    def encode(self, value: tuple[int, int, int]) -> bytes:
        try:
            channels = tuple(value)
        except TypeError:
            raise ProtocolError(f"colour must be (r, g, b), got {value!r}") from None
        if len(channels) != 3 or not all(
            isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in channels
        ):
            raise ProtocolError(f"colour must be three integers in 0..255, got {value!r}")
        return bytes(channels)

    def decode(self, data: bytes) -> tuple[int, int, int]:
        self._check_length(data)
        return (data[0], data[1], data[2])
