"""Reward terms: named functions of what the robot reports, weighted by the task files.

Every term reads only :class:`RewardInputs`, which the environment builds from decoded feedback,
the command and the actions, so that a reward means the same in simulation and on hardware.
Tracking terms are multiplied by an uprightness gate, ``exp(-(tilt / upright_gate_sigma)^2)``, so
that a policy earns nothing for tracking while falling over.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(slots=True)
class RewardInputs:
    """What one step's reward may depend on (SI units)."""

    pitch: float
    roll: float
    speed: float
    """Forward speed from the wheel encoders and the gyroscope, m/s."""
    yaw_rate: float
    odometer: float
    """Distance travelled since the episode started, m."""
    command_speed: float
    command_yaw_rate: float
    action: tuple[float, ...]
    previous_action: tuple[float, ...]
    upright_gate: float
    """``exp(-(tilt / upright_gate_sigma)^2)``, with tilt the larger of |pitch| and |roll|."""
    progress: float = 0.0
    """A waypoint task: how much closer this step brought the robot to its current waypoint, m."""
    waypoints_reached: int = 0
    """A waypoint task: how many waypoints this step reached."""


@dataclass(frozen=True)
class RewardFunction:
    """A reward term and the names of the parameters its task-file entry must give."""

    function: Callable[..., float]
    params: tuple[str, ...]


def upright_gate(tilt: float, sigma: float) -> float:
    """``exp(-(tilt / sigma)^2)``: what tracking terms are multiplied by (:attr:`RewardInputs.upright_gate`)."""
    return math.exp(-((tilt / sigma) ** 2))


def alive(r: RewardInputs) -> float:
    """1 for every step the robot has not fallen."""
    return 1.0


def upright(r: RewardInputs, sigma: float) -> float:
    """``exp(-(pitch^2 + roll^2) / sigma^2)``: 1 standing straight, falls off with tilt."""
    return math.exp(-(r.pitch * r.pitch + r.roll * r.roll) / (sigma * sigma))


def hold_position(r: RewardInputs, sigma: float) -> float:
    """Gated ``exp(-(odometer / sigma)^2)``: stay where the episode started."""
    return r.upright_gate * math.exp(-(r.odometer * r.odometer) / (sigma * sigma))


def drift(r: RewardInputs) -> float:
    """``-|odometer|``, m: a penalty that keeps its slope however far the robot has gone."""
    return -abs(r.odometer)


def track_speed(r: RewardInputs, sigma: float) -> float:
    """Gated ``exp(-((speed - command) / sigma)^2)``."""
    error = r.speed - r.command_speed
    return r.upright_gate * math.exp(-(error * error) / (sigma * sigma))


def track_yaw_rate(r: RewardInputs, sigma: float) -> float:
    """Gated ``exp(-((yaw rate - command) / sigma)^2)``."""
    error = r.yaw_rate - r.command_yaw_rate
    return r.upright_gate * math.exp(-(error * error) / (sigma * sigma))


def action_rate(r: RewardInputs) -> float:
    """``-|action - previous action|^2``: a penalty on jerky set-points."""
    total = 0.0
    for a, b in zip(r.action, r.previous_action):
        total += (a - b) * (a - b)
    return -total


def action_magnitude(r: RewardInputs) -> float:
    """``-|action|^2``: a penalty on set-points away from neutral, which leaves the robot to the
    firmware's own balance wherever the policy cannot do better."""
    total = 0.0
    for a in r.action:
        total += a * a
    return -total


def progress(r: RewardInputs) -> float:
    """Metres gained this step towards the current waypoint (negative going away)."""
    return r.progress


def time_taken(r: RewardInputs) -> float:
    """-1 every step: a penalty on the time a task takes (a waypoint course)."""
    return -1.0


def waypoint(r: RewardInputs) -> float:
    """The number of waypoints reached this step: a bonus for each."""
    return r.waypoints_reached * 1.0


REWARD_TERMS: dict[str, RewardFunction] = {
    "alive": RewardFunction(alive, ()),
    "upright": RewardFunction(upright, ("sigma",)),
    "hold_position": RewardFunction(hold_position, ("sigma",)),
    "drift": RewardFunction(drift, ()),
    "track_speed": RewardFunction(track_speed, ("sigma",)),
    "track_yaw_rate": RewardFunction(track_yaw_rate, ("sigma",)),
    "action_rate": RewardFunction(action_rate, ()),
    "action_magnitude": RewardFunction(action_magnitude, ()),
    "progress": RewardFunction(progress, ()),
    "waypoint": RewardFunction(waypoint, ()),
    "time": RewardFunction(time_taken, ()),
}
