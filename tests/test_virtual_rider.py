"""The virtual Rider's fidelity targets, in simulated time, through the real client path.

Each test drives the emulated board with the project's own Rider client over a SimLink: every
command is encoded, parsed and decoded exactly as it would be for a real robot.
"""

import math

import numpy as np
import pytest

from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.registers import DEG
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import Mode, VirtualRider


@pytest.fixture
def board():
    return VirtualRider("flat", seed=3)


@pytest.fixture
def rider(board):
    client = Rider(SimLink(board))
    client.set_feedback(True)
    return client


def run(rider: Rider, seconds: float, sample=None) -> list:
    """Step through ``seconds`` of feedback packets; collect ``sample(feedback)`` of each."""
    samples = []
    steps = round(seconds / 0.02)
    for _ in range(steps):
        feedback = rider.next_feedback()
        assert feedback is not None, "the board stopped streaming"
        if sample is not None:
            samples.append(sample(feedback))
    return samples


def body_speed(board: VirtualRider) -> float:
    vx, vy = board.physics.data.qvel[0:2]
    yaw = board.feedback().yaw
    return vx * math.cos(yaw) + vy * math.sin(yaw)


def test_standing_still_for_ten_seconds(board, rider):
    pitches = run(rider, 10.0, lambda fb: fb.pitch)
    rms = math.sqrt(np.mean(np.square(pitches)))
    drift = math.hypot(*board.physics.data.qpos[0:2])
    assert rms < 1.0 * DEG
    assert drift < 0.02
    assert all(s == 1 for s in run(rider, 0.1, lambda fb: fb.status))


def test_speed_step_to_half_a_metre_per_second(board, rider):
    run(rider, 1.0)
    rider.set_speed(0.5)
    speeds = []
    for _ in range(round(4.0 / 0.02)):
        feedback = rider.next_feedback()
        assert feedback.status == 1
        speeds.append(body_speed(board))
    reached = next(i for i, v in enumerate(speeds) if v >= 0.45) * 0.02
    steady = np.mean(speeds[-50:])
    assert reached <= 1.5
    assert abs(steady - 0.5) < 0.05


def test_yaw_rate_of_ninety_degrees_per_second(board, rider):
    rider.set_yaw_rate(90 * DEG)
    run(rider, 2.0)
    rates = run(rider, 2.0, lambda fb: fb.gyro_z)
    assert np.mean(rates) == pytest.approx(90 * DEG, rel=0.10)
    assert board.physics.data.qvel[5] == pytest.approx(90 * DEG, rel=0.10)


def test_height_from_lowest_to_highest_and_back(board, rider):
    heights = {}
    for target in (0.060, 0.120, 0.060):
        rider.set_height(target)
        statuses = run(rider, 1.5, lambda fb: fb.status)
        assert all(s == 1 for s in statuses)
        heights.setdefault(target, []).append(board.physics.data.qpos[2])
    span = heights[0.120][0] - heights[0.060][0]
    assert span == pytest.approx(0.042, abs=0.004)  # the real robot's 116-158 mm
    assert heights[0.060][0] == pytest.approx(heights[0.060][1], abs=0.002)


def test_small_push_is_recovered(board, rider):
    run(rider, 0.5)
    board.physics.push(0.2)
    statuses = run(rider, 3.0, lambda fb: fb.status)
    assert all(s == 1 for s in statuses)
    assert abs(rider.latest_feedback.pitch) < 2 * DEG


def test_big_push_falls_and_action_255_stands_up(board, rider):
    run(rider, 0.5)
    board.physics.push(2.0)
    run(rider, 2.0)
    assert rider.latest_feedback.status == 0
    assert rider.read_status() == 0
    assert board.mode is Mode.FALLEN
    assert list(board.physics.data.ctrl[2:4]) == [0.0, 0.0]  # motors off
    rider.default_posture()
    run(rider, 4.0)
    assert rider.read_status() == 1
    tail = run(rider, 2.0, lambda fb: (fb.status, fb.pitch))
    assert all(status == 1 for status, _ in tail)
    assert max(abs(pitch) for _, pitch in tail) < 3 * DEG


@pytest.mark.parametrize("scene", ["flat", "slope", "rough"])
def test_every_scene_loads_and_balances(scene):
    board = VirtualRider(scene, seed=5)
    rider = Rider(SimLink(board))
    rider.set_feedback(True)
    rider.set_speed(0.3)
    statuses = run(rider, 4.0, lambda fb: fb.status)
    assert all(s == 1 for s in statuses)
    assert board.physics.data.qpos[0] > 0.8  # drove off (on the slope: up the ramp)


def test_same_seed_same_run():
    def trajectory():
        board = VirtualRider("rough", seed=9)
        rider = Rider(SimLink(board))
        rider.set_feedback(True)
        rider.set_speed(0.2)
        return run(rider, 1.0, lambda fb: (fb.pitch, fb.odometer))

    assert trajectory() == trajectory()
