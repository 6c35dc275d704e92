"""The command tasks' reference controller: the classical controller a learned policy must beat.

It sees what the policy sees (the observation), and nothing else. Each step, with ``v*`` and
``w*`` the commanded speed and yaw rate, ``x`` and ``v`` the observed forward displacement and
speed, and ``x*`` the commanded displacement (``v*`` integrated since the episode began):

    speed set-point = feedforward v* + speed_kp (v* - v) + speed_ki * integral(v* - v) dt
                      + position_kp (x* - x)
    yaw-rate set-point = yaw_feedforward w*

so that on the balance task (``v* = 0``) it is a PID position hold on the odometry, and on the
velocity task a feed-forward with PI on the measured speed that also makes up the distance lost.
The stock robot streams no gyroscope, so the yaw rate is feed-forward only: the firmware's own
heading loop tracks it. The set-points go out as the task's actions (divided by its top speed and
yaw rate, clipped to [-1, 1]); inside the task's action deadzone they stay neutral and the firmware
holds its place by itself. The gains live in the task file's ``[reference]``
(:class:`~xgo_gym.envs.tasks.TrackingGains`), chosen by ``train/tune_controllers.py``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from xgo_gym.envs.tasks import TrackingGains
from xgo_gym.errors import XgoError
from xgo_gym.geometry import wheel_travel

__all__ = ["TrackingController", "neutral_action"]


def neutral_action(obs: np.ndarray) -> np.ndarray:
    """The "do nothing" controller: neutral set-points, the firmware balancing by itself."""
    return np.zeros(3, dtype=np.float32)


class TrackingController:
    """The reference controller of a command task (the module says what it computes).

    Stateful, as a PI controller is: call :meth:`reset` at the start of every episode (the suite's
    :func:`~xgo_gym.evaluation.suite.run_episode` does).

    Args:
        env: the env it drives (its observation structure, action scale and step period).
        gains: its gains; default: the task file's ``[reference]``.
    """

    def __init__(self, env: gym.Env, gains: TrackingGains | None = None) -> None:
        rider_env = env.unwrapped
        structure = rider_env.observation_structure
        if "motion" in structure:
            self._displacement = structure["motion"].start
            self._speed = structure["motion"].start + 1
        elif {"odometer", "wheel_speeds", "gyro"} <= set(structure):  # the rich stream
            self._displacement = structure["odometer"].start
            self._speed = None  # from the wheels, below
            self._wheels, self._pitch_rate = structure["wheel_speeds"], structure["gyro"].start + 1
        else:
            raise XgoError(
                "the reference controller needs the forward motion in the observation "
                f"(observation set {rider_env.observation_set!r} has neither 'motion' nor the odometer and wheels)"
            )
        if "command" not in structure:
            raise XgoError("the reference controller drives a command task (its observation has no command)")
        self._command = structure["command"]
        self.gains = gains or rider_env.task.reference
        spec = rider_env.task.action
        self._max_speed, self._max_yaw_rate = spec.max_speed, spec.max_yaw_rate
        self._dt = rider_env.dt
        self.reset()

    @staticmethod
    def pass_through(env: gym.Env):
        """The command as set-points, from the observation's command alone (any observation set)."""
        rider_env = env.unwrapped
        command = rider_env.observation_structure["command"]
        spec = rider_env.task.action

        def act(obs: np.ndarray) -> np.ndarray:
            speed, yaw_rate = (float(v) for v in obs[command])
            return np.array([speed / spec.max_speed, yaw_rate / spec.max_yaw_rate, 0.0], dtype=np.float32)

        return act

    def reset(self) -> None:
        """Forget the episode: the commanded distance and the speed error's integral start at 0."""
        self._target = 0.0
        self._integral = 0.0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        g = self.gains
        speed_command, yaw_rate_command = (float(v) for v in obs[self._command])
        displacement = float(obs[self._displacement])
        speed = float(obs[self._speed]) if self._speed is not None else self._wheel_speed(obs)
        self._target += speed_command * self._dt
        error = speed_command - speed
        # The integral is held within what it can ask for (anti-windup): one top speed.
        limit = self._max_speed / g.speed_ki if g.speed_ki else 0.0
        self._integral = min(max(self._integral + error * self._dt, -limit), limit)
        speed_setpoint = (
            g.feedforward * speed_command
            + g.speed_kp * error
            + g.speed_ki * self._integral
            + g.position_kp * (self._target - displacement)
        )
        return np.array(
            [
                np.clip(speed_setpoint / self._max_speed, -1.0, 1.0),
                np.clip(g.yaw_feedforward * yaw_rate_command / self._max_yaw_rate, -1.0, 1.0),
                0.0,
            ],
            dtype=np.float32,
        )

    def _wheel_speed(self, obs: np.ndarray) -> float:
        left, right = (float(v) for v in obs[self._wheels])
        return wheel_travel(left, right, float(obs[self._pitch_rate]))
