"""The Rider's actuators as the emulated firmware drives them: hub motors, the leg servo bus, and
the battery they drain. Numbers and their sources: ``models/README.md``."""

from __future__ import annotations

import math

from xgo_gym.geometry import LEG_LEVER_ARM, LEG_TRAVEL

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


class LegServoBus:
    """The leg servos behind the board's servo bus: each command waits ``delay_periods`` bus
    periods, then the servo slews towards it at :data:`LEG_SPEED`.

    A fractional delay mixes the motions of the two whole-period delays around it linearly, so
    that the delay is a continuous parameter (the calibration fits it); a whole number of periods
    is exactly that delay.

    Args:
        delay_periods: the command-to-motion delay, in bus periods (>= 0).
        extension: the legs' starting extension, m.
    """

    def __init__(self, delay_periods: float, extension: float = LEG_TRAVEL / 2) -> None:
        self.delay_periods = delay_periods
        self.reset(extension)

    def reset(self, extension: float) -> None:
        """Both legs at ``extension``, nothing in flight."""
        whole = int(math.floor(self.delay_periods))
        self._fraction = self.delay_periods - whole
        self._queue = [(extension, extension)] * (whole + 2)
        self._index = 0
        self._early = [extension, extension]
        self._late = [extension, extension]
        self.position = [extension, extension]
        """Where the servos are now (left, right extension), m."""

    def command(self, left: float, right: float, period: float) -> tuple[float, float]:
        """Queue a command (clipped to the travel); the servos' positions one ``period`` later."""
        queue, index = self._queue, self._index
        size = len(queue)
        # queue[index] is the oldest command (whole + 1 periods ago), the next one is whole ago.
        late_target = queue[index]
        early_target = queue[(index + 1) % size]
        queue[index] = (min(LEG_TRAVEL, max(0.0, left)), min(LEG_TRAVEL, max(0.0, right)))
        self._index = (index + 1) % size
        step = LEG_SPEED * period
        early, late, position = self._early, self._late, self.position
        f = self._fraction
        for side in (0, 1):
            early[side] += max(-step, min(step, early_target[side] - early[side]))
            if f:
                late[side] += max(-step, min(step, late_target[side] - late[side]))
                position[side] = early[side] + f * (late[side] - early[side])
            else:
                position[side] = early[side]
        return position[0], position[1]


class Battery:
    """The 2S pack: drained by the idle load and the hub motors' current.

    Args:
        charge: state of charge, 0..1.
    """

    def __init__(self, charge: float = 0.95) -> None:
        self.charge = float(charge)

    def drain(self, wheel_torque: float, seconds: float) -> None:
        """Discharge for ``seconds`` while the motors deliver ``wheel_torque`` (N m, both)."""
        current = IDLE_CURRENT + abs(wheel_torque) / MOTOR_TORQUE_CONSTANT
        self.charge = max(0.0, self.charge - current * seconds / BATTERY_CAPACITY)

    @property
    def percent(self) -> int:
        """Register 0x01, 0-100."""
        return max(0, min(100, round(self.charge * 100.0)))
