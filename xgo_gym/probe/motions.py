"""The probe's capped motion plan, and the recording it makes while the robot moves."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xgo_gym.errors import ProbeError, ReadTimeoutError, XgoError
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.frames import Frame, other_write_type
from xgo_gym.protocol.registers import (
    BY_NAME,
    DEG,
    MAX_SPEED,
    MAX_YAW_RATE,
    RiderStatus,
)
from xgo_gym.rider import Rider

# ---------------------------------------------------------------- the motion plan

#: Largest speed and yaw rate the probe commands (the issue's caps), m/s and rad/s.
PROBE_MAX_SPEED = 0.15
PROBE_MAX_YAW_RATE = 60.0 * DEG
#: Set-point offsets from neutral, in LSB of the protocol's full scale: 12 LSB of 1.5/127 m/s is
#: 0.142 m/s, 20 LSB of 360/127 deg/s is 56.7 deg/s, 70 LSB of 17/127 deg is 9.4 deg of roll.
SPEED_LSB = int(PROBE_MAX_SPEED / (MAX_SPEED / 127))
YAW_RATE_LSB = int(PROBE_MAX_YAW_RATE / (MAX_YAW_RATE / 127))
ROLL_LSB = 70
#: Height byte of the raised posture (0x80 is the middle).
HIGH_BYTE = 0xF0
#: Each motion holds 1.5 s, then neutral for :data:`SETTLE`.
HOLD = 1.5
SETTLE = 1.0
STILL = 1.0
#: Least turn that shows the turn's write was obeyed (it turns 85 deg when it is), rad.
TURN_CHECK = 20.0 * DEG
#: How often the registers are polled during the motions, s.
POLL_PERIOD = 0.02
#: A tilt that ends the probe, rad: a robot this far over has fallen, whatever its status says
#: (a stock robot lying on its face still reports balancing: its tilt check wants the roll too).
FALLEN_TILT = 45.0 * DEG
#: How long the read-only stream check listens, s.
LISTEN = 1.0


@dataclass(frozen=True)
class Motion:
    """One capped motion: a raw set-point byte held for :data:`HOLD`, then neutral.

    A ramped motion goes there and back in steps every :data:`RAMP_STEP` instead, so that its
    rate (the roll rate, for the gyro's x axis) lasts the whole motion rather than a spike.
    """

    name: str
    register: str
    byte: int
    ramp: bool = False


#: Interval of a ramped motion's set-point steps, s.
RAMP_STEP = 0.02

MOTIONS: tuple[Motion, ...] = (
    Motion("turn", "yaw_rate", NEUTRAL_BYTE + YAW_RATE_LSB),
    Motion("roll", "roll", NEUTRAL_BYTE + ROLL_LSB, ramp=True),
    Motion("height", "height", HIGH_BYTE),
    Motion("forward", "speed", NEUTRAL_BYTE + SPEED_LSB),
    Motion("backward", "speed", NEUTRAL_BYTE - SPEED_LSB),
)

#: What the probe polls during the motions: every documented sensor register (0x01-0x02 and
#: 0x62-0x68, two reads on a board that answers spanning reads).
POLLED = ("battery", "status", "roll_angle", "pitch_angle", "yaw_angle", "imu",
          "roll_angle_int16", "pitch_angle_int16", "yaw_angle_int16")  # fmt: skip


# ---------------------------------------------------------------- recording


@dataclass
class ProbeRecording:
    """Everything the probe saw, with link-clock times."""

    frames: list[tuple[float, Frame]] = field(default_factory=list)
    polls: list[tuple[float, dict[str, bytes]]] = field(default_factory=list)
    commands: list[tuple[float, str, int]] = field(default_factory=list)
    phases: list[tuple[str, float, float]] = field(default_factory=list)
    firmware: str = "?"
    write_types: dict[str, Any] = field(default_factory=dict)
    """The read-only part's write test: ``value`` (the TYPEs obeyed, or None) and ``evidence``."""
    reads_odometry: bool | None = None
    """Whether the robot answers reads of 0x0B (None: not tried yet)."""
    span_reads: bool | None = None
    """Whether the robot answered reads that span adjacent registers (None: none was tried)."""


def _send(rider: Rider, recording: ProbeRecording, register: str, byte: int) -> None:
    rider.write_raw(BY_NAME[register].address, bytes((byte,)))
    recording.commands.append((rider.link.clock(), register, byte))


def neutral(rider: Rider) -> None:
    """Speed, yaw rate, height and roll back to their neutral bytes."""
    for name in ("speed", "yaw_rate", "height", "roll"):
        rider.write_raw(BY_NAME[name].address, bytes((NEUTRAL_BYTE,)))


def _record_for(rider: Rider, recording: ProbeRecording, duration: float, names=POLLED) -> None:
    """Poll ``names`` every :data:`POLL_PERIOD` for ``duration`` s (stream frames arrive meanwhile)."""
    link = rider.link
    end = link.clock() + duration
    while link.clock() < end:
        started = link.clock()
        try:
            values = rider.read_many_raw(names, retries=0)
        except ReadTimeoutError:
            values = None
        recording.span_reads = rider.span_reads
        if values is not None and recording.reads_odometry is not False:
            # 0x0B, the stock firmware's odometry: polled while the robot answers it.
            try:
                values["odometry"] = rider.read_raw(
                    BY_NAME["odometry"].address, BY_NAME["odometry"].size, retries=0
                )
                recording.reads_odometry = True
            except ReadTimeoutError:
                recording.reads_odometry = False if recording.reads_odometry is None else True
        if values is not None:
            recording.polls.append((link.clock(), values))
            if values.get("status") == bytes((RiderStatus.FALLEN,)):
                raise ProbeError("the robot fell during the probe (status 0x00): neutral sent; stand it up")
            tilt = _tilt(values)
            if tilt > FALLEN_TILT:
                raise ProbeError(
                    f"the robot fell during the probe (tilted {np.degrees(tilt):.0f} deg): neutral sent; stand it up"
                )
        rider.wait(max(0.0, min(end, started + POLL_PERIOD) - link.clock()))


def _tilt(values: dict[str, bytes]) -> float:
    """The larger of |pitch| and |roll| the float attitude registers read (rad; 0 if unread)."""
    angles = [
        abs(BY_NAME[name].codec.decode(values[name]))
        for name in ("pitch_angle", "roll_angle")
        if len(values.get(name, b"")) == BY_NAME[name].size
    ]
    return max((a for a in angles if a == a), default=0.0)


def _ramp(
    rider: Rider, recording: ProbeRecording, motion: Motion, first: int, last: int, duration: float
) -> None:
    steps = max(1, round(duration / RAMP_STEP))
    for k in range(1, steps + 1):
        _send(rider, recording, motion.register, round(first + (last - first) * k / steps))
        _record_for(rider, recording, duration / steps)


def _run_motion(rider: Rider, recording: ProbeRecording, motion: Motion) -> tuple[float, float]:
    """One motion and its settling, recorded; the start and end times of the motion itself."""
    start = rider.link.clock()
    if motion.ramp:
        _ramp(rider, recording, motion, NEUTRAL_BYTE, motion.byte, HOLD)
    else:
        _send(rider, recording, motion.register, motion.byte)
        _record_for(rider, recording, HOLD)
    middle = rider.link.clock()
    if motion.ramp:
        _ramp(rider, recording, motion, motion.byte, NEUTRAL_BYTE, SETTLE)
    else:
        _send(rider, recording, motion.register, NEUTRAL_BYTE)
        _record_for(rider, recording, SETTLE)
    return start, middle


def _yaw_turned(recording: ProbeRecording, start: float, end: float) -> float:
    """How far the yaw register (its documented degrees) moved from where it was at ``start``,
    at most, until ``end``; rad."""
    yaws = [
        struct.unpack("<f", values["yaw_angle"])[0] * DEG
        for t, values in recording.polls
        if start <= t <= end and "yaw_angle" in values
    ]
    if len(yaws) < 2:
        return 0.0
    yaw = np.unwrap(yaws)
    return float(np.max(np.abs(yaw - yaw[0])))


def _check_writes_by_the_turn(
    rider: Rider, recording: ProbeRecording, turn: Motion, start: float, middle: float
) -> tuple[float, float]:
    """For a robot whose stream could not test the write TYPEs: the turn must turn it. If it did
    not, the turn is tried again as the other TYPE, which the client keeps if the robot turned."""
    if _yaw_turned(recording, start, rider.link.clock()) >= TURN_CHECK:
        assumed = [int(t) for t in rider.profile.write_types if t != rider.write_type]
        recording.write_types = {
            "value": [rider.write_type, *assumed],
            "evidence": f"the robot turned on 0x32 written as TYPE 0x{rider.write_type:02X}; the other TYPE "
            "untested (no stream to test it on), as the starting profile assumes",
        }
        return start, middle
    first = rider.write_type
    rider.use_write_type(other_write_type(first))
    start, middle = _run_motion(rider, recording, turn)
    if _yaw_turned(recording, start, rider.link.clock()) >= TURN_CHECK:
        recording.write_types = {
            "value": [rider.write_type],
            "evidence": f"the robot turned on 0x32 only when written as TYPE 0x{rider.write_type:02X}, "
            f"not 0x{first:02X}",
        }
    else:
        rider.use_write_type(first)
        recording.write_types = {
            "value": None,
            "evidence": "the robot turned on 0x32 written as neither TYPE",
        }
    return start, middle


def run_motions(rider: Rider, recording: ProbeRecording, stream_on: bool) -> None:
    """The capped motion plan, recorded; neutral set-points after each motion and on any exit."""
    rider.frame_listener = lambda frame, t: recording.frames.append((t, frame))
    try:
        rider.set_origin()
        if stream_on:
            rider.set_feedback(True)
        start = rider.link.clock()
        _record_for(rider, recording, STILL)
        recording.phases.append(("still", start, rider.link.clock()))
        for motion in MOTIONS:
            start, middle = _run_motion(rider, recording, motion)
            if motion is MOTIONS[0] and not recording.write_types.get("value"):
                start, middle = _check_writes_by_the_turn(rider, recording, motion, start, middle)
            recording.phases.append((motion.name, start, middle))
            recording.phases.append((motion.name + " settle", middle, rider.link.clock()))
    finally:
        rider.frame_listener = None
        try:
            neutral(rider)
            if stream_on:
                rider.set_feedback(False)
        except XgoError:
            pass
