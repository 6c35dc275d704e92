"""Built-in motions of the virtual firmware: actions 1-6 (register 0x3E) and periodic motions.

The vendor documents only the names of the actions; their shapes here are plausible readings of
those names with the durations the vendor's own callers wait for (Elecfreaks: 3, 3, 4, 4, 6, 5 s).
Each motion is a function of the time since it started that returns set-point overrides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from xgo_gym.protocol.registers import DEG

TWO_PI = 2.0 * math.pi


@dataclass(slots=True)
class Overrides:
    """Set-points a motion imposes; ``None`` leaves the register's value in force."""

    speed: float | None = None
    yaw_rate: float | None = None
    height: float | None = None
    """Fraction of the leg travel, 0 (lowest) to 1 (highest)."""
    roll: float | None = None


def _swinging(t: float) -> Overrides:
    return Overrides(speed=0.0, yaw_rate=0.0, roll=12.0 * DEG * math.sin(TWO_PI * t / 1.0))


def _ups_and_downs(t: float) -> Overrides:
    return Overrides(speed=0.0, yaw_rate=0.0, height=0.5 + 0.4 * math.sin(TWO_PI * t / 1.0))


def _forward_and_backward(t: float) -> Overrides:
    return Overrides(speed=0.3 * math.sin(TWO_PI * t / 2.0), yaw_rate=0.0)


def _serpentine(t: float) -> Overrides:
    # Four sides of a square: half a second forward, half a second turning 90 degrees.
    turning = (t % 1.0) >= 0.5
    return Overrides(speed=0.0 if turning else 0.3, yaw_rate=180.0 * DEG if turning else 0.0)


def _lift_and_rotate(t: float) -> Overrides:
    lift = min(1.0, t / 1.0, (6.0 - t) / 1.0)
    spin = 120.0 * DEG if 1.0 <= t < 3.5 else -120.0 * DEG if 3.5 <= t < 5.0 else 0.0
    return Overrides(speed=0.0, yaw_rate=spin, height=0.5 + 0.5 * max(0.0, lift))


def _circular_shake(t: float) -> Overrides:
    phase = TWO_PI * t / 1.25
    return Overrides(
        speed=0.0, yaw_rate=0.0, roll=10.0 * DEG * math.sin(phase), height=0.5 + 0.3 * math.cos(phase)
    )


#: action id -> (duration in s, motion)
ACTION_MOTIONS = {
    1: (3.0, _swinging),
    2: (3.0, _ups_and_downs),
    3: (4.0, _forward_and_backward),
    4: (4.0, _serpentine),
    5: (6.0, _lift_and_rotate),
    6: (5.0, _circular_shake),
}

#: Performance mode (0x03) -> the actions it cycles through. Undocumented beyond "cycle through
#: built-in motions": mode 1 plays 1..6, mode 2 plays them in reverse.
PERFORMANCE_CYCLES = {1: (1, 2, 3, 4, 5, 6), 2: (6, 5, 4, 3, 2, 1)}

#: Amplitude of the periodic roll (0x39), rad.
PERIODIC_ROLL_AMPLITUDE = 10.0 * DEG
#: Amplitude of the periodic height (0x82): "half of the position limit", as a fraction of travel.
PERIODIC_HEIGHT_AMPLITUDE = 0.25


def periodic_period(level: int) -> float:
    """Period of a periodic motion for a speed byte 1..255: 4 s (slowest) to 2 s (fastest)."""
    return 4.0 - 2.0 * (level - 1) / 254.0


def periodic_posture(
    roll_level: int, height_level: int, elapsed: float, roll: float, height: float
) -> tuple[float, float]:
    """Roll (rad) and height (0..1) with the periodic roll (0x39) and height (0x82) motions at
    their speed levels (0: off, the given value stays), ``elapsed`` s after they were started."""
    if roll_level:
        roll = PERIODIC_ROLL_AMPLITUDE * math.sin(2.0 * math.pi * elapsed / periodic_period(roll_level))
    if height_level:
        phase = 2.0 * math.pi * elapsed / periodic_period(height_level)
        height = 0.5 + PERIODIC_HEIGHT_AMPLITUDE * math.sin(phase)
    return roll, height
