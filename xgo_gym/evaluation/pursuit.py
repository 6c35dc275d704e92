"""The waypoint task's reference controller: pure pursuit of a carrot on the course.

The carrot is the point ``lookahead`` metres ahead along the polyline from the robot through the
next two waypoints (what the policy observes too). The robot drives at ``cruise`` of the task's
top speed, slowed by ``max(0, cos(bearing)) ** slowdown`` when the carrot is off to one side, and
turns at the pure-pursuit rate ``2 v sin(bearing) / lookahead`` plus ``spin * bearing`` (rad/s per
rad), which turns it on the spot when it faces away. ``train/tune_pursuit.py`` chooses the gains
on the training distribution; the task file holds the result.
"""

from __future__ import annotations

import math

import numpy as np

from xgo_gym.envs.tasks import GAIN_BOUNDS, PursuitGains

__all__ = ["GAIN_BOUNDS", "PursuitGains", "carrot", "pursuit_action"]


def carrot(waypoints: np.ndarray, lookahead: float) -> tuple[float, float]:
    """The point ``lookahead`` along the polyline from the robot (the origin) through
    ``waypoints`` (robot frame, shape ``(k, 2)``); the last waypoint if the polyline is shorter."""
    start = np.zeros(2)
    left = lookahead
    for point in waypoints:
        leg = point - start
        length = math.hypot(leg[0], leg[1])
        if length >= left:
            reached = start + leg * (left / length)
            return float(reached[0]), float(reached[1])
        left -= length
        start = point
    return float(start[0]), float(start[1])


def pursuit_action(
    waypoints: np.ndarray, gains: PursuitGains, max_speed: float, max_yaw_rate: float
) -> np.ndarray:
    """The action (speed, yaw rate, height: in [-1, 1]) that pursues the carrot of ``waypoints``."""
    x, y = carrot(waypoints, gains.lookahead)
    bearing = math.atan2(y, x)
    speed = gains.cruise * max(0.0, math.cos(bearing)) ** gains.slowdown
    yaw_rate = 2.0 * speed * max_speed * math.sin(bearing) / gains.lookahead + gains.spin * bearing
    return np.array([speed, np.clip(yaw_rate / max_yaw_rate, -1.0, 1.0), 0.0], dtype=np.float32)
