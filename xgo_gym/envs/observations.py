"""The observation table: named groups of feedback fields, and the sets a task may observe.

One table builds both the observation space and the vector (:class:`~.rider_env.RiderEnv`). A
group is either feedback fields (what the robot reports) or task state (the command, the previous
action). A set names the groups a policy sees:

* ``"stream"``: everything of the default stream layout (18 values);
* ``"documented"``: only what the documented read registers hold, so what polled feedback provides
  on a robot that streams nothing: attitude and IMU (13 values);
* ``"stock"``: what a stock robot (firmware R-1.1.6) streams, and what the host computes from it
  (:mod:`xgo_gym.envs.estimators`): attitude, acceleration, legs, the pitch rate and the forward
  motion from the odometry (15 values). No gyroscope, wheel speed or status.

The ``"command"`` slot of a set holds the task's goal: the command to track, or, for a waypoint
task, the next waypoints (``"waypoints"``: two of them, x forward and y left of the robot, m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ObservationGroup:
    """A named slice of the observation vector.

    Attributes:
        name: the key of ``observation_structure``.
        fields: the :class:`~xgo_gym.protocol.feedback.Feedback` fields it holds; empty for task state.
        size: its length.
        low, high: bounds of every element.
        host: what the host computes instead (attributes of
            :class:`~xgo_gym.envs.estimators.StockMotionEstimator`); such groups follow the
            feedback groups in a set.
    """

    name: str
    fields: tuple[str, ...]
    size: int
    low: float
    high: float
    host: tuple[str, ...] = ()


OBSERVATION_GROUPS: dict[str, ObservationGroup] = {
    g.name: g
    for g in (
        ObservationGroup("pitch", ("pitch",), 1, -math.pi / 2, math.pi / 2),
        ObservationGroup("roll", ("roll",), 1, -math.pi / 2, math.pi / 2),
        ObservationGroup("gyro", ("gyro_x", "gyro_y", "gyro_z"), 3, -35.0, 35.0),
        ObservationGroup("accel", ("accel_x", "accel_y", "accel_z"), 3, -80.0, 80.0),
        ObservationGroup("wheel_speeds", ("left_wheel_speed", "right_wheel_speed"), 2, -80.0, 80.0),
        ObservationGroup("legs", ("left_leg", "right_leg"), 2, -2.0, 2.0),
        ObservationGroup("odometer", ("odometer",), 1, -50.0, 50.0),
        ObservationGroup("pitch_rate", (), 1, -35.0, 35.0, host=("pitch_rate",)),
        ObservationGroup("motion", (), 2, -50.0, 50.0, host=("displacement", "speed")),
        ObservationGroup("command", (), 2, -10.0, 10.0),
        ObservationGroup("waypoints", (), 4, -20.0, 20.0),
        ObservationGroup("previous_action", (), 3, -1.0, 1.0),
    )
}

#: The groups a task's goal may be, in the ``"command"`` slot of a set.
GOAL_GROUPS = ("command", "waypoints")

OBSERVATION_SETS: dict[str, tuple[str, ...]] = {
    # Every group, with the command's slot for the goal (the other goal groups take it instead).
    "stream": tuple(
        name
        for name, group in OBSERVATION_GROUPS.items()
        if not group.host and (name == "command" or name not in GOAL_GROUPS)
    ),
    "documented": ("pitch", "roll", "gyro", "accel", "command", "previous_action"),
    "stock": ("pitch", "roll", "accel", "legs", "pitch_rate", "motion", "command", "previous_action"),
}
#: The feedback fields the host's estimates are computed from (the distance: 0x0B, read after each packet).
HOST_INPUTS = ("pitch", "yaw", "distance")


def observation_groups(set_name: str, goal: str = "command") -> tuple[ObservationGroup, ...]:
    """The groups of a named set, in vector order, with the task's ``goal`` group (:data:`GOAL_GROUPS`)."""
    return tuple(
        OBSERVATION_GROUPS[goal if name == "command" else name] for name in OBSERVATION_SETS[set_name]
    )


def observed_fields(set_name: str) -> tuple[str, ...]:
    """The feedback fields a set observes."""
    return tuple(f for group in observation_groups(set_name) for f in group.fields)


def host_estimates(set_name: str) -> tuple[str, ...]:
    """The host's estimates a set observes, in vector order (after its feedback fields)."""
    return tuple(name for group in observation_groups(set_name) for name in group.host)


def needed_fields(set_name: str) -> tuple[str, ...]:
    """The feedback fields a set needs: those it observes, and those its estimates are computed from."""
    extra = HOST_INPUTS if host_estimates(set_name) else ()
    return tuple(dict.fromkeys(observed_fields(set_name) + extra))


def element_names(set_name: str, goal: str = "command") -> tuple[str, ...]:
    """One name per element of a set's observation vector: the feedback field or host estimate it
    holds, else its group's name and index (``command_0``, ``previous_action_2``)."""
    names: list[str] = []
    for group in observation_groups(set_name, goal):
        names += group.fields or group.host or [f"{group.name}_{i}" for i in range(group.size)]
    return tuple(names)
