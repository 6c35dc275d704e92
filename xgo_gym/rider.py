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
import numbers
import warnings
from collections import Counter
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from xgo_gym.counters import Counters
from xgo_gym.errors import (
    FeedbackError,
    FeedbackFallbackWarning,
    FeedbackRateWarning,
    LinkError,
    ProtocolError,
    ReadTimeoutError,
    RegisterError,
    WriteTypeWarning,
)
from xgo_gym.link.base import DEFAULT_BAUDRATE, Link
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.feedback import (
    POLLED_REGISTERS,
    Feedback,
    PlausibilityCheck,
    feedback_from_registers,
    fill_from_registers,
    registers_for,
)
from xgo_gym.protocol.frames import (
    OVERHEAD,
    WRITE_TYPES,
    Frame,
    FrameType,
    encode_read_request,
    encode_write,
    other_write_type,
)
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
from xgo_gym.protocol.registers import (
    BY_NAME,
    DEFAULT_POSTURE,
    FIRMWARE_UPDATE_ACK,
    LED_ADDRESSES,
    MAX_SPEED,
    MAX_YAW_RATE,
    Access,
    Register,
    RiderMode,
)

#: One control step: the client delivers a feedback packet every 20 ms, as the board streams
#: them (a faster stream is paced down to it: see :meth:`Rider.next_feedback`).
FEEDBACK_PERIOD = 0.02
#: How early a stream packet may arrive and still be the next step's, s.
PACING_TOLERANCE = FEEDBACK_PERIOD / 4
#: Default safety caps of the client, below the protocol's 1.5 m/s and 360 deg/s.
SPEED_LIMIT = 1.0
YAW_RATE_LIMIT = math.pi
_NEUTRAL = bytes((NEUTRAL_BYTE,))
#: Where feedback comes from: the 0x08 stream, polled documented registers, or whichever works.
FEEDBACK_SOURCES = ("stream", "polled", "auto")
#: How long ``auto`` (and a stream start) waits for frames that match the profile's layout, s.
STREAM_DETECT_TIME = 0.3
#: Bytes in no frame, after 0x08 = 1, that tell a stream framed otherwise from line noise (a
#: 50 Hz stream of 10-byte frames sends 150 in :data:`STREAM_DETECT_TIME`).
UNFRAMED_STREAM_BYTES = 100


@dataclass
class FeedbackStart:
    """How :meth:`Rider.start_feedback` resolved the feedback source, and what it saw."""

    source: str
    """``"stream"`` or ``"polled"``."""
    reason: str
    completed_by: tuple[str, ...] = ()
    """Registers polled after each stream frame for fields the stream lacks."""
    seen: dict[str, float] = field(default_factory=dict)
    """Frames that arrived while waiting for the stream: ``"TYPE 0x12 ADDR 0x08 LEN 66"`` -> per s."""


@dataclass(slots=True)
class RiderCounters(Counters):
    """What the client has done and seen on its link."""

    writes: int = 0
    reads: int = 0
    read_retries: int = 0
    read_failures: int = 0
    feedback_frames: int = 0
    implausible_feedback: int = 0
    """Packets that passed the checksum but held values no robot can report (dropped)."""
    unexpected_frames: int = 0
    """Valid frames that were neither feedback nor the reply being waited for."""


class Rider:
    """A host-side client of the Rider's driver board.

    Args:
        link: the byte link (serial port or virtual Rider). The client owns it: :meth:`close`
            closes it.
        profile: the robot's profile (a :class:`RobotProfile`, a JSON path or plain data; default
            the shipped one): stream layout, set-point signs, IMU units.
        read_retries: extra attempts after a read gets no valid reply.
        write_type: TYPE byte of writes, 0x00 (documented) or 0x01 (the vendor's Rider library);
            default the first of the profile's ``write_types``.
        speed_limit: largest forward speed the client will send, m/s (protocol: 1.5).
        yaw_rate_limit: largest yaw rate the client will send, rad/s (protocol: 2 pi).
    """

    def __init__(
        self,
        link: Link,
        *,
        profile: RobotProfile | str | Path | dict | None = None,
        read_retries: int = 2,
        write_type: int | None = None,
        speed_limit: float = SPEED_LIMIT,
        yaw_rate_limit: float = YAW_RATE_LIMIT,
    ) -> None:
        if not (_is_number(speed_limit) and _is_number(yaw_rate_limit)) or (
            not 0.0 <= speed_limit <= MAX_SPEED or not 0.0 <= yaw_rate_limit <= MAX_YAW_RATE
        ):
            raise ProtocolError(
                f"safety caps must be within the protocol's limits ({MAX_SPEED} m/s, "
                f"{MAX_YAW_RATE:.3f} rad/s), got {speed_limit!r} and {yaw_rate_limit!r}"
            )
        self.limits = {"speed": speed_limit, "yaw_rate": yaw_rate_limit}
        if write_type is not None and write_type not in WRITE_TYPES:
            raise ProtocolError(f"write_type must be 0x00 or 0x01, got {write_type!r}")
        if not isinstance(read_retries, int) or read_retries < 0:
            raise ValueError(f"read_retries must be a non-negative integer, got {read_retries!r}")
        self.link = link
        self.profile = resolve_profile(profile)
        self.registers = self.profile.registers
        self.layout = self.profile.stream
        """The stream layout of the profile (``None``: the robot streams nothing)."""
        self.read_retries = read_retries
        self.parser = FrameParser(bare_payload_size=self.layout.bare_payload_size if self.layout else None)
        self.counters = RiderCounters()
        self.use_write_type(self.profile.write_types[0] if write_type is None else write_type)
        self.latest_feedback: Feedback | None = None
        """The most recent feedback packet, or None before the first."""
        self.latest_feedback_time: float | None = None
        """:meth:`Link.clock` time at which :attr:`latest_feedback` was received."""
        self.latest_feedback_frame: Frame | None = None
        """The stream frame :attr:`latest_feedback` was decoded from (None when polled)."""
        self._feedback_bytes: bytes | None = None
        self.frame_listener: Callable[[Frame, float], None] | None = None
        """Called with every valid frame received and its :meth:`Link.clock` time (probe, logs)."""
        self.byte_listener: Callable[[bytes], None] | None = None
        """Called with every chunk of bytes read, valid or not (the probe, finding a framing)."""
        self.feedback_source: str | None = None
        """``"stream"`` or ``"polled"`` after :meth:`start_feedback`; ``None`` before."""
        self._completion: tuple[str, ...] = ()
        self._polled_also: tuple[str, ...] = ()
        self.plausibility = PlausibilityCheck(self.profile.streamed_fields)
        """Drops decoded feedback that no robot could report (see :class:`PlausibilityCheck`)."""
        self._span_reads: bool | None = None
        self._last_poll_start = -math.inf
        self._step_due: float | None = None
        self._reply_log: list[bytes] | None = None

    @classmethod
    def open(cls, port: str, baudrate: int = DEFAULT_BAUDRATE, **kwargs: Any) -> Rider:
        """A client over a serial port or pyserial URL (see :class:`~xgo_gym.link.SerialLink`)."""
        from xgo_gym.link.serial_link import SerialLink

        return cls(SerialLink(port, baudrate), **kwargs)

    # ------------------------------------------------------------------ writing

    def register(self, key: int | str) -> Register:
        """This robot's register by name or address; raises :class:`RegisterError` if unknown."""
        table = self.registers if isinstance(key, str) else self.profile.registers_by_address
        try:
            return table[key]
        except (KeyError, TypeError):
            shown = f"0x{key:02X}" if isinstance(key, int) and not isinstance(key, bool) else repr(key)
            raise RegisterError(f"unknown register {shown}") from None

    def write(self, key: int | str, value: Any) -> None:
        """Write one register by name or address, after encoding ``value`` with its codec.

        Registers that can harm the robot (calibration, firmware update, Bluetooth name) are
        refused here: use their dedicated methods.
        """
        reg = self.register(key)
        if reg.explicit_only:
            raise RegisterError(
                f"register 0x{reg.address:02X} ({reg.name}) is only written by its dedicated method"
            )
        if reg.name in self._setpoint_frames:
            self._set_point(reg.name, value)  # the safety caps hold for generic writes too
        else:
            self._write(reg, value)

    def take_bare_frames(self, payload_size: int) -> None:
        """Parse bare frames of ``payload_size`` bytes from now on (``55 00 | payload | 00 AA``,
        :data:`~xgo_gym.protocol.frames.BARE`), besides framed ones: for the probe, which finds
        how a stream is framed before it knows its layout."""
        counters = self.parser.counters
        self.parser = FrameParser(bare_payload_size=payload_size)
        self.parser.counters = counters

    def use_write_type(self, write_type: int) -> None:
        """Send every write from now on with TYPE ``write_type`` (0x00 or 0x01)."""
        self.write_type = int(write_type)
        # Every frame a one-byte set-point write can be, built once: writes are the hot path.
        self._setpoint_frames = {
            name: tuple(encode_write(BY_NAME[name].address, bytes((b,)), self.write_type) for b in range(256))
            for name in ("speed", "yaw_rate", "height", "roll")
        }

    def _write(self, reg: Register, value: Any) -> None:
        self.write_raw(reg.address, reg.encode(value))

    def write_raw(self, addr: int, data: bytes) -> None:
        """Send a write frame of raw bytes (no register checks: for experiments)."""
        self.link.write(encode_write(addr, data, self.write_type))
        self.counters.writes += 1

    def _set_point(self, name: str, value: float) -> None:
        codec = self.registers[name].codec
        if not _is_number(value):  # True would be 1.0 m/s, "0.2" a TypeError deep in the codec
            raise ProtocolError(f"{name} set-point must be a real number, got {value!r}")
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
        self.write_raw(BY_NAME["speed"].address, _NEUTRAL)
        self.write_raw(BY_NAME["yaw_rate"].address, _NEUTRAL)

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
        self._write(self.register(LED_ADDRESSES[index - 1]), color)

    def set_origin(self) -> None:
        """Make the current heading 0 and zero the odometer."""
        self._write(BY_NAME["set_origin"], 1)
        self.plausibility.reset()  # yaw and odometer step to zero: not a corruption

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
        reg = self.register(key)
        if reg.access is not Access.READ:
            raise RegisterError(f"register 0x{reg.address:02X} ({reg.name}) is write-only")
        return reg.decode(self.read_raw(reg.address, reg.size))

    def read_raw(
        self, addr: int, count: int, *, retries: int | None = None, also_accept: int | None = None
    ) -> bytes:
        """Request ``count`` bytes from ``addr`` and return the reply's payload.

        ``also_accept`` is a second reply length taken as an answer (a board that answers a
        spanning read with the first register only); ``retries`` overrides :attr:`read_retries`.
        """
        request = encode_read_request(addr, count)
        timeout = self.link.reply_timeout(len(request), count + OVERHEAD)
        self.counters.reads += 1
        attempts = 1 + (self.read_retries if retries is None else retries)
        lengths = (count, also_accept)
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
                        and len(frame.payload) in lengths
                    ):
                        if self._reply_log is not None:
                            self._reply_log.append(frame.encode())
                        return frame.payload
                    self.counters.unexpected_frames += 1
        self.counters.read_failures += 1
        raise ReadTimeoutError(
            f"no valid reply to a read of {count} bytes at 0x{addr:02X} after {attempts} "
            f"attempts of {timeout * 1e3:.0f} ms (parser: {self.parser.counters.as_dict()})"
        )

    def read_many(self, names: tuple[str, ...] | list[str], *, retries: int | None = None) -> dict[str, Any]:
        """Read and decode several readable registers with as few round trips as the board allows
        (see :meth:`read_many_raw`)."""
        raw = self.read_many_raw(names, retries=retries)
        return {name: self.registers[name].decode(data) for name, data in raw.items()}

    def read_many_raw(
        self, names: tuple[str, ...] | list[str], *, retries: int | None = None
    ) -> dict[str, bytes]:
        """Several readable registers' bytes, with as few round trips as the board allows.

        Registers at adjacent addresses are read in one request that spans them, as the vendor
        document describes reads ("continuously read data starting from the first address"). A
        board that answers such a read with the first register only is remembered, and from then
        on each register is read on its own.
        """
        regs = sorted((self.register(name) for name in names), key=lambda r: r.address)
        for reg in regs:
            if reg.access is not Access.READ:
                raise RegisterError(f"register 0x{reg.address:02X} ({reg.name}) is write-only")
        values: dict[str, bytes] = {}
        for group in _adjacent_groups(regs):
            if len(group) == 1 or self._span_reads is False:
                for reg in group:
                    values[reg.name] = self.read_raw(reg.address, reg.size, retries=retries)
                continue
            total = sum(reg.size for reg in group)
            payload = self.read_raw(group[0].address, total, retries=retries, also_accept=group[0].size)
            if len(payload) == total:
                self._span_reads = True
                values.update(self.profile.split_reply(group[0].address, payload))
            else:
                self._span_reads = False
                values[group[0].name] = payload
                for reg in group[1:]:
                    values[reg.name] = self.read_raw(reg.address, reg.size, retries=retries)
        return values

    @property
    def latest_feedback_bytes(self) -> bytes:
        """Every frame :attr:`latest_feedback` was built from, as wire bytes (the stream frame and
        the read replies that completed it, or the replies of a poll)."""
        if self._feedback_bytes is not None:
            return self._feedback_bytes
        return self.latest_feedback_frame.encode() if self.latest_feedback_frame is not None else b""

    @property
    def span_reads(self) -> bool | None:
        """Whether the board answers reads that span adjacent registers (None: not tried yet)."""
        return self._span_reads

    def read_battery(self) -> int:
        """Battery level in percent."""
        return self.read("battery")

    def read_status(self) -> int:
        """Working status byte (see :class:`~xgo_gym.protocol.registers.RiderStatus`)."""
        return self.read("status")

    def wait_for_balancing(
        self, timeout: float, wait_out: tuple[int, ...] = (RiderMode.WAITING_UPRIGHT,)
    ) -> int:
        """Read the mode (0x02) every 0.1 s of link time while it is one of ``wait_out`` (the stock
        start, 253, by default), for at most ``timeout`` s; returns the last mode read (1 once the
        robot balances). Stream feedback keeps arriving meanwhile."""
        deadline = self.link.clock() + timeout
        while True:
            mode = self.read_status()
            if mode not in wait_out or self.link.clock() >= deadline:
                return mode
            self.wait(min(0.1, max(0.0, deadline - self.link.clock())))

    def read_firmware(self) -> str:
        """Firmware version string, e.g. ``'R-1.2.3'``."""
        return self.read("firmware")

    def read_attitude(self) -> tuple[float, float, float]:
        """Roll, pitch and yaw in rad (three float reads)."""
        return (self.read("roll_angle"), self.read("pitch_angle"), self.read("yaw_angle"))

    def read_imu(self) -> tuple[float, ...]:
        """Accelerometer xyz (m/s^2) then gyroscope xyz (rad/s)."""
        return self.read("imu")

    def read_feedback_polled(self, *, retries: int | None = None, also: tuple[str, ...] = ()) -> Feedback:
        """A :class:`Feedback` built from documented read registers only.

        Fields no documented register holds (legs, wheels, odometer) are NaN. Two round trips on a
        board that answers spanning reads (0x01-0x02 and 0x62-0x65, 72 bytes, about 6 ms of line
        time at 115200 baud), six otherwise.
        """
        names = POLLED_REGISTERS + tuple(r for r in registers_for(also) if r not in POLLED_REGISTERS)
        if self.profile.imu_order == "accel_attitude":  # 0x65 holds the attitude: one read, not four
            names = tuple(n for n in names if n not in ("roll_angle", "pitch_angle", "yaw_angle"))
        return feedback_from_registers(self.read_many(names, retries=retries), self.profile.imu_order)

    # ------------------------------------------------------------------ feedback

    def start_feedback(
        self, source: str = "stream", wait: float = STREAM_DETECT_TIME, also: tuple[str, ...] = ()
    ) -> FeedbackStart:
        """Choose and start the feedback source; :meth:`next_feedback` then delivers from it.

        * ``"stream"``: switch the 0x08 stream on and wait up to ``wait`` s for a frame of the
          profile's layout. Fields the layout lacks but a documented register holds are read
          after every stream frame (:attr:`FeedbackStart.completed_by`), and so are the fields
          ``also`` names that the stream lacks (the stock odometry of 0x0B, say).
        * ``"polled"``: switch the stream off and read the documented registers every 20 ms.
        * ``"auto"``: the stream if frames of the profile's layout arrive within ``wait``, else
          polled, with one :class:`FeedbackFallbackWarning` that says what arrived instead.

        Raises:
            FeedbackError: nothing usable arrives; the message tells "no bytes at all" (port,
                power, baud) from "bytes but no valid frame" (the baud rate) from "frames that
                match no layout" (run ``xgo-gym probe``) from "replies to reads but no stream"
                (use ``feedback="polled"``).
        """
        if source not in FEEDBACK_SOURCES:
            raise FeedbackError(
                f"feedback source must be one of {', '.join(FEEDBACK_SOURCES)}; got {source!r}"
            )
        self.feedback_source = None
        self.plausibility = PlausibilityCheck(self.profile.streamed_fields)
        if source in ("stream", "auto") and self.layout is not None:
            discarded = self.parser.counters.bytes_discarded
            seen = self._start_stream(wait)
            if self.feedback_source == "stream":
                missing = (self.profile.documented_fields | set(also)) - self.profile.streamed_fields
                self._completion = registers_for(missing)
                self._step_due = self.latest_feedback_time + FEEDBACK_PERIOD
                self._warn_if_slow()
                return FeedbackStart(
                    "stream", "frames of the profile's layout arrive", self._completion, seen
                )
            self.set_feedback(False)
            answers = self.answers_reads()
            reason = self._diagnose(seen, answers, self.parser.counters.bytes_discarded - discarded)
            if source == "stream" or not answers:
                raise FeedbackError(reason)
            warnings.warn(
                f"feedback='auto' falls back to polling: {reason}", FeedbackFallbackWarning, stacklevel=2
            )
            return self._start_polling(reason, seen, also)
        if source == "stream":
            raise FeedbackError(
                "the robot profile says this robot streams nothing (\"stream\": null): use feedback='polled'"
            )
        self.set_feedback(False)
        if not self.answers_reads():
            raise FeedbackError(self._diagnose({}, answers_reads=False))
        reason = "the profile declares no stream" if source == "auto" else "polled feedback was asked for"
        return self._start_polling(reason, {}, also)

    def _start_polling(
        self, reason: str, seen: dict[str, float], also: tuple[str, ...] = ()
    ) -> FeedbackStart:
        self.feedback_source = "polled"
        self._polled_also = tuple(also)
        self.plausibility = PlausibilityCheck(self.profile.documented_fields | set(also))
        self._completion = ()
        self._last_poll_start = -math.inf
        return FeedbackStart("polled", reason, (), seen)

    def _start_stream(self, wait: float) -> dict[str, float]:
        """:meth:`_wait_for_stream`; if nothing at all arrives, the same with the other write TYPE,
        kept only if the robot obeys it (:meth:`obeys_write_type`): a robot whose firmware takes
        only one of the two TYPEs must not stay deaf to every write of an unprobed profile."""
        seen = self._wait_for_stream(wait)
        if self.feedback_source == "stream" or seen or not self.answers_reads(retries=0):
            return seen
        original = self.write_type
        other = other_write_type(original)
        self.use_write_type(other)
        seen = self._wait_for_stream(wait)
        if self.feedback_source != "stream" or not self.obeys_write_type(other, wait):
            # Silent either way, or a stream that was only slow to follow the first TYPE's switch.
            self.use_write_type(original)
            return seen
        warnings.warn(
            f"the robot started its stream only when 0x08 = 1 was written as TYPE 0x{other:02X}, not "
            f'0x{original:02X}: every write now goes as TYPE 0x{other:02X} (put "write_types": '
            f"[{other}] in the robot profile; xgo-gym probe writes it)",
            WriteTypeWarning,
            stacklevel=3,
        )
        return seen

    def obeys_write_type(
        self,
        write_type: int,
        wait: float = STREAM_DETECT_TIME,
        is_stream_frame: Callable[[Frame], bool] | None = None,
    ) -> bool:
        """Whether the robot obeys writes of TYPE ``write_type``, tested on its running stream: the
        stream is switched off with that TYPE (it must fall silent within ``wait`` s) and on again
        (a frame must arrive within ``wait``). The stream runs afterwards either way, and the
        client's own :attr:`write_type` is unchanged. ``is_stream_frame`` tells the stream's
        frames (default: those of the profile's layout; the probe, which has no layout yet,
        passes its own)."""
        if is_stream_frame is None:
            layout = self.layout
            if layout is None:
                raise FeedbackError("the write test needs a stream, and the robot profile declares none")

            def is_stream_frame(frame: Frame) -> bool:
                return layout.matches(frame.type, frame.addr, frame.payload)

        arrived = 0
        listener = self.frame_listener

        def count(frame: Frame, t: float) -> None:
            nonlocal arrived
            arrived += is_stream_frame(frame)
            if listener is not None:
                listener(frame, t)

        kept = self.write_type
        self.use_write_type(write_type)
        self.frame_listener = count
        try:
            self.set_feedback(False)
            self.wait(wait)  # frames already on their way, and the firmware's own latency
            before = arrived
            self.wait(wait)
            if arrived != before:
                return False
            self.set_feedback(True)
            deadline = self.link.clock() + wait
            while arrived == before and (remaining := deadline - self.link.clock()) > 0:
                self._take_in(remaining)
            return arrived != before
        finally:
            self.frame_listener = listener
            self.use_write_type(kept)

    def _wait_for_stream(self, wait: float) -> dict[str, float]:
        """Switch the stream on, wait for a frame of the layout; the frames that came instead."""
        self.set_feedback(True)
        arrived, others = self._await_feedback_frame(wait)
        if arrived:
            self.feedback_source = "stream"
        return others

    def _await_feedback_frame(self, wait: float) -> tuple[bool, dict[str, float]]:
        """Whether a frame of the layout arrives within ``wait`` s, and the rate of every other
        kind of frame that came meanwhile."""
        others: Counter[str] = Counter()
        started = self.link.clock()
        before = self.counters.feedback_frames
        deadline = started + wait
        while self.counters.feedback_frames == before:
            remaining = deadline - self.link.clock()
            if remaining <= 0:
                break
            for frame in self._receive(remaining):
                self.counters.unexpected_frames += 1
                others[
                    f"TYPE 0x{frame.type:02X} ADDR 0x{frame.addr:02X} LEN {len(frame.payload) + OVERHEAD}"
                ] += 1
        elapsed = max(self.link.clock() - started, 1e-9)
        return self.counters.feedback_frames > before, {key: n / elapsed for key, n in others.items()}

    def answers_reads(self, retries: int | None = None) -> bool:
        """Whether the robot answers a read (of its status); ``retries`` overrides
        :attr:`read_retries`."""
        status = self.register("status")
        try:
            status.decode(self.read_raw(status.address, status.size, retries=retries))
        except ReadTimeoutError:
            return False
        return True

    def _diagnose(self, seen: dict[str, float], answers_reads: bool, unframed_bytes: int = 0) -> str:
        expected = self.layout.describe_frames() if self.layout is not None else "none"
        if seen:
            arrived = ", ".join(f"{key} at {rate:.0f}/s" for key, rate in sorted(seen.items()))
            return (
                f"frames arrive that match no layout of the robot profile ({arrived}; the profile "
                f"expects {expected}): run `xgo-gym probe --port PORT --out robot.json` and pass that profile"
            )
        if answers_reads and unframed_bytes >= UNFRAMED_STREAM_BYTES:
            return (
                f"the robot replies to reads, but after 0x08 = 1 {unframed_bytes} bytes arrived that form no "
                f"frame the profile expects ({expected}): its stream is framed otherwise (bare frames, say): "
                "run `xgo-gym probe --port PORT --out robot.json` and pass that profile, or use feedback='polled'"
            )
        if answers_reads:
            return (
                "the robot replies to reads but sends no stream after 0x08 = 1: use feedback='polled' "
                "(or feedback='auto')"
            )
        return self.silence_diagnosis()

    def silence_diagnosis(self) -> str:
        """Why nothing usable has come from the robot: no bytes at all (port, power, baud rate), or
        bytes that form no valid frame (most likely a baud rate other than the robot's)."""
        counters = self.parser.counters
        baud = getattr(self.link, "baudrate", DEFAULT_BAUDRATE)
        if counters.bytes_fed and not counters.frames_ok:
            return (
                f"{counters.bytes_fed} bytes arrived from the robot but not one valid frame among them: "
                f"the line probably runs at another baud rate than this port's {baud} (the Rider's "
                f"default is {DEFAULT_BAUDRATE}; try the robot's with --baud / baudrate=), or another "
                "device is on this port"
            )
        rate = (
            str(baud)
            if baud == DEFAULT_BAUDRATE
            else f"this port's {baud}; the Rider's default is {DEFAULT_BAUDRATE}"
        )
        return f"no bytes at all from the robot: check the port, the power switch and the baud rate ({rate})"

    @property
    def packet_period(self) -> float:
        """The time between two feedback packets, s: a step (20 ms), or the stream's own period
        where it streams more slowly (a stock robot's 47 a second)."""
        layout = self.layout
        if layout is None or self.feedback_source == "polled":
            return FEEDBACK_PERIOD
        return max(FEEDBACK_PERIOD, 1.0 / layout.rate_hz)

    def next_feedback(self, timeout: float | None = None) -> Feedback | None:
        """The next feedback packet from the started source; ``None`` if none arrives in ``timeout``.

        Streamed: waits for the next step's frame (and reads the registers that complete it). The
        steps keep a 20 ms grid: a frame that arrives more than :data:`PACING_TOLERANCE` before
        its step's time is passed over for a later one, so that a robot streaming faster than 50 Hz
        still gives a packet every 20 ms (the newest), as on the robots a policy trained on; a
        frame late by more than a step moves the grid to it. At 50 Hz every frame is a step's.
        Polled: waits until 20 ms after the previous poll began, then reads the documented
        registers. Before :meth:`start_feedback`, it waits for a stream frame of the profile's
        layout. ``timeout`` defaults to two and a half :attr:`packet_period`.
        """
        if timeout is None:
            timeout = 2.5 * self.packet_period
        if self.feedback_source == "polled":
            return self._next_polled(timeout)
        deadline = self.link.clock() + timeout
        while True:
            seen = self.counters.feedback_frames
            while self.counters.feedback_frames == seen:
                remaining = deadline - self.link.clock()
                if remaining <= 0:
                    return None
                self._take_in(remaining)
            if self._is_due(self.latest_feedback_time):
                break
        if self._completion:
            with self._logging_replies(self.latest_feedback_frame.encode()) as replies:
                try:
                    completion = self.read_many(self._completion, retries=0)
                except ReadTimeoutError:
                    return None
            fill_from_registers(self.latest_feedback, completion, self.profile.imu_order)
            self._feedback_bytes = b"".join(replies)
        return self.latest_feedback

    def _is_due(self, arrival: float) -> bool:
        """Whether a stream frame received at ``arrival`` is the next step's (and if so, the grid
        moves on a step)."""
        due = self._step_due
        # On a clock that runs forward a frame is never more than a step early: earlier still, the
        # clock was set back (a simulated board's reset). That frame, or one late by more than a
        # step, starts the grid again.
        on_grid = (
            due is not None and due - FEEDBACK_PERIOD - PACING_TOLERANCE <= arrival <= due + FEEDBACK_PERIOD
        )
        if on_grid and arrival < due - PACING_TOLERANCE:
            return False
        self._step_due = (due if on_grid else arrival) + FEEDBACK_PERIOD
        return True

    def _warn_if_slow(self) -> None:
        rate = self.layout.rate_hz
        if rate < 0.9 / FEEDBACK_PERIOD:
            warnings.warn(
                f"the robot profile says this robot streams {rate:g} frames per second, fewer than the "
                f"{1 / FEEDBACK_PERIOD:g} a step of {FEEDBACK_PERIOD * 1000:g} ms needs: each step waits "
                "for a frame, so a policy runs slower here than it was trained to (or use feedback='polled')",
                FeedbackRateWarning,
                stacklevel=3,
            )

    def _next_polled(self, timeout: float) -> Feedback | None:
        link = self.link
        self.wait(self._last_poll_start + FEEDBACK_PERIOD - link.clock())
        self._last_poll_start = link.clock()
        with self._logging_replies() as replies:
            try:
                feedback = self.read_feedback_polled(retries=0, also=self._polled_also)
            except ReadTimeoutError:
                return None
        if not self.plausibility.accept(feedback, link.clock()):
            self.counters.implausible_feedback += 1
            return None
        self._feedback_bytes = b"".join(replies)
        self.latest_feedback = feedback
        self.latest_feedback_time = link.clock()
        self.latest_feedback_frame = None
        self.counters.feedback_frames += 1
        return feedback

    @contextmanager
    def _logging_replies(self, first: bytes = b""):
        """Within the block, the read replies received are logged (after ``first``) in the list
        it yields: the bytes a polled or completed packet is built from. The caller makes them
        :attr:`latest_feedback_bytes` only for a packet it keeps, so that a poll that timed out or
        was implausible leaves the bytes of the packet still current."""
        self._reply_log = [first] if first else []
        try:
            yield self._reply_log
        finally:
            self._reply_log = None

    def wait(self, duration: float) -> None:
        """Let ``duration`` seconds of link time pass, taking in whatever arrives (stream feedback
        stays current). On the simulator this advances simulated time; on a port, wall time."""
        deadline = self.link.clock() + duration
        while (remaining := deadline - self.link.clock()) > 0:
            self._take_in(remaining)

    def poll(self) -> None:
        """Take in whatever bytes have arrived, without waiting (updates :attr:`latest_feedback`)."""
        self._take_in(0.0)

    def _take_in(self, timeout: float) -> None:
        """Read once: stream feedback is kept, any other frame counted as unexpected."""
        self.counters.unexpected_frames += len(self._receive(timeout))

    def _receive(self, timeout: float) -> list[Frame]:
        """Read once from the link; keep stream feedback, return every other frame."""
        others = []
        layout = self.layout
        listener = self.frame_listener
        data = self.link.read(timeout)
        if self.byte_listener is not None:
            self.byte_listener(data)
        for frame in self.parser.feed(data):
            if listener is not None:
                listener(frame, self.link.clock())
            if layout is not None and layout.matches(frame.type, frame.addr, frame.payload):
                feedback = layout.decode(frame.payload)
                now = self.link.clock()
                if not self.plausibility.accept(feedback, now):
                    self.counters.implausible_feedback += 1
                    continue
                self.latest_feedback = feedback
                self.latest_feedback_time = now
                self.latest_feedback_frame = frame
                self._feedback_bytes = None  # encoded only when asked for: this is the hot path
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


def _is_number(value: Any) -> bool:
    kind = type(value)
    if kind is float or kind is int:  # the hot path: the env sends plain floats
        return True
    return isinstance(value, numbers.Real) and kind is not bool


def _adjacent_groups(regs: list[Register]) -> list[list[Register]]:
    """Registers (sorted by address) in runs of consecutive addresses."""
    groups: list[list[Register]] = []
    for reg in regs:
        if groups and reg.address == groups[-1][-1].address + 1:
            groups[-1].append(reg)
        else:
            groups.append([reg])
    return groups
