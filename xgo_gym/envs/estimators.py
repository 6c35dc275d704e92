"""What the host computes from what a stock robot sends: the pitch rate and the forward motion.

The stock firmware R-1.1.6 streams no gyroscope and no wheel speed, and its odometry is not a
position (see :data:`~xgo_gym.protocol.feedback.ODOMETRY_FIELDS`). A policy that must run on such
a robot observes these estimates instead, computed here by the same code in simulation and on
hardware, from each packet's pitch and yaw (the stream) and the odometry's distance (0x0B, read
after each packet):

* **pitch rate**: the difference of two packets' pitch over the time between them, low-passed
  (time constant :data:`RATE_TIME_CONSTANT`). Its sign is that of d(pitch)/dt, the host's; the
  firmware's own pitch rate (which it never sends) has the opposite sign.
* **displacement**: each control tick of ``dt`` ms the stock odometry adds ``dt * s / 1000`` to
  its distance, ``s`` being half the sum of the right wheel's encoder position (ticks, 1024 a
  turn) and the left wheel's speed register. So twice the distance's increment over the time
  between two packets is ``s``'s mean: the encoder position plus the speed register. Its change
  since the episode began, times one tick's roll (2 pi r / 1024; the right encoder counts down as
  the robot drives forward) is the displacement, less two shares that are not position: the speed
  register (it reads :data:`~xgo_gym.protocol.feedback.STOCK_SPEED_REGISTER_RATIO` of the rim
  speed in mm/s, as if it led the position by 46 ms) and the half interval by which a mean over
  the interval lags its end; both are the speed times a time, added back. The encoder is the right
  wheel's: half the track times the yaw turned since the episode began is taken off, to give the
  centre's. (The odometry's x and y hand
  the yaw in degrees to cos and sin as if it were radians, which a turn makes useless: the
  distance has no such term.)
* **speed**: the displacement's difference over the time between packets, low-passed alike.
* **yaw rate**: the yaw's difference (across the wrap) over the time between packets, low-passed
  alike: what a reward that tracks a turn needs on a robot without a gyroscope.
"""

from __future__ import annotations

import math

from xgo_gym.protocol.feedback import STOCK_SPEED_REGISTER_RATIO

#: The low-pass time constant of the rates, s: about one and a half stream periods.
RATE_TIME_CONSTANT = 0.03
#: Encoder ticks per wheel turn on the stock servos.
ENCODER_TICKS_PER_TURN = 1024
#: The shortest and longest time between two packets the estimates accept as one step, s: a
#: longer gap (a lost packet, a reset) restarts the differences instead of smearing them.
_INTERVAL = (0.005, 0.1)


class StockMotionEstimator:
    """Pitch rate, yaw rate, forward displacement and speed from a stock robot's packets.

    Args:
        wheel_radius: the tyre's radius, m (the robot's, not the firmware's 55 mm assumption).
        track_width: the distance between the wheels, m: the encoder is the right wheel's, which
            rolls half the track times the angle turned farther than the centre in a left turn.
    """

    def __init__(self, wheel_radius: float, track_width: float) -> None:
        self.half_track = 0.5 * track_width
        self.metres_per_tick = -2.0 * math.pi * wheel_radius / ENCODER_TICKS_PER_TURN
        # The speed register, in ticks of position: ratio x mm/s per (tick/s).
        self.register_lead = STOCK_SPEED_REGISTER_RATIO * 1000.0 * abs(self.metres_per_tick)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next packet starts the episode (displacement 0, rates 0)."""
        self.pitch_rate = 0.0
        self.yaw_rate = 0.0
        self.displacement = 0.0
        self.speed = 0.0
        self._last: tuple[float, float, float, float] | None = None
        self._origin: float | None = None
        self._raw = 0.0
        self._turned = 0.0

    def update(self, pitch: float, yaw: float, distance: float, time: float) -> None:
        """Take one packet's pitch and yaw (rad) and the odometry's distance (stock units), at ``time`` (s)."""
        if not all(math.isfinite(v) for v in (pitch, yaw, distance)):
            return  # a packet without them (the first of a stream, before its registers are read)
        last, self._last = self._last, (pitch, yaw, distance, time)
        if last is None:
            return
        last_pitch, last_yaw, last_distance, last_time = last
        elapsed = time - last_time
        if not _INTERVAL[0] <= elapsed <= _INTERVAL[1]:
            self.reset()
            self._last = (pitch, yaw, distance, time)
            return
        smoothing = elapsed / (RATE_TIME_CONSTANT + elapsed)
        self.pitch_rate += smoothing * ((pitch - last_pitch) / elapsed - self.pitch_rate)
        turned = (yaw - last_yaw + math.pi) % (2.0 * math.pi) - math.pi
        self.yaw_rate += smoothing * (turned / elapsed - self.yaw_rate)
        position = 2.0 * (distance - last_distance) / elapsed  # s's mean: encoder ticks + speed register
        if self._origin is None:
            self._origin = position
        self._turned += turned
        raw = (position - self._origin) * self.metres_per_tick - self.half_track * self._turned
        self.speed += smoothing * ((raw - self._raw) / elapsed - self.speed)
        self._raw = raw
        self.displacement = raw + (self.register_lead + 0.5 * elapsed) * self.speed
