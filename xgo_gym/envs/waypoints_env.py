"""The waypoint task: drive through a course of waypoints as fast as possible without falling."""

from __future__ import annotations

from typing import Any

import numpy as np

from xgo_gym.envs.rewards import RewardInputs
from xgo_gym.envs.rider_env import RiderEnv
from xgo_gym.envs.waypoints import DeadReckoning, course_length, draw_course
from xgo_gym.errors import FeedbackError, TaskFileError
from xgo_gym.protocol.feedback import Feedback

#: ``info["end_reason"]`` of an episode that reached its last waypoint.
END_GOAL = "goal reached"
#: The feedback fields dead reckoning needs: an odometer and the yaw, or (a stock robot) the
#: stock odometry, whose increments the host turns into distance (RiderEnv.odometer_reading).
RECKONING_FIELDS = ("odometer", "yaw")
STOCK_RECKONING_FIELDS = ("distance", "yaw")


class RiderWaypointsEnv(RiderEnv):
    r"""
    ## Description

    The XGO Rider drives through a course of waypoints, as fast as it can without falling, on
    ground and with a robot randomized as the task file says (`envs/rider_waypoints_v1.toml`:
    slopes, payload, latency, pushes). Everything else -- the set-point actions, the feedback,
    the backends, the arguments -- is :class:`~xgo_gym.envs.rider_env.RiderEnv`'s, with the
    velocity task's action ranges (±1.0 m/s, ±3.0 rad/s at ±1).

    The course is drawn at every reset in the *odometry frame*, the robot's pose at reset (x
    forward, y left, m): `waypoints.count` legs (4), each `waypoints.segment_length` long (0.6 to
    1.2 m) and turning `waypoints.turn_deg` (0 to 90°) left or right from the last, the first from
    the robot's heading. Where the robot is comes from dead reckoning over its own odometer and
    yaw readings (:class:`~xgo_gym.envs.waypoints.DeadReckoning`), as on a real robot; on a stock
    robot, which reports no odometer, from the distance the host computes from its odometry
    (:meth:`RiderEnv.odometer_reading`) and its yaw. A feedback source with neither is a
    `FeedbackError`.

    ## Observation Space

    The feedback groups of the observation set, with the `"command"` slot holding the next two
    waypoints in the robot frame instead (`observation_structure["waypoints"]`: ahead and left of
    the first, then of the second, m, ±20; the last waypoint repeated when it is the only one left).

    ## Rewards

    The task file's weighted terms, each in `info["reward_<name>"]`: `progress` (metres gained
    towards the current waypoint this step), `waypoint` (1 for each waypoint reached), `time` (-1
    every step) and the common `action_rate`. There is no reward for staying alive or upright,
    and time costs: without that, a slow course would earn as much as a fast one, and the
    evaluation callback would keep the slowest smooth policy as the best (measured: 9.6 s against
    4.9 s with it, 1M steps). A fall ends the episode, and with it the progress still to come.

    ## Episode End

    Terminated when the last waypoint is within `waypoints.reach_radius` (0.15 m) by dead
    reckoning (`info["end_reason"] == "goal reached"`, `info["goal_reached"]`), or on a fall or
    tilt as :class:`RiderEnv`; truncated at the time limit (1000 steps, 20 s). Every step's `info`
    has `waypoint_index` (waypoints reached), `odometry_pose` (x, y, heading by dead reckoning),
    `distance_to_waypoint`, `path_length` (m rolled) and `course_length`; `reset`'s has `course`.

    ## Version History

    * v0: initial release.
    """

    goal_group = "waypoints"
    reckons = True

    def __init__(self, task: str = "rider_waypoints_v1", **kwargs: Any) -> None:
        super().__init__(task, **kwargs)
        if self.task.waypoints is None:
            raise TaskFileError(f"{self.task.path} has no [waypoints] table: it is not a waypoint task")
        self.course = np.zeros((0, 2))
        """The episode's waypoints in the odometry frame, shape ``(count, 2)``."""
        self.reckoning: DeadReckoning | None = None
        self.waypoint_index = 0
        """How many waypoints have been reached (the index of the current one)."""
        self._course_length = 0.0
        self._progress = 0.0
        self._reached = 0

    @property
    def goal_reached(self) -> bool:
        return self.waypoint_index >= len(self.course) > 0

    def _check_observable(self, source: str) -> None:
        super()._check_observable(source)
        provided = self.robot_profile.provided_fields(source)
        missing = [f for f in RECKONING_FIELDS if f not in provided]
        if missing and all(f in provided for f in STOCK_RECKONING_FIELDS):
            missing = []
        if missing:
            raise FeedbackError(
                f"the waypoint task dead-reckons from odometer and yaw, and feedback source {source!r} "
                f"with robot profile {self.robot_profile.name or 'given'!r} does not provide {missing[0]!r}"
            )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        observation, info = super().reset(seed=seed, options=options)
        info["course"] = self.course.copy()
        info["course_length"] = self._course_length
        return observation, info

    # ------------------------------------------------------------------ the goal

    def _start_goal(self, feedback: Feedback) -> None:
        self.course = draw_course(self.task.waypoints, self.np_random)
        self.reckoning = DeadReckoning(self.odometer_reading(feedback), feedback.yaw)
        self.waypoint_index = 0
        self._course_length = course_length(self.course)

    def _advance_goal(self, feedback: Feedback) -> None:
        reckoning, radius = self.reckoning, self.task.waypoints.reach_radius
        self._progress, self._reached = 0.0, 0
        if self.goal_reached:
            return
        target = self.course[self.waypoint_index]
        before = reckoning.distance_to(target)
        reckoning.update(self.odometer_reading(feedback), feedback.yaw)
        self._progress = before - reckoning.distance_to(target)
        while not self.goal_reached and reckoning.distance_to(self.course[self.waypoint_index]) <= radius:
            self.waypoint_index += 1
            self._reached += 1

    def _goal(self) -> tuple[float, ...]:
        last = len(self.course) - 1
        first = self.course[min(self.waypoint_index, last)]
        second = self.course[min(self.waypoint_index + 1, last)]
        return (*self.reckoning.to_robot_frame(first), *self.reckoning.to_robot_frame(second))

    # ------------------------------------------------------------------ the parts of a step

    def _reward_inputs(self, fb: Feedback, action, previous) -> RewardInputs:
        inputs = super()._reward_inputs(fb, action, previous)
        inputs.progress = self._progress
        inputs.waypoints_reached = self._reached
        return inputs

    def _episode_end(self, feedback: Feedback, info: dict[str, Any]) -> tuple[bool, bool]:
        terminated, truncated = super()._episode_end(feedback, info)
        if self.goal_reached and not terminated:
            self._stop()
            info["end_reason"] = END_GOAL
            return True, False
        return terminated, truncated

    def _fill_info(self, info, feedback, inputs, applied, stale, truncated, pushed) -> None:
        super()._fill_info(info, feedback, inputs, applied, stale, truncated, pushed)
        reckoning = self.reckoning
        info["waypoint_index"] = self.waypoint_index
        info["goal_reached"] = self.goal_reached
        info["odometry_pose"] = (reckoning.x, reckoning.y, reckoning.heading)
        index = min(self.waypoint_index, len(self.course) - 1)
        info["distance_to_waypoint"] = reckoning.distance_to(self.course[index])
        info["path_length"] = reckoning.path_length
        info["course_length"] = self._course_length
