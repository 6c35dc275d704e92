"""The reference controllers: the tracking law, its task-file gains, and the held-out check that the
tuned balance reference holds position under pushes at least as well as a plain PD hold."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import tomllib

import xgo_gym  # noqa: F401 - registers the ids
from xgo_gym.envs.tasks import TrackingGains, load_task, parse_task
from xgo_gym.errors import TaskFileError, XgoError
from xgo_gym.evaluation import suite
from xgo_gym.evaluation.controllers import TrackingController, neutral_action
from xgo_gym.evaluation.statistics import paired_difference
from xgo_gym.protocol.profile import RICH_PROFILE


def _observation(env, **groups) -> np.ndarray:
    obs = np.zeros(env.observation_space.shape, dtype=np.float32)
    for name, values in groups.items():
        obs[env.unwrapped.observation_structure[name]] = values
    return obs


def test_default_gains_pass_the_command_straight_through():
    env = gym.make("XGO/RiderVelocity-v1")
    obs, info = env.reset(seed=0)
    action = TrackingController(env, TrackingGains())(obs)
    spec = env.unwrapped.task.action
    assert action[0] == pytest.approx(info["command"][0] / spec.max_speed, rel=1e-6)
    assert action[1] == pytest.approx(info["command"][1] / spec.max_yaw_rate, rel=1e-6)
    assert action[2] == 0.0


def test_the_balance_reference_is_a_pid_hold_on_the_observed_motion():
    env = gym.make("XGO/RiderBalance-v1")
    gains = TrackingGains(position_kp=0.8, speed_kp=0.5, speed_ki=1.0)
    controller = TrackingController(env, gains)
    max_speed, dt = env.unwrapped.task.action.max_speed, env.unwrapped.dt
    # 2 cm ahead of the start, rolling on at 5 cm/s: back, by the P, D and one step of I terms.
    action = controller(_observation(env, motion=[0.02, 0.05]))
    expected = -(0.8 * 0.02 + 0.5 * 0.05 + 1.0 * 0.05 * dt) / max_speed
    assert action[0] == pytest.approx(expected, rel=1e-5) and action[1] == 0.0
    # The integral winds up no further than one top speed's worth, and a reset forgets it.
    for _ in range(10_000):
        controller(_observation(env, motion=[0.0, 1.0]))
    assert controller._integral == pytest.approx(-max_speed / gains.speed_ki)
    controller.reset()
    assert controller(_observation(env, motion=[0.0, 0.0]))[0] == 0.0


def test_the_velocity_reference_makes_up_the_distance_it_lost():
    env = gym.make("XGO/RiderVelocity-v1")
    controller = TrackingController(env, TrackingGains(feedforward=1.0, position_kp=2.0))
    dt = env.unwrapped.dt
    # Commanded 0.5 m/s for 50 steps while standing still: 0.5 m behind, asking for 0.5 + 2 x 0.5 m/s.
    for _ in range(49):
        controller(_observation(env, command=[0.5, 0.0]))
    action = controller(_observation(env, command=[0.5, 0.0]))
    assert action[0] == pytest.approx(min(1.0, 0.5 + 2.0 * 0.5 * 50 * dt / 1.0), rel=1e-5)


def test_the_reference_needs_the_forward_motion_observed():
    env = gym.make("XGO/RiderBalance-v1", observation_set="documented", robot_profile=RICH_PROFILE)
    with pytest.raises(XgoError, match="forward motion"):
        TrackingController(env)


def test_the_task_files_hold_tuned_gains_and_bad_gains_are_refused():
    balance = load_task("rider_balance_v1").reference
    assert balance.position_kp > 0 and balance.speed_kp > 0  # tuned, not the pass-through defaults
    with open(load_task("rider_balance_v1").path, "rb") as f:
        data = tomllib.load(f)
    for bad, message in (
        ({"position_kp": -1.0}, "position_kp must be a number in"),
        ({"position_kp": math.nan}, "position_kp must be a number in"),
        ({"stiffness": 1.0}, "stiffness is not a tracking gain"),
        ("fast", "must be a table of gains"),
    ):
        with pytest.raises(TaskFileError, match=message):
            parse_task({**data, "reference": bad})
    with open(load_task("rider_waypoints_v1").path, "rb") as f:
        waypoints = tomllib.load(f)
    with pytest.raises(TaskFileError, match="waypoints.pursuit"):
        parse_task({**waypoints, "reference": {"position_kp": 1.0}})


def test_neutral_does_nothing():
    assert neutral_action(np.ones(15)).tolist() == [0.0, 0.0, 0.0]


@pytest.mark.slow
def test_held_out_the_tuned_balance_reference_drifts_no_more_than_a_pd_hold_under_pushes():
    # The suite's pushes family, its own seeds (the tuning never saw them), both controllers on the
    # same episodes: the PD hold a newcomer writes (1 /s, 0.3 on the speed) against the task's.
    env = suite.family_env("XGO/RiderBalance-v1", "pushes", suite.EPISODE_STEPS)
    seeds = range(suite.FIRST_SEED, suite.FIRST_SEED + 12)
    drift = {
        name: [
            suite.run_episode(env, TrackingController(env, gains), s, "pushes").metrics["drift_m"]
            for s in seeds
        ]
        for name, gains in (("reference", None), ("pd", TrackingGains(position_kp=1.0, speed_kp=0.3)))
    }
    difference = paired_difference(drift["reference"], drift["pd"])
    assert difference["mean"] <= 0.0, difference
