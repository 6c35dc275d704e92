"""What the board's sensors read: the IMU's noise and one tick's measurement, in SI units.

The model's sensors (:data:`~xgo_gym.sim.physics.SENSOR_ORDER`) are read once per 4 ms tick as
plain floats; the firmware's loops and the feedback stream all derive from that one sample and
its noise, so that everything the board reports within a tick agrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from xgo_gym.geometry import wheel_travel
from xgo_gym.protocol.registers import DEG
from xgo_gym.sim.physics import quat_to_euler


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the IMU noise the firmware sees and reports."""

    gyro: float = 0.01
    """rad/s."""
    accel: float = 0.05
    """m/s^2."""
    attitude: float = 0.1 * DEG
    """rad."""


DEFAULT_SENSOR_NOISE = SensorNoise()
#: One tick's noise when there is none: gyroscope xyz, accelerometer xyz, attitude.
NO_NOISE = (0.0,) * 7
#: Noise is drawn this many ticks at a time (one numpy call instead of one per tick).
_BLOCK = 512


class NoiseStream:
    """Seeded IMU noise, one row per tick: gyroscope xyz, accelerometer xyz, attitude (pitch)."""

    def __init__(self, seed: int | None, level: SensorNoise | None = DEFAULT_SENSOR_NOISE) -> None:
        self.level = level
        self._rng = np.random.default_rng(seed)
        self._block: list[list[float]] = []
        self._index = 0

    def draw_block(self) -> np.ndarray:
        """The next :data:`_BLOCK` ticks' noise, ``(_BLOCK, 7)``, from the stream's generator (what
        :meth:`next` serves next once its rows run out; a batch of boards draws it itself)."""
        level = self.level
        scale = np.array([level.gyro] * 3 + [level.accel] * 3 + [level.attitude])
        return self._rng.standard_normal((_BLOCK, 7)) * scale

    def next(self) -> list[float] | tuple[float, ...]:
        """This tick's noise (:data:`NO_NOISE` without a level)."""
        level = self.level
        if level is None:
            return NO_NOISE
        if self._index >= len(self._block):
            self._block = self.draw_block().tolist()
            self._index = 0
        row = self._block[self._index]
        self._index += 1
        return row


class Measurement(NamedTuple):
    """One sample of the board's sensors, noise included, in SI units."""

    roll: float
    pitch: float
    raw_yaw: float
    """Yaw from the IMU, before the set-origin offset."""
    imu: tuple[float, float, float, float, float, float]
    """Accelerometer xyz, gyroscope xyz."""
    wheels: tuple[float, float, float, float]
    """Wheel angles and speeds (left, right, left, right), relative to the legs."""
    legs: tuple[float, float]
    position: float
    """Distance rolled forward, from the encoders and the pitch."""


def measure(sensors: list[float], noise) -> Measurement:
    """Everything the board knows from one tick's sensor sample and its noise."""
    gx, gy, gz, ax, ay, az, qw, qx, qy, qz, wl, wr, vl, vr, legl, legr = sensors
    n = noise
    roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
    pitch += n[6]
    return Measurement(
        roll=roll,
        pitch=pitch,
        raw_yaw=yaw,
        imu=(ax + n[3], ay + n[4], az + n[5], gx + n[0], gy + n[1], gz + n[2]),
        wheels=(wl, wr, vl, vr),
        legs=(legl, legr),
        position=wheel_travel(wl, wr, pitch),
    )
