"""The Rider's actuators as the emulated firmware drives them: hub motors, leg servos, and the
battery they drain (the firmware's state of them is :mod:`.firmware`'s). Numbers and their sources:
``models/README.md``."""

from __future__ import annotations

import math

import numpy as np

from xgo_gym.geometry import LEG_LEVER_ARM

#: Hub motor: the torque per unit of the servo's integer speed field, nominal, N m. The drive is a
#: torque source behind it (its dead time and lag are the MJCF's actuator dynamics); the
#: robot's own value is the model's actuator gain, which motor strength scales.
HUB_TORQUE_PER_UNIT = 1.84e-4
#: The largest wheel command the servo's speed field takes, units.
HUB_COMMAND_LIMIT = 1023.0
#: Hub motor no-load speed, 400 rpm, rad/s (the spec sheet's).
MOTOR_NO_LOAD_SPEED = 400.0 * 2.0 * math.pi / 60.0
#: Hub motor torque constant: 0.13 N m at the rated 0.94 A, N m / A.
MOTOR_TORQUE_CONSTANT = 0.13 / 0.94
#: Leg servo speed, 10.5 rad/s at the horn, as leg extension speed, m/s.
LEG_SPEED = 10.5 * LEG_LEVER_ARM
#: Battery: 2S 18500, 1400 mAh, C.
BATTERY_CAPACITY = 1.4 * 3600.0
#: Current drawn by the boards, screen and idling servos: about 2 h on a charge, A.
IDLE_CURRENT = 0.6


def hub_command(torque: float, dead_zone: float) -> float:
    """The wheel command (servo units) the firmware sends for a hub torque demand (N m): truncated
    to a whole unit and limited to +-:data:`HUB_COMMAND_LIMIT`, as the stock firmware's int16
    output is; a command within the servo's ``dead_zone`` (units) moves nothing, so it is 0."""
    units = torque / HUB_TORQUE_PER_UNIT
    units = (
        HUB_COMMAND_LIMIT
        if units > HUB_COMMAND_LIMIT
        else -HUB_COMMAND_LIMIT
        if units < -HUB_COMMAND_LIMIT
        else units
    )
    command = float(int(units))
    return command if (command if command > 0.0 else -command) >= dead_zone else 0.0


def battery_percent(charge: float) -> float:
    """Register 0x01, 0-100, for a state of charge (0..1): the nearest whole percent."""
    percent = np.rint(charge * 100.0)
    return 0.0 if percent < 0.0 else 100.0 if percent > 100.0 else percent
