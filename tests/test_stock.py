"""The stock Rider (firmware R-1.1.6) on the wire, as the virtual Rider serves it: the bare stream,
0x65 = acceleration then attitude, reads that never span, silence for what cannot be read, 0x0B
odometry with the stock arithmetic, the 0xA0 / 0xA1 limits and the modes; the host's estimates
that stand in for the gyroscope and the wheels; and bad input about all of it."""

import math
import struct
import time
from contextlib import contextmanager

import gymnasium as gym
import numpy as np
import pytest
from robots import STOCK

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.envs.estimators import StockMotionEstimator
from xgo_gym.errors import ProfileError
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.frames import FrameType, encode_read_request, encode_write
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.protocol.registers import DEG, RiderMode
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider

PROFILE = RobotProfile.from_dict(STOCK)


@pytest.fixture
def board():
    return VirtualRider("flat", seed=3, profile=PROFILE)


def read_replies(board: VirtualRider, addr: int, count: int):
    board.receive(encode_read_request(addr, count))
    board.run(0.004)
    return [f for f in FrameParser().feed(board.take_output()) if f.type == FrameType.READ_REPLY]


def test_the_stream_is_the_bare_45_byte_packet_at_47_per_second(board):
    board.receive(encode_write(0x08, b"\x01"))
    board.run(2.0)
    data = board.take_output()
    assert len(data) % 45 == 0
    packets = [data[i : i + 45] for i in range(0, len(data), 45)]
    assert all(p[:2] == b"\x55\x00" and p[-2:] == b"\x00\xaa" for p in packets)
    assert len(packets) == pytest.approx(2.0 * 47, abs=1)
    battery, *floats = struct.unpack("<B10f", packets[-1][2:-2])
    leg12, leg22, roll, pitch, yaw, ax, ay, az, odom_x, odom_y = floats
    assert 0 < battery <= 100
    assert abs(roll) < 2 and abs(pitch) < 5  # degrees
    assert az == pytest.approx(9.8, abs=0.5)  # m/s^2
    assert abs(leg12 - leg22) < 0.5 and 10 < leg12 < 40  # degrees, the legs at mid height


def test_reads_answer_their_own_register_only_and_unreadable_addresses_get_no_reply(board):
    # A read of 12 bytes at roll (0x62) answers roll's 4 bytes: stock reads never span.
    (reply,) = read_replies(board, 0x62, 12)
    assert reply.addr == 0x62 and len(reply.payload) == 4
    # 0x65 is acceleration then attitude (degrees): its second triple is what 0x62-0x64 read.
    (imu,) = read_replies(board, 0x65, 24)
    ax, ay, az, roll, pitch, yaw = struct.unpack("<6f", imu.payload)
    (pitch_reply,) = read_replies(board, 0x63, 4)
    assert pitch == pytest.approx(struct.unpack("<f", pitch_reply.payload)[0], abs=0.2)
    assert az == pytest.approx(9.8, abs=0.5)
    # Write-only and unknown addresses: silence, counted.
    rejected = board.counters.reads_rejected
    assert read_replies(board, 0x30, 1) == [] and read_replies(board, 0x08, 1) == []
    assert read_replies(board, 0x0C, 1) == []
    assert board.counters.reads_rejected == rejected + 3


def test_the_client_reads_the_stock_registers_and_polls_without_a_gyroscope(board):
    rider = Rider(SimLink(board), profile=PROFILE)
    x, y, heading, distance = rider.read("odometry")
    assert (x, y, heading, distance) == (0.0, 0.0, 0.0, 0.0)
    feedback = rider.read_feedback_polled()
    assert rider.span_reads is False
    assert math.isnan(feedback.gyro_x) and math.isnan(feedback.gyro_z)
    assert feedback.pitch == pytest.approx(rider.read("pitch_angle"), abs=0.01)
    assert feedback.status == RiderMode.BALANCING


def test_stock_odometry_keeps_its_quirks(board):
    rider = Rider(SimLink(board), profile=PROFILE)
    rider.set_speed(0.3)
    rider.wait(1.5)
    x, y, heading, distance = rider.read("odometry")
    truth = board.odometry
    assert (x, y, distance) == pytest.approx((truth[0], truth[1], truth[3]), rel=1e-6)
    # The distance integrates (encoder position + speed register) / 2 over time: it is not metres,
    # and it runs backwards when driving forward (the mirrored right encoder counts down).
    assert distance < -5.0
    # Heading holds, so the yaw is a fraction of a degree: the degrees handed to cos() barely turn
    # x away from the distance, and y stays small beside it.
    assert abs(heading) < 2 * DEG and x == pytest.approx(distance, rel=0.02)
    # The speed register reads 0.275 of the true rim speed (a bench measurement).
    rim_speed_mm = board.sample[12] * 27.5
    assert board.snapshot()["speed_register"] == pytest.approx(0.275 * rim_speed_mm, rel=0.15)


def test_the_limits_scale_the_forward_and_turn_set_points(board):
    rider = Rider(SimLink(board), profile=PROFILE)
    rider.set_speed(0.3)
    full = board.speed_setpoint
    rider.write("max_forward", 51)  # a fifth of the range
    assert board.speed_setpoint == pytest.approx(full * 51 / 255)
    rider.set_yaw_rate(1.0)
    rider.write("max_turn", 0)
    assert board.yaw_rate_setpoint == 0.0


@pytest.mark.parametrize("firmware", ["lqr", "stock"])
def test_the_board_waits_upright_in_mode_253_then_balances(firmware):
    board = VirtualRider("flat", seed=3, profile=PROFILE, firmware=firmware)
    rider = Rider(SimLink(board), profile=PROFILE)
    board.wait_upright(0.5)
    assert rider.read_status() == RiderMode.WAITING_UPRIGHT
    rider.set_speed(0.5)  # ignored while it waits
    rider.wait(0.3)
    assert rider.read_status() == 253 and abs(board.physics.forward_velocity()) < 0.05
    rider.wait(0.3)
    assert rider.read_status() == RiderMode.BALANCING
    assert RiderMode.describe(253) == "mode 253 (waiting upright)"
    assert RiderMode.describe(7) == "mode 7, which no firmware documents"


def test_a_stock_robot_in_simulation_runs_the_stock_set_with_finite_rewards():
    env = gym.make("XGO/RiderBalance-v1", robot_profile=PROFILE, observation_set="stock")
    obs, info = env.reset(seed=0)
    assert env.unwrapped.feedback_source == "stream"
    rewards = []
    for _ in range(100):
        obs, reward, terminated, truncated, info = env.step(np.array([0.6, 0.0, 0.0], dtype=np.float32))
        rewards.append(reward)
    assert np.isfinite(rewards).all() and not terminated
    motion = env.unwrapped.observation_structure["motion"]
    displacement, speed = obs[motion]
    # The host's estimate of the forward motion, from the stream's odometry alone, against the
    # simulator's truth (measured: 0.21 m estimated against 0.20 m; 0.40 m/s against 0.37 m/s).
    assert displacement == pytest.approx(info["forward_displacement"], abs=0.03)
    assert speed == pytest.approx(info["forward_velocity"], abs=0.12)
    env.close()


def test_the_estimator_differences_the_odometry_and_restarts_after_a_gap():
    estimator = StockMotionEstimator(0.0275, 0.098)
    # The distance as the stock firmware builds it, at 47 packets a second: s = 200 (still).
    for k in range(20):
        estimator.update(0.001 * k, 0.0, 200.0 * k / 47.0, k / 47.0)
    assert estimator.pitch_rate == pytest.approx(0.047, rel=0.05)
    assert estimator.displacement == pytest.approx(0.0, abs=1e-12)
    assert estimator.speed == pytest.approx(0.0, abs=1e-9)
    # Then a wheel turn a second forward: the right encoder counts down 1024 ticks a second, the
    # left wheel's speed register reads 0.275 of the rim speed in mm/s. s is half their sum; the
    # distance adds its mean over each interval (its value at the interval's middle).
    turn = 2 * math.pi * 0.0275  # m
    register = 0.275 * 1000.0 * turn
    distance = 200.0 * 19 / 47.0
    for k in range(20, 67):
        middle = (k - 19.5) / 47.0
        distance += 0.5 * (400.0 - 1024.0 * middle + register) / 47.0
        estimator.update(0.0, 0.0, distance, k / 47.0)
    assert estimator.speed == pytest.approx(turn, rel=0.02)
    assert estimator.displacement == pytest.approx(turn, rel=0.02)  # after 47 intervals: 1 s
    estimator.update(0.0, 0.0, 0.0, 20.0)  # a gap of seconds: start again
    assert estimator.pitch_rate == 0.0 and estimator.displacement == 0.0


@pytest.mark.parametrize(
    "change, message",
    [
        ({"imu_order": "accel_quaternion"}, "'imu_order' must be one of"),
        ({"read_replies": "sometimes"}, "'read_replies' must be one of"),
    ],
)
def test_a_profile_with_an_unknown_0x65_layout_or_read_rule_is_a_clear_error(change, message):
    started = time.monotonic()
    with pytest.raises(ProfileError, match=message):
        RobotProfile.from_dict({**STOCK, **change})
    assert time.monotonic() - started < 1.0


def test_a_stock_robot_refuses_the_sets_it_cannot_feed_and_names_the_one_it_can():
    with pytest.raises(xgo_gym.errors.FeedbackError, match="'gyro_x'.*use observation_set='stock'"):
        gym.make("XGO/RiderBalance-v1", robot_profile=PROFILE, observation_set="documented")


@contextmanager
def served_stock_env(tmp_path, upright_wait: str, ready_timeout: float):
    """The serial env against the virtual Rider served as a stock robot on a pty, powered on in mode
    253 for ``upright_wait`` s."""
    from test_serve import served

    profile = PROFILE.save(tmp_path / "stock.json")
    with served("--profile", str(profile), "--upright-wait", upright_wait) as (device, _):
        env = gym.make(
            "XGO/RiderBalance-v1",
            backend="serial",
            port=device,
            robot_profile=str(profile),
            observation_set="stock",
            ready_timeout=ready_timeout,
        )
        try:
            yield env
        finally:
            env.close()


@pytest.mark.slow
def test_over_a_pty_the_serial_env_waits_out_the_stock_start_and_runs_the_stock_set(tmp_path):
    with served_stock_env(tmp_path, "1.5", ready_timeout=5.0) as env:
        started = time.monotonic()
        obs, info = env.reset(seed=0)
        # Mode 253 for 1.5 s of the board's time, which a pty serves in real time.
        assert 1.2 < time.monotonic() - started < 5.0
        assert info["feedback_source"] == "stream"
        for _ in range(25):
            obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
            assert np.isfinite(reward) and not terminated


@pytest.mark.slow
def test_a_reset_that_outlasts_the_stock_start_names_the_mode(tmp_path):
    with served_stock_env(tmp_path, "30", ready_timeout=0.5) as env:
        with pytest.raises(
            xgo_gym.errors.RobotNotReadyError, match=r"still reports mode 253 \(waiting upright\)"
        ):
            env.reset(seed=0)


@pytest.mark.slow
def test_the_probe_waits_out_the_stock_start_before_it_moves():
    import xgo_gym.probe as probing

    board = VirtualRider("flat", seed=0, profile=PROFILE)
    board.wait_upright(1.0)
    rider = Rider(SimLink(board, wire_time=True))  # on simulated time: the wait takes no wall time
    report = probing.probe(rider, move=True)
    assert report["read_only"]["status"] == RiderMode.BALANCING and "profile" in report
    assert report["profile"].imu_order == "accel_attitude"
    board = VirtualRider("flat", seed=0, profile=PROFILE)
    board.wait_upright(30.0)  # never calibrated within the probe's 10 s
    with pytest.raises(
        xgo_gym.errors.ProbeError, match=r"mode 253 \(waiting upright\) for 10 s: hold the robot upright"
    ):
        probing.probe(Rider(SimLink(board)), move=True)
