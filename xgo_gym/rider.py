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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from xgo_gym.checks import is_real_number
from xgo_gym.client.diagnosis import UNFRAMED_STREAM_BYTES, Diagnosis
from xgo_gym.client.feedback_sources import (
    FEEDBACK_PERIOD,
    FEEDBACK_SOURCES,
    PACING_TOLERANCE,
    STREAM_DETECT_TIME,
    FeedbackSources,
    FeedbackStart,
)
from xgo_gym.client.named import NamedRegisters
from xgo_gym.client.wire import RegisterWire
from xgo_gym.counters import Counters
from xgo_gym.errors import (
    LinkError,
    ProtocolError,
)
from xgo_gym.link.base import DEFAULT_BAUDRATE, Link
from xgo_gym.protocol.feedback import Feedback
from xgo_gym.protocol.frames import (
    WRITE_TYPES,
    Frame,
)
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.plausibility import PlausibilityCheck
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
from xgo_gym.protocol.registers import (
    MAX_SPEED,
    MAX_YAW_RATE,
)

__all__ = [
    "FEEDBACK_PERIOD",
    "FEEDBACK_SOURCES",
    "PACING_TOLERANCE",
    "SPEED_LIMIT",
    "STREAM_DETECT_TIME",
    "UNFRAMED_STREAM_BYTES",
    "YAW_RATE_LIMIT",
    "FeedbackStart",
    "Rider",
    "RiderCounters",
]

#: Default safety caps of the client, below the protocol's 1.5 m/s and 360 deg/s.
SPEED_LIMIT = 1.0
YAW_RATE_LIMIT = math.pi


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


class Rider(NamedRegisters, FeedbackSources, Diagnosis, RegisterWire):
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

    Its methods come in four parts, one job each (:mod:`xgo_gym.client`): the wire (registers,
    writes, reads, the receive loop), named set-points and readings, feedback sources and their
    pacing, and diagnosis. This class holds the state they share, and the client's lifetime.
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
        if not (is_real_number(speed_limit) and is_real_number(yaw_rate_limit)) or (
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
