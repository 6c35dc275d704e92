"""Waypoint courses, and where the robot is on one by its own dead reckoning.

A course is drawn in the *odometry frame*: the robot's pose when the episode starts (x forward,
y left, m). Where the robot is in that frame comes from what a real Rider reports -- the odometer
(distance rolled forward) and the yaw angle -- integrated step by step (:class:`DeadReckoning`),
never from the simulator's truth, so that a course means the same on hardware. The truth is in
``info`` for the evaluation (how far dead reckoning drifted).
"""

from __future__ import annotations

import math

import numpy as np

from xgo_gym.envs.tasks import WaypointSpec


def wrap_angle(angle: float) -> float:
    """``angle`` in [-pi, pi]."""
    return math.remainder(angle, math.tau)


def draw_course(spec: WaypointSpec, rng: np.random.Generator) -> np.ndarray:
    """``spec.count`` waypoints, shape ``(count, 2)``: legs of random length, each turning from
    the last (the first from the robot's heading) by a random angle to either side."""
    heading = 0.0
    position = np.zeros(2)
    points = []
    for _ in range(spec.count):
        heading += math.radians(rng.uniform(*spec.turn_deg)) * rng.choice((-1.0, 1.0))
        length = rng.uniform(*spec.segment_length)
        position = position + length * np.array([math.cos(heading), math.sin(heading)])
        points.append(position)
    return np.array(points)


def course_length(course: np.ndarray) -> float:
    """The length of the polyline from the origin through every waypoint, m."""
    legs = np.diff(np.vstack([np.zeros(2), course]), axis=0)
    return float(np.hypot(legs[:, 0], legs[:, 1]).sum())


class DeadReckoning:
    """The robot's pose in the odometry frame, from odometer and yaw readings.

    Each step's odometer increment is laid along the mean of the step's start and end headings
    (exact for an arc of constant curvature).
    """

    def __init__(self, odometer: float, yaw: float) -> None:
        self._odometer = odometer
        self._yaw_origin = yaw
        self.x = self.y = self.heading = 0.0
        self.path_length = 0.0
        """Distance rolled, forwards or backwards, m."""

    def update(self, odometer: float, yaw: float) -> None:
        """Advance by one reading (a NaN reading, a missed field, changes nothing)."""
        if odometer != odometer or yaw != yaw:
            return
        heading = wrap_angle(yaw - self._yaw_origin)
        mid = self.heading + 0.5 * wrap_angle(heading - self.heading)
        step = odometer - self._odometer
        self.x += step * math.cos(mid)
        self.y += step * math.sin(mid)
        self.path_length += abs(step)
        self.heading, self._odometer = heading, odometer

    def to_robot_frame(self, point: np.ndarray) -> tuple[float, float]:
        """``point`` (odometry frame) as seen from the robot: (ahead, left), m."""
        dx, dy = point[0] - self.x, point[1] - self.y
        c, s = math.cos(self.heading), math.sin(self.heading)
        return (c * dx + s * dy, -s * dx + c * dy)

    def distance_to(self, point: np.ndarray) -> float:
        return math.hypot(point[0] - self.x, point[1] - self.y)
