"""The client's check of every decoded feedback packet: each field within what a Rider can report,
and moving no faster than a Rider can (a corrupted frame that passed the framing is dropped)."""

from __future__ import annotations

import math
from dataclasses import replace

from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, Feedback, values_of

__all__ = [
    "ATTITUDE_FIELDS",
    "CIRCULAR_FIELDS",
    "PLAUSIBLE_RANGES",
    "PLAUSIBLE_RATES",
    "PLAUSIBLE_STEPS",
    "PlausibilityCheck",
    "other_euler_angles",
]


#: Physically possible values of each field, SI (the 8-bit checksum lets about one corrupted frame
#: in a thousand through; most such frames hold a value no Rider can report).
PLAUSIBLE_RANGES: dict[str, tuple[float, float]] = {
    # Whole bytes: the vendor's table gives 0xFF as the battery register's initial value (not yet
    # measured), and documents status 0 (fallen) and 1 (balancing) only. A real robot's other
    # values are its own, not garbage: dropping every frame that held one would starve the client.
    "battery": (0.0, 255.0),
    "status": (0.0, 255.0),
    "left_leg": (-2 * math.pi, 2 * math.pi),
    "right_leg": (-2 * math.pi, 2 * math.pi),
    # rad/s: the hub motors stop at 42 (400 rpm) but a fallen robot's free wheels run on (the
    # emulation's reach 112): the bound only catches garbage.
    "left_wheel_speed": (-500.0, 500.0),
    "right_wheel_speed": (-500.0, 500.0),
    # The stock firmware's fused roll and pitch are integrated and never wrapped: a robot that
    # tumbled over reports beyond 180 degrees (258 measured in the emulation) until its
    # accelerometer pulls the estimate back, over seconds. Up to 16 turns: garbage lies beyond.
    "roll": (-100.0, 100.0),
    "pitch": (-100.0, 100.0),
    "yaw": (-2 * math.pi, 2 * math.pi),
    "accel_x": (-160.0, 160.0),  # m/s^2: a 16 g accelerometer's range
    "accel_y": (-160.0, 160.0),
    "accel_z": (-160.0, 160.0),
    "gyro_x": (-35.0, 35.0),  # rad/s: a 2000 deg/s gyroscope's range
    "gyro_y": (-35.0, 35.0),
    "gyro_z": (-35.0, 35.0),
    "odometer": (-1e4, 1e4),
    # The stock odometry integrates an encoder position over time: it grows without bound, and
    # float32 keeps it finite. Its heading is the fused yaw, unwrapped.
    "odom_x": (-3e38, 3e38),
    "odom_y": (-3e38, 3e38),
    "heading": (-1e6, 1e6),
    "distance": (-3e38, 3e38),
}
#: The fastest each field can change, per second: attitude at the gyroscope's range, legs at twice
#: the servos' 10.5 rad/s, the odometer at twice the speed of hubs driven flat out (a torque
#: source against its drag spins a wheel to about 94 rad/s, 2.9 m/s on a 30.8 mm tyre).
PLAUSIBLE_RATES: dict[str, float] = {
    "roll": 35.0, "pitch": 35.0, "yaw": 35.0, "left_leg": 21.0, "right_leg": 21.0, "odometer": 6.0,
}  # fmt: skip


#: The most a field can change from one packet to the next, whatever the time between them: the
#: battery's state of charge moves a percent at a time (a flipped bit of it moves 2 or more).
PLAUSIBLE_STEPS: dict[str, float] = {"battery": 1.0}

CIRCULAR_FIELDS = frozenset({"roll", "yaw"})
#: The fields of an attitude in Euler angles: past 90 degrees of pitch they have two values.
ATTITUDE_FIELDS = ("roll", "pitch", "yaw")


def other_euler_angles(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The same attitude's other Euler angles (roll and yaw turned by pi, pitch mirrored about 90
    degrees): a robot tumbling over past 90 degrees of pitch reports a jump from one to the other,
    which is no jump of the robot at all."""
    return roll + math.pi, (math.pi if pitch >= 0.0 else -math.pi) - pitch, yaw + math.pi


class PlausibilityCheck:
    """Rejects decoded feedback that no robot could report: a value out of its physical range
    (:data:`PLAUSIBLE_RANGES`, NaN included for the fields a source delivers), a jump faster than
    :data:`PLAUSIBLE_RATES` since the last accepted packet, or larger than :data:`PLAUSIBLE_STEPS`. A genuine step (the set-origin register
    zeroes yaw and odometer) is accepted from its second packet on: two consecutive packets that
    agree with each other start a new baseline, which a lone corrupted frame never does.

    Args:
        fields: the fields the source delivers (the others are NaN by design and not checked).
    """

    def __init__(self, fields: frozenset[str] | set[str] | tuple[str, ...]) -> None:
        ranged = [name for name in FEEDBACK_FIELDS if name in fields]
        self._ranged_values = values_of(ranged)
        self._ranges = tuple(PLAUSIBLE_RANGES[name] for name in ranged)
        rated = [name for name in PLAUSIBLE_RATES if name in fields]
        self._rated_values = values_of(rated)
        self._rates = tuple((PLAUSIBLE_RATES[name], name in CIRCULAR_FIELDS) for name in rated)
        self._steps = tuple((name, PLAUSIBLE_STEPS[name]) for name in PLAUSIBLE_STEPS if name in fields)
        self._tumbles = all(name in PLAUSIBLE_RATES and name in fields for name in ATTITUDE_FIELDS)
        self.reset()

    def reset(self) -> None:
        """Forget the baseline (after a set-origin, a new episode, a new source)."""
        self._accepted: tuple[float, Feedback] | None = None
        self._before: tuple[float, Feedback] | None = None
        """The packet accepted before :attr:`_accepted`, if nothing was rejected between them."""
        self._rejected: tuple[float, Feedback] | None = None
        self._gap = False  # a packet was rejected since the last accepted one

    def accept(self, feedback: Feedback, time: float) -> bool:
        """Whether ``feedback``, received at ``time`` (s), is plausible; updates the baseline."""
        for value, (low, high) in zip(self._ranged_values(feedback), self._ranges):
            if not low <= value <= high:  # NaN fails too
                self._gap = True
                return False
        accepted, before, rejected = self._accepted, self._before, self._rejected
        if accepted is None or self._continues(accepted, feedback, time):
            # Two steps back, no further: the last packet, if it came right after the one before.
            self._before = None if self._gap else accepted
        elif before is not None and self._continues(before, feedback, time):
            # The last packet looked plausible but this one continues from the one before it: the
            # last was the odd one out (a corrupted packet), and must not make this one look wrong.
            pass
        elif rejected is not None and self._continues(rejected, feedback, time):
            self._before = None  # a genuine step: a new baseline
        else:
            self._rejected, self._gap = (time, feedback), True
            return False
        self._accepted, self._rejected, self._gap = (time, feedback), None, False
        return True

    def _continues(self, earlier: tuple[float, Feedback], feedback: Feedback, time: float) -> bool:
        then, before = earlier
        if self._within(before, feedback, time - then):
            return True
        if not self._tumbles:
            return False
        flipped = other_euler_angles(before.roll, before.pitch, before.yaw)
        return self._within(replace(before, **dict(zip(ATTITUDE_FIELDS, flipped))), feedback, time - then)

    def _within(self, before: Feedback, feedback: Feedback, elapsed: float) -> bool:
        elapsed = max(elapsed, 0.02)
        values = self._rated_values
        for value, previous, (rate, circular) in zip(values(feedback), values(before), self._rates):
            change = value - previous
            if circular:  # +pi and -pi are the same attitude
                change = (change + math.pi) % (2 * math.pi) - math.pi
            if abs(change) > rate * elapsed:
                return False
        for name, step in self._steps:
            if abs(getattr(feedback, name) - getattr(before, name)) > step:
                return False
        return True
