"""What the host computes from a stock robot's stream: the pitch rate and the forward motion.

The stock firmware R-1.1.6 streams no gyroscope and no wheel speed (see
:data:`~xgo_gym.protocol.feedback.ODOMETRY_FIELDS` for what its odometry holds). A policy that
must run on such a robot observes these estimates instead, computed here from the stream alone,
by the same code in simulation and on hardware:

* **pitch rate**: the difference of two packets' pitch over the time between them, low-passed
  (time constant :data:`RATE_TIME_CONSTANT`). Its sign is that of d(pitch)/dt, the host's; the
  firmware's own pitch rate (which it never sends) has the opposite sign.
* **displacement**: the stock odometry adds ``dt * s * cos(yaw°)`` to x and ``dt * s * sin(yaw°)``
  to y each tick, the yaw in degrees handed to cos and sin as radians, where ``s`` is half the
  sum of the right wheel's encoder position and the left wheel's speed register. Between two
  packets the host takes the increment along the angle the firmware used (the mean of the two
  packets' yaw in degrees, read as radians): ``dx cos(a) + dy sin(a)`` is the integral of ``s``
  over the interval, to within ``sinc`` of half the angle turned (6 % at 57 deg/s). Twice that
  over the interval is ``s``'s mean, the encoder position plus the speed register; its change
  since the episode began, times one encoder tick's roll (2 pi r / 1024, the right encoder
  counting down as the robot drives forward), is the displacement. The speed register's share
  is a bias proportional to the speed (1.4 cm at 0.3 m/s) that vanishes at rest.
* **speed**: the displacement's difference over the time between packets, low-passed alike.
* **yaw rate**: the yaw's difference (across the wrap) over the time between packets, low-passed
  alike: what a reward that tracks a turn needs on a robot without a gyroscope.
"""

from __future__ import annotations

import math

#: The low-pass time constant of both rates, s: about one and a half stream periods.
RATE_TIME_CONSTANT = 0.03
#: Encoder ticks per wheel turn on the stock servos.
ENCODER_TICKS_PER_TURN = 1024
#: The shortest and longest time between two packets the estimates accept as one step, s: a
#: longer gap (a lost packet, a reset) restarts the differences instead of smearing them.
_INTERVAL = (0.005, 0.1)


class StockMotionEstimator:
    """Pitch rate, forward displacement and speed from stock stream packets.

    Args:
        wheel_radius: the tyre's radius, m (the robot's, not the firmware's 55 mm assumption).
    """

    def __init__(self, wheel_radius: float) -> None:
        self.metres_per_tick = -2.0 * math.pi * wheel_radius / ENCODER_TICKS_PER_TURN
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next packet starts the episode (displacement 0, rates 0)."""
        self.pitch_rate = 0.0
        self.yaw_rate = 0.0
        self.displacement = 0.0
        self.speed = 0.0
        self._last: tuple[float, float, float, float, float] | None = None
        self._origin: float | None = None

    def update(self, pitch: float, yaw: float, odom_x: float, odom_y: float, time: float) -> None:
        """Take one packet's pitch and yaw (rad), odometry x and y (stock units), received at ``time`` (s)."""
        last = self._last
        self._last = (pitch, yaw, odom_x, odom_y, time)
        if last is None:
            return
        last_pitch, last_yaw, last_x, last_y, last_time = last
        elapsed = time - last_time
        if not _INTERVAL[0] <= elapsed <= _INTERVAL[1] or not all(
            math.isfinite(v) for v in (pitch, yaw, odom_x, odom_y)
        ):
            self.reset()
            self._last = (pitch, yaw, odom_x, odom_y, time)
            return
        smoothing = elapsed / (RATE_TIME_CONSTANT + elapsed)
        self.pitch_rate += smoothing * ((pitch - last_pitch) / elapsed - self.pitch_rate)
        turned = (yaw - last_yaw + math.pi) % (2.0 * math.pi) - math.pi
        self.yaw_rate += smoothing * (turned / elapsed - self.yaw_rate)
        yaw_deg, last_yaw_deg = math.degrees(yaw), math.degrees(last_yaw)
        # Across the +-180 deg wrap the mean of the two is no angle the firmware used.
        angle = 0.5 * (yaw_deg + last_yaw_deg) if abs(yaw_deg - last_yaw_deg) < 180.0 else yaw_deg
        increment = (odom_x - last_x) * math.cos(angle) + (odom_y - last_y) * math.sin(angle)
        position = 2.0 * increment / elapsed  # s's mean: encoder ticks plus the speed register
        if self._origin is None:
            self._origin = position
        displacement = (position - self._origin) * self.metres_per_tick
        self.speed += smoothing * ((displacement - self.displacement) / elapsed - self.speed)
        self.displacement = displacement
