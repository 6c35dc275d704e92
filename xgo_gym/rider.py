"""The Rider client: set-points and reads in SI units over any :class:`~xgo_gym.link.Link`.

The same client drives the virtual Rider and a real robot::

    from xgo_gym.rider import Rider

    with Rider.open("/dev/ttyAMA0") as rider:    # or a pyserial URL
        print(rider.read_firmware(), rider.read_battery(), "%")
        rider.set_speed(0.2)                     # m/s forward
        rider.set_yaw_rate(0.5)                  # rad/s, left positive
        ...
    # leaving the block sends neutral speed and yaw rate, also after an exception

Unlike the vendor library, reads never flush the input (streamed feedback is kept), replies are
checked for TYPE, ADDR and length, failed reads are retried and then raise
:class:`~xgo_gym.errors.ReadTimeoutError` (never a silent zero), and creating a client sends nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from xgo_gym.counters import Counters
from xgo_gym.errors import LinkError, ProtocolError, ReadTimeoutError, RegisterError
from xgo_gym.link.base import DEFAULT_BAUDRATE, Link
from xgo_gym.protocol.feedback import (
    DEFAULT_LAYOUT,
    POLLED_REGISTERS,
    Feedback,
    FeedbackLayout,
    feedback_from_registers,
)
from xgo_gym.protocol.frames import (
    OVERHEAD,
    WRITE_TYPES,
    Frame,
    FrameType,
    encode_read_request,
    encode_write,
)
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.registers import (
    BY_NAME,
    DEFAULT_POSTURE,
    LED_ADDRESSES,
    SPEED_CODEC,
    YAW_RATE_CODEC,
    Access,
    Register,
    register,
)

#: The board streams feedback at 50 Hz.
FEEDBACK_PERIOD = 0.02
#: Default safety caps of the client, below the protocol's 1.5 m/s and 360 deg/s.
SPEED_LIMIT = 1.0
YAW_RATE_LIMIT = math.pi
#: Payload byte with which the board acknowledges entering firmware-update mode.
FIRMWARE_UPDATE_ACK = 0x55


@dataclass(slots=True)
class RiderCounters(Counters):
    """What the client has done and seen on its link."""

    writes: int = 0
    reads: int = 0
    read_retries: int = 0
    read_failures: int = 0
    feedback_frames: int = 0
    unexpected_frames: int = 0
    """Valid frames that were neither feedback nor the reply being waited for."""


class Rider:
    """A host-side client of the Rider's driver board.

    Args:
        link: the byte link (serial port or virtual Rider). The client owns it: :meth:`close`
            closes it.
        read_retries: extra attempts after a read gets no valid reply.
        write_type: TYPE byte of writes, 0x00 (documented) or 0x01 (the vendor's Rider library).
        layout: layout of the automatic feedback stream.
        speed_limit: largest forward speed the client will send, m/s (protocol: 1.5).
        yaw_rate_limit: largest yaw rate the client will send, rad/s (protocol: 2 pi).
    """

    def __init__(
        self,
        link: Link,
        *,
        read_retries: int = 2,
        write_type: int = FrameType.WRITE,
        layout: FeedbackLayout = DEFAULT_LAYOUT,
        speed_limit: float = SPEED_LIMIT,
        yaw_rate_limit: float = YAW_RATE_LIMIT,
    ) -> None:
        if (
            not 0.0 <= speed_limit <= SPEED_CODEC.maximum
            or not 0.0 <= yaw_rate_limit <= YAW_RATE_CODEC.maximum
        ):
            raise ProtocolError(
                f"safety caps must be within the protocol's limits ({SPEED_CODEC.maximum} m/s, "
                f"{YAW_RATE_CODEC.maximum:.3f} rad/s), got {speed_limit} and {yaw_rate_limit}"
            )
        self.limits = {"speed": speed_limit, "yaw_rate": yaw_rate_limit}
        if write_type not in WRITE_TYPES:
            raise ProtocolError(f"write_type must be 0x00 or 0x01, got {write_type!r}")
        if not isinstance(read_retries, int) or read_retries < 0:
            raise ValueError(f"read_retries must be a non-negative integer, got {read_retries!r}")
        self.link = link
        self.read_retries = read_retries
        self.write_type = int(write_type)
        self.layout = layout
        self.parser = FrameParser()
        self.counters = RiderCounters()
        # Every frame a one-byte set-point write can be, built once: writes are the hot path.
        self._setpoint_frames = {
            name: tuple(encode_write(BY_NAME[name].address, bytes((b,)), self.write_type) for b in range(256))
            for name in ("speed", "yaw_rate", "height", "roll")
        }
        self.latest_feedback: Feedback | None = None
        """The most recent feedback packet, or None before the first."""
        self.latest_feedback_time: float | None = None
        """:meth:`Link.clock` time at which :attr:`latest_feedback` was received."""
        self.latest_feedback_frame: Frame | None = None
        """The frame :attr:`latest_feedback` was decoded from (``.encode()`` gives its bytes)."""

    @classmethod
    def open(cls, port: str, baudrate: int = DEFAULT_BAUDRATE, **kwargs: Any) -> Rider:
        """A client over a serial port or pyserial URL (see :class:`~xgo_gym.link.SerialLink`)."""
        from xgo_gym.link.serial_link import SerialLink

        return cls(SerialLink(port, baudrate), **kwargs)

    # ------------------------------------------------------------------ writing

    def write(self, key: int | str, value: Any) -> None:
        """Write one register by name or address, after encoding ``value`` with its codec.

        Registers that can harm the robot (calibration, firmware update, Bluetooth name) are
        refused here: use their dedicated methods.
        """
        reg = register(key)
        if reg.explicit_only:
            raise RegisterError(
                f"register 0x{reg.address:02X} ({reg.name}) is only written by its dedicated method"
            )
        if reg.name in self._setpoint_frames:
            self._set_point(reg.name, value)  # the safety caps hold for generic writes too
        else:
            self._write(reg, value)

    def _write(self, reg: Register, value: Any) -> None:
        self.write_raw(reg.address, reg.encode(value))

    def write_raw(self, addr: int, data: bytes) -> None:
        """Send a write frame of raw bytes (no register checks: for experiments)."""
        self.link.write(encode_write(addr, data, self.write_type))
        self.counters.writes += 1

    def _set_point(self, name: str, value: float) -> None:
        codec = BY_NAME[name].codec
        limit = self.limits.get(name)
        if limit is not None and abs(value) > limit:  # NaN falls through to the codec's own error
            raise ProtocolError(
                f"{name} set-point {value:g} {codec.unit} is beyond the client's safety cap of {limit:g} "
                f"{codec.unit} (Rider({name}_limit=...) raises it, up to {codec.maximum:g})"
            )
        self.link.write(self._setpoint_frames[name][codec.to_byte(value)])
        self.counters.writes += 1

    def set_speed(self, speed: float) -> None:
        """Forward speed set-point in m/s (-1.5..1.5, forward positive)."""
        self._set_point("speed", speed)

    def set_yaw_rate(self, yaw_rate: float) -> None:
        """Yaw-rate set-point in rad/s (-2*pi..2*pi, left/counter-clockwise positive)."""
        self._set_point("yaw_rate", yaw_rate)

    def set_height(self, height: float) -> None:
        """Body height set-point in m (0.060..0.120, the vendor's nominal scale)."""
        self._set_point("height", height)

    def set_roll(self, roll: float) -> None:
        """Body roll set-point in rad (-17..17 deg)."""
        self._set_point("roll", roll)

    def stop(self) -> None:
        """Neutral speed and yaw rate: the robot stands still, balancing."""
        self.write_raw(BY_NAME["speed"].address, b"\x80")
        self.write_raw(BY_NAME["yaw_rate"].address, b"\x80")

    def action(self, action_id: int) -> None:
        """Run a built-in action: 1-6, or 255 for the default posture."""
        self._write(BY_NAME["action"], action_id)

    def default_posture(self) -> None:
        """Action 255: the default posture; also stands a fallen robot up."""
        self.action(DEFAULT_POSTURE)

    def set_led(self, index: int, color: tuple[int, int, int]) -> None:
        """Colour of LED ``index`` (1-4) as (r, g, b) in 0..255; (0, 0, 0) is off."""
        if isinstance(index, bool) or index not in (1, 2, 3, 4):
            raise RegisterError(f"LED index must be 1, 2, 3 or 4, got {index!r}")
        self._write(register(LED_ADDRESSES[index - 1]), color)

    def set_origin(self) -> None:
        """Make the current heading 0 and zero the odometer."""
        self._write(BY_NAME["set_origin"], 1)

    def set_heading_hold(self, enabled: bool) -> None:
        """Switch the firmware's heading-hold loop (on at power-up)."""
        self._write(BY_NAME["heading_hold"], enabled)

    def set_roll_balance(self, enabled: bool) -> None:
        """Switch the self-stabilizing roll mode (legs keep the body level)."""
        self._write(BY_NAME["roll_balance"], enabled)

    def set_periodic_roll(self, level: int) -> None:
        """Rock the body about x: 0 stops, 1-255 slowest to fastest."""
        self._write(BY_NAME["periodic_roll"], level)

    def set_periodic_height(self, level: int) -> None:
        """Bob the body up and down: 0 stops, 1-255 slowest to fastest."""
        self._write(BY_NAME["periodic_height"], level)

    def set_feedback(self, enabled: bool) -> None:
        """Switch the board's automatic 50 Hz feedback stream."""
        self._write(BY_NAME["feedback"], enabled)

    def set_performance_mode(self, mode: int) -> None:
        """0 normal control, 1 or 2 cycle through the built-in motions."""
        self._write(BY_NAME["performance_mode"], mode)

    # Explicit calls: each writes a register that nothing else may write.

    def calibrate(self, start: bool) -> None:
        """Enter (``True``) or leave and store (``False``) servo calibration mode.

        While calibrating, the leg servos' zero positions are set by hand; leaving stores them.
        """
        if start not in (True, False):
            raise RegisterError(f"calibrate() takes True (enter) or False (exit), got {start!r}")
        self._write(BY_NAME["calibration"], start)

    def set_bluetooth_name(self, name: str) -> None:
        """Rename the robot's Bluetooth device (1-20 English letters and digits)."""
        self._write(BY_NAME["bluetooth_name"], name)

    def enter_firmware_update(self, *, confirm: bool = False, timeout: float = 10.0) -> None:
        """Put the board into firmware-update mode and wait for its acknowledgement.

        After this the board expects a firmware binary at 350000 baud; streaming one is outside
        this project. Requires ``confirm=True`` because a board left in this mode does not balance.
        """
        if confirm is not True:
            raise RegisterError("enter_firmware_update() needs confirm=True: the robot stops balancing")
        self._write(BY_NAME["firmware_update"], 1)
        deadline = self.link.clock() + timeout
        while True:
            remaining = deadline - self.link.clock()
            if remaining <= 0:
                raise ReadTimeoutError(f"no firmware-update acknowledgement within {timeout:g} s")
            for frame in self._receive(remaining):
                if frame.payload[:1] == bytes((FIRMWARE_UPDATE_ACK,)):
                    return

    # ------------------------------------------------------------------ reading

    def read(self, key: int | str) -> Any:
        """Read and decode one readable register by name or address.

        Raises:
            RegisterError: the register is unknown or write-only.
            ReadTimeoutError: no valid reply after ``1 + read_retries`` attempts.
        """
        reg = register(key)
        if reg.access is not Access.READ:
            raise RegisterError(f"register 0x{reg.address:02X} ({reg.name}) is write-only")
        return reg.decode(self.read_raw(reg.address, reg.size))

    def read_raw(self, addr: int, count: int) -> bytes:
        """Request ``count`` bytes from ``addr`` and return the reply's payload."""
        request = encode_read_request(addr, count)
        timeout = self.link.reply_timeout(len(request), count + OVERHEAD)
        self.counters.reads += 1
        attempts = 1 + self.read_retries
        for attempt in range(attempts):
            if attempt:
                self.counters.read_retries += 1
            self.link.write(request)
            deadline = self.link.clock() + timeout
            while (remaining := deadline - self.link.clock()) > 0:
                for frame in self._receive(remaining):
                    if (
                        frame.type == FrameType.READ_REPLY
                        and frame.addr == addr
                        and len(frame.payload) == count
                    ):
                        return frame.payload
                    self.counters.unexpected_frames += 1
        self.counters.read_failures += 1
        raise ReadTimeoutError(
            f"no valid reply to a read of {count} bytes at 0x{addr:02X} after {attempts} "
            f"attempts of {timeout * 1e3:.0f} ms (parser: {self.parser.counters.as_dict()})"
        )

    def read_battery(self) -> int:
        """Battery level in percent."""
        return self.read("battery")

    def read_status(self) -> int:
        """Working status byte (see :class:`~xgo_gym.protocol.registers.RiderStatus`)."""
        return self.read("status")

    def read_firmware(self) -> str:
        """Firmware version string, e.g. ``'R-1.2.3'``."""
        return self.read("firmware")

    def read_attitude(self) -> tuple[float, float, float]:
        """Roll, pitch and yaw in rad (three float reads)."""
        return (self.read("roll_angle"), self.read("pitch_angle"), self.read("yaw_angle"))

    def read_imu(self) -> tuple[float, ...]:
        """Accelerometer xyz (m/s^2) then gyroscope xyz (rad/s)."""
        return self.read("imu")

    def read_feedback_polled(self) -> Feedback:
        """A :class:`Feedback` built from documented read registers only.

        Fields no documented register holds (legs, wheels, odometer) are NaN. Costs six round
        trips, about 12 ms at 115200 baud.
        """
        return feedback_from_registers({name: self.read(name) for name in POLLED_REGISTERS})

    # ------------------------------------------------------------------ feedback stream

    def next_feedback(self, timeout: float = 2.5 * FEEDBACK_PERIOD) -> Feedback | None:
        """Wait for the next streamed feedback packet; ``None`` if none arrives in ``timeout``."""
        deadline = self.link.clock() + timeout
        seen = self.counters.feedback_frames
        while self.counters.feedback_frames == seen:
            remaining = deadline - self.link.clock()
            if remaining <= 0:
                return None
            for _ in self._receive(remaining):
                self.counters.unexpected_frames += 1
        return self.latest_feedback

    def poll(self) -> None:
        """Take in whatever bytes have arrived, without waiting (updates :attr:`latest_feedback`)."""
        for _ in self._receive(0.0):
            self.counters.unexpected_frames += 1

    def _receive(self, timeout: float) -> list[Frame]:
        """Read once from the link; keep feedback, return every other frame."""
        others = []
        for frame in self.parser.feed(self.link.read(timeout)):
            if self.layout.matches(frame.type, frame.addr, frame.payload):
                self.latest_feedback = self.layout.decode(frame.payload)
                self.latest_feedback_time = self.link.clock()
                self.latest_feedback_frame = frame
                self.counters.feedback_frames += 1
            else:
                others.append(frame)
        return others

    # ------------------------------------------------------------------ lifetime

    def link_counters(self) -> dict[str, int]:
        """Parser and client counters in one flat dict."""
        return {**self.parser.counters.as_dict(), **self.counters.as_dict()}

    def close(self) -> None:
        """Close the link (sends nothing; use the context manager to stop first)."""
        self.link.close()

    def __enter__(self) -> Rider:
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        try:
            if self.link.is_open:
                self.stop()
        except LinkError:
            if exc_type is None:
                raise
            # The link failed, and that failure is already on its way up: do not mask it.
        finally:
            self.close()
