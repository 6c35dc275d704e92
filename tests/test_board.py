"""The emulated driver board, register by register, through bytes and through the client, on the
rich simulation stream (status, wheels and gyroscope on every packet; the stock robot on the wire is
tests/test_stock.py's)."""

import math

import mujoco
import numpy as np
import pytest

from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.frames import FrameType, encode_frame, encode_read_request, encode_write
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.protocol.registers import DEG
from xgo_gym.rider import Rider
from xgo_gym.sim import DEFAULT_FIRMWARE, FIRMWARE_VERSIONS
from xgo_gym.sim.motions import ACTION_MOTIONS
from xgo_gym.sim.virtual_rider import FIRMWARE_VERSION, VirtualRider


@pytest.fixture
def board():
    return VirtualRider("flat", seed=1, profile=RICH_PROFILE)


@pytest.fixture
def rider(board):
    return Rider(SimLink(board), profile=RICH_PROFILE)


def replies(board: VirtualRider):
    return FrameParser().feed(board.take_output())


def test_power_on_registers(rider):
    assert rider.read_firmware() == FIRMWARE_VERSIONS[DEFAULT_FIRMWARE] == "R-1.1.6"  # the default firmware's
    assert Rider(SimLink(VirtualRider(firmware="lqr"))).read_firmware() == FIRMWARE_VERSION
    assert rider.read_firmware().startswith("R")
    assert rider.read_status() == 1
    assert 0 < rider.read_battery() <= 100
    roll, pitch, yaw = rider.read_attitude()
    assert abs(roll) < 1 * DEG and abs(pitch) < 1 * DEG and abs(yaw) < 1 * DEG
    ax, ay, az, gx, gy, gz = rider.read_imu()
    assert az == pytest.approx(9.81, abs=0.3)
    assert rider.read("roll_angle_int16") == pytest.approx(roll, abs=0.02 * DEG + 1e-3)


def test_read_reply_has_the_registers_own_size(board):
    board.receive(encode_read_request(0x07, 2))
    (reply,) = replies(board)
    assert (reply.type, reply.addr, len(reply.payload)) == (FrameType.READ_REPLY, 0x07, 10)


@pytest.mark.parametrize("neutral", [0x7F, 0x80, 0x81])
def test_one_lsb_around_neutral_is_zero(board, neutral):
    board.receive(encode_write(0x30, bytes([neutral])))
    board.receive(encode_write(0x32, bytes([neutral])))
    assert board.speed_setpoint == 0.0 and board.yaw_rate_setpoint == 0.0
    board.receive(encode_write(0x30, bytes([0x82])))
    assert board.speed_setpoint > 0


def test_both_write_types_work(board):
    board.receive(encode_write(0x30, b"\xc0", FrameType.WRITE))
    first = board.speed_setpoint
    board.receive(encode_write(0x30, b"\x40", FrameType.WRITE_ALT))
    assert first > 0 > board.speed_setpoint


def test_write_continues_at_the_next_address(board):
    # 0x30 speed, 0x31 (not a Rider register), 0x32 yaw rate, in one frame.
    board.receive(encode_write(0x30, b"\xa0\x00\xa0"))
    assert board.speed_setpoint > 0 and board.yaw_rate_setpoint > 0
    assert board.counters.writes_rejected == 1


def test_malformed_input_and_bad_writes_are_counted_and_ignored(board):
    board.receive(b"\x55\x00\x09\x00\x30\xff\x00\x00\xaa" + bytes(range(30)))
    assert board.parser.counters.bad_checksum == 1
    board.receive(encode_write(0x01, b"\x10"))  # battery is read-only
    board.receive(encode_write(0x3E, b"\x09"))  # no action 9
    board.receive(encode_write(0x77, b"\x01"))  # no such register
    board.receive(encode_frame(0x33, 0x30, b"\x01"))  # unknown TYPE
    board.receive(encode_read_request(0x31, 1))  # no such register
    c = board.counters
    assert (c.writes_rejected, c.frames_ignored, c.reads_rejected) == (3, 1, 1)
    assert board.speed_setpoint == 0.0 and board.motion is None
    assert board.take_output() == b""


def test_feedback_streams_at_fifty_hertz_of_simulated_time(board):
    board.receive(encode_write(0x08, b"\x01"))
    board.run(1.0)
    frames = replies(board)
    assert len(frames) == 50
    assert all(RICH_PROFILE.stream.matches(f.type, f.addr, f.payload) for f in frames)
    board.receive(encode_write(0x08, b"\x00"))
    board.run(0.2)
    assert replies(board) == []


def test_set_origin_zeroes_heading_and_odometer(board, rider):
    rider.set_feedback(True)
    rider.set_speed(0.3)
    rider.set_yaw_rate(45 * DEG)
    for _ in range(100):
        rider.next_feedback()
    before = rider.next_feedback()
    assert before.odometer > 0.2 and abs(before.yaw) > 30 * DEG
    rider.stop()
    rider.set_origin()
    after = rider.next_feedback()
    assert abs(after.odometer) < 0.02 and abs(after.yaw) < 2 * DEG


def test_battery_drains_faster_under_effort(board):
    idle = VirtualRider("flat", seed=1, profile=RICH_PROFILE, battery=1.0)
    idle.run(30.0)
    driving = VirtualRider("flat", seed=1, profile=RICH_PROFILE, battery=1.0)
    driving.receive(encode_write(0x30, b"\xff"))
    driving.run(30.0)
    assert driving.charge < idle.charge < 1.0


def test_leds_show_on_the_model(board, rider):
    rider.set_led(2, (255, 0, 0))
    rgba = board.physics.model.geom_rgba[board.physics.led_geom_ids[1]]
    assert list(rgba) == [1.0, 0.0, 0.0, 1.0]
    rider.set_led(2, (0, 0, 0))
    assert max(board.physics.model.geom_rgba[board.physics.led_geom_ids[1]][:3]) < 0.1


def twist(board: VirtualRider, angle: float) -> None:
    """Turn the robot about the vertical by hand."""
    qpos = board.physics.data.qpos
    turn = np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])
    result = np.zeros(4)
    mujoco.mju_mulQuat(result, turn, qpos[3:7].copy())
    qpos[3:7] = result


def test_heading_hold_returns_after_a_twist():
    # The emulation's LQR firmware: it can be told to let go of its heading.
    board = VirtualRider("flat", seed=1, profile=RICH_PROFILE, firmware="lqr")
    rider = Rider(SimLink(board), profile=RICH_PROFILE)
    rider.set_feedback(True)
    twist(board, 0.5)
    for _ in range(150):
        rider.next_feedback()
    assert abs(rider.latest_feedback.yaw) < 2 * DEG
    rider.set_heading_hold(False)
    twist(board, 0.5)
    for _ in range(150):
        rider.next_feedback()
    assert rider.latest_feedback.yaw == pytest.approx(0.5, abs=3 * DEG)


def test_roll_setpoint_leans_the_body(board, rider):
    rider.set_feedback(True)
    rider.set_roll(10 * DEG)
    for _ in range(100):
        rider.next_feedback()
    assert rider.latest_feedback.roll == pytest.approx(10 * DEG, abs=2.5 * DEG)
    assert rider.latest_feedback.status == 1


def test_roll_balance_levels_the_body_on_a_side_slope():
    board = VirtualRider("slope", seed=1, profile=RICH_PROFILE)
    # On the ramp, turned sideways: the ramp rises to the robot's right.
    board.reset(x=1.5, yaw=math.pi / 2)
    rider = Rider(SimLink(board), profile=RICH_PROFILE)
    rider.set_feedback(True)
    for _ in range(50):
        rider.next_feedback()
    tilted = rider.latest_feedback.roll
    rider.set_roll_balance(True)
    for _ in range(150):
        rider.next_feedback()
    assert abs(tilted) > 3 * DEG
    assert abs(rider.latest_feedback.roll) < 1.5 * DEG
    assert rider.latest_feedback.status == 1


@pytest.mark.parametrize(("register", "axis"), [("periodic_roll", "roll"), ("periodic_height", "height")])
def test_periodic_motions_rock_and_stop(board, rider, register, axis):
    rider.set_feedback(True)
    rider.write(register, 255)
    samples = []
    for _ in range(150):
        feedback = rider.next_feedback()
        samples.append(feedback.roll if axis == "roll" else board.physics.data.qpos[2])
    assert max(samples) - min(samples) > (8 * DEG if axis == "roll" else 0.008)
    rider.write(register, 0)
    for _ in range(100):
        rider.next_feedback()
    assert rider.latest_feedback.status == 1


@pytest.mark.parametrize("action", sorted(ACTION_MOTIONS))
def test_every_action_runs_to_its_end_without_a_fall(board, rider, action):
    rider.set_feedback(True)
    rider.action(action)
    duration = ACTION_MOTIONS[action][0]
    x0 = board.physics.data.qpos[0:3].copy()
    moved = 0.0
    for _ in range(round(duration / 0.02)):
        feedback = rider.next_feedback()
        assert feedback.status == 1
        moved = max(moved, float(abs(board.physics.data.qpos[0:3] - x0).max()), abs(feedback.roll))
    assert moved > 0.005  # it did something
    for _ in range(25):
        rider.next_feedback()
    assert board.motion is None
    assert board.memory[0x3E] == b"\x00"


def test_performance_mode_cycles_through_actions(board, rider):
    rider.set_performance_mode(1)
    board.run(3.5)
    assert board.motion is not None and board.motion.actions[board.motion.index] == 2
    rider.set_performance_mode(0)
    assert board.motion is None


def test_calibration_firmware_update_and_name_are_acknowledged_and_harmless(board, rider):
    rider.calibrate(True)
    assert board.calibrating
    rider.calibrate(False)
    rider.enter_firmware_update(confirm=True, timeout=0.1)
    assert board.firmware_update_requested
    rider.set_bluetooth_name("Rider7")
    assert board.bluetooth_name == "Rider7"
    board.run(2.0)
    assert board.status == 1


def test_wire_time_model_delays_replies_by_their_line_time():
    board = VirtualRider("flat", seed=1, profile=RICH_PROFILE)
    link = SimLink(board, wire_time=True)
    rider = Rider(link)
    started = board.time
    rider.read_battery()
    # 9 request bytes and 10 reply bytes at 115200 8N1, rounded up to whole 4 ms ticks.
    assert board.time - started >= 19 * 10 / 115200


def test_command_latency_delays_a_write_to_the_tick_and_not_a_read():
    board = VirtualRider("flat", seed=1, profile=RICH_PROFILE, firmware="lqr")  # its regular 4 ms tick
    board.latency = 0.104  # not a whole number of 20 ms slow-loop periods
    rider = Rider(SimLink(board), profile=RICH_PROFILE)
    rider.set_speed(0.5)
    assert rider.read_battery() == board.battery_percent  # answered at once
    board.run(0.104 - board.time)
    assert board.speed_setpoint == 0.0
    board.run(0.004)
    assert board.speed_setpoint > 0.4
    # Tracked from that tick on (its ramp has started), not from the next 20 ms slow-loop period.
    assert board.snapshot()["speed_ref"] == pytest.approx(board.gains.max_acceleration * board.tick_time)
