"""Each reward term against values computed by hand from the task files' numbers."""

import math

import gymnasium as gym
import numpy as np
import pytest

import xgo_gym  # noqa: F401
from xgo_gym.envs.rewards import REWARD_TERMS, RewardInputs
from xgo_gym.envs.tasks import load_task

BALANCE = {t.name: t for t in load_task("rider_balance_v1").rewards}
VELOCITY = {t.name: t for t in load_task("rider_velocity_v1").rewards}


def inputs(**changes) -> RewardInputs:
    values = dict(pitch=0.1, roll=-0.05, speed=0.3, yaw_rate=0.5, odometer=-0.2, command_speed=0.4,
                  command_yaw_rate=0.2, action=(0.5, 0.0, -0.25), previous_action=(0.25, 0.1, -0.25),
                  upright_gate=0.8)  # fmt: skip
    values.update(changes)
    return RewardInputs(**values)


def term(task: dict, name: str, r: RewardInputs) -> float:
    spec = task[name]
    return spec.weight * REWARD_TERMS[name].function(r, **spec.params)


def test_the_task_files_numbers_are_the_ones_computed_by_hand_below():
    assert BALANCE["upright"].params == {"sigma": 0.15} and BALANCE["drift"].weight == 10.0
    assert BALANCE["hold_position"].params == {"sigma": 0.25} and BALANCE["action_rate"].weight == 1.0
    assert BALANCE["action_magnitude"].weight == 3.0
    assert VELOCITY["track_speed"].params == {"sigma": 0.15} and VELOCITY["track_speed"].weight == 1.5
    assert VELOCITY["track_yaw_rate"].params == {"sigma": 0.4} and VELOCITY["track_yaw_rate"].weight == 0.8


def test_each_term_by_hand():
    r = inputs()
    # alive: weight 0.5, value 1.
    assert term(BALANCE, "alive", r) == 0.5
    # upright: exp(-(0.1^2 + 0.05^2) / 0.15^2) = exp(-0.0125 / 0.0225) = exp(-0.5556) = 0.57375
    assert term(BALANCE, "upright", r) == pytest.approx(1.0 * 0.573753, abs=1e-6)
    # hold_position: gate 0.8 * exp(-(0.2 / 0.25)^2) = 0.8 * exp(-0.64) = 0.8 * 0.527292 = 0.421834
    assert term(BALANCE, "hold_position", r) == pytest.approx(0.421834, abs=1e-6)
    # drift: -10 * |-0.2| = -2: a penalty, whichever way the robot drifted.
    assert term(BALANCE, "drift", r) == pytest.approx(-2.0)
    assert term(BALANCE, "drift", inputs(odometer=0.2)) == pytest.approx(-2.0)
    # track_speed: 1.5 * 0.8 * exp(-((0.3 - 0.4) / 0.15)^2) = 1.2 * exp(-0.4444) = 1.2 * 0.641180
    assert term(VELOCITY, "track_speed", r) == pytest.approx(0.769416, abs=1e-6)
    # track_yaw_rate: 0.8 * 0.8 * exp(-((0.5 - 0.2) / 0.4)^2) = 0.64 * exp(-0.5625) = 0.64 * 0.569783
    assert term(VELOCITY, "track_yaw_rate", r) == pytest.approx(0.364661, abs=1e-6)
    # action_rate: -0.5 * ((0.25)^2 + (0.1)^2 + 0) = -0.5 * 0.0725 = -0.03625
    assert term(VELOCITY, "action_rate", r) == pytest.approx(-0.03625)
    # action_magnitude, unweighted: -(0.5^2 + 0^2 + (-0.25)^2) = -0.3125, away from neutral either way.
    magnitude = REWARD_TERMS["action_magnitude"].function
    assert magnitude(r) == pytest.approx(-0.3125)
    assert term(BALANCE, "action_magnitude", r) == pytest.approx(-0.9375)  # weight 3
    assert magnitude(inputs(action=(-0.5, 0.0, 0.25))) == pytest.approx(-0.3125)
    assert magnitude(inputs(action=(0.0, 0.0, 0.0))) == 0.0


WAYPOINTS = {t.name: t for t in load_task("rider_waypoints_v1").rewards}


def test_the_waypoint_terms_by_hand():
    assert WAYPOINTS["progress"].weight == 10.0 and WAYPOINTS["waypoint"].weight == 1.0
    assert WAYPOINTS["time"].weight == 0.05
    # progress: 10 per metre gained towards the current waypoint, negative going away.
    assert term(WAYPOINTS, "progress", inputs(progress=0.015)) == pytest.approx(0.15)
    assert term(WAYPOINTS, "progress", inputs(progress=-0.01)) == pytest.approx(-0.1)
    # waypoint: 1 for each reached this step; time: -0.05 every step, whatever happens.
    assert term(WAYPOINTS, "waypoint", inputs(waypoints_reached=2)) == 2.0
    assert term(WAYPOINTS, "time", inputs()) == -0.05
    # A 4.4 s course of 3.6 m costs 220 steps of time (-11) against 40 of progress and waypoints:
    # falling early is never the better deal.
    assert 220 * term(WAYPOINTS, "time", inputs()) + 10.0 * 3.6 + 4 > 0


def test_tracking_terms_pay_nothing_while_falling_over():
    falling = inputs(upright_gate=0.0, speed=0.4, yaw_rate=0.2, odometer=0.0)
    for name in ("track_speed", "track_yaw_rate"):
        assert term(VELOCITY, name, falling) == 0.0
    assert term(BALANCE, "hold_position", falling) == 0.0
    assert term(VELOCITY, "track_speed", inputs(upright_gate=1.0, speed=0.4)) == pytest.approx(1.5)


def test_the_env_computes_the_gate_and_the_terms_from_what_the_robot_reports():
    env = gym.make("XGO/RiderVelocity-v1", randomize=False)
    env.reset(seed=4)
    task = env.unwrapped.task
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0.5, 0.3, 0.0], dtype=np.float32))
    tilt = max(abs(info["pitch"]), abs(info["roll"]))
    gate = math.exp(-((tilt / task.upright_gate_sigma) ** 2))
    speed_error = (info["speed"] - info["command"][0]) / 0.15
    assert info["reward_track_speed"] == pytest.approx(1.5 * gate * math.exp(-(speed_error**2)), rel=1e-9)
    yaw_error = (info["yaw_rate"] - info["command"][1]) / 0.4
    assert info["reward_track_yaw_rate"] == pytest.approx(0.8 * gate * math.exp(-(yaw_error**2)), rel=1e-9)
    upright = math.exp(-(info["pitch"] ** 2 + info["roll"] ** 2) / 0.15**2)
    assert info["reward_upright"] == pytest.approx(0.3 * upright, rel=1e-9)
