"""The stock firmware R-1.1.6 in the virtual Rider (``firmware="stock"``): its jittered tick and
stream, its command filters, the cascade balancing, driving and holding its position, its fall
quirk, and where it is refused. Bounds are about twice the figures measured on 2026-12-24."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import xgo_gym  # noqa: F401 - registers the ids
from xgo_gym.calibration.frequency_response import (
    frequency_response,
    measured_frequency_response,
    response_ratios,
)
from xgo_gym.errors import XgoError
from xgo_gym.protocol.frames import encode_write
from xgo_gym.protocol.registers import BY_NAME, DEG
from xgo_gym.sim.virtual_rider import Mode, VirtualRider

STOCK = "stock"


def _write(board: VirtualRider, name: str, byte: int) -> None:
    board.receive(encode_write(BY_NAME[name].address, bytes((byte,))))


def test_the_stock_tick_averages_its_period_in_4_6_and_8_ms_and_the_stream_keeps_47_a_second():
    board = VirtualRider(firmware="stock", seed=3)
    _write(board, "feedback", 1)
    durations = []
    while board.time < 10.0:
        start = board.time
        board.tick()
        durations.append(board.time - start)
    assert set(np.round(np.array(durations) * 1000.0, 6)) == {4.0, 6.0, 8.0}
    assert np.mean(durations) == pytest.approx(board.tick_period, abs=0.0002)  # measured 5.88 ms
    frames = len(board.take_output()) / 45  # the stock stream's bare 45-byte frames
    assert frames == pytest.approx(47 * board.time, abs=2)  # measured 470 in 10 s
    with pytest.raises(XgoError, match="tick period"):
        board.tick_period = 0.010


def test_the_stock_forward_command_is_low_passed_and_slewed_at_most_5_units_a_call():
    board = VirtualRider(firmware="stock", seed=1)
    _write(board, "speed", 255)
    filtered = []
    for _ in range(400):
        board.tick()
        filtered.append(board.snapshot()["commands"][2])
    steps = np.diff(filtered)
    assert steps.max() == pytest.approx(5.0) and steps.min() >= 0.0
    assert filtered[-1] == pytest.approx(210.0, abs=1e-3)  # 0xA0's default range, reached


def test_the_stock_firmware_meets_its_measured_fidelity_figures():
    """``python train/fidelity.py --only scenarios`` (docs/results/fidelity.md, noise seed 3):
    standing pitch RMS 0.128 deg, drift 14.1 mm; 0.5 m/s reached to 90 % in 1.52 s, 0.123 m/s off;
    90 deg/s within 27.1 % (gyro) and 12.8 % (true); 48.6 mm of height span; a 0.2 N s push peaks
    at 10.8 deg, settles to 0.25 deg. Held to about twice those."""
    from xgo_gym.evaluation import fidelity

    standing = fidelity.standing(firmware=STOCK)
    assert standing["pitch_rms_deg"] < 0.26 and standing["drift_m"] < 0.03
    step = fidelity.speed_step(0.5, firmware=STOCK)
    assert 0.76 <= step["rise_90_s"] <= 3.0 and step["steady_error_m_s"] < 0.25
    yaw = fidelity.yaw_tracking(90 * DEG, firmware=STOCK)
    assert yaw["gyro_relative_error"] < 0.55 and yaw["true_relative_error"] < 0.26
    height = fidelity.height_span(firmware=STOCK)
    assert not height["fell"] and 0.024 < height["span_m"] < 0.097 and height["return_error_m"] < 0.0035
    push = fidelity.push(0.2, firmware=STOCK)
    assert not push["fell"] and 5.4 < push["peak_pitch_deg"] < 21.7 and push["final_pitch_deg"] < 0.5


@pytest.mark.parametrize("impulse", [2.0, -2.0])  # onto its back, onto its front
def test_a_knocked_over_stock_robot_stops_its_wheels_and_its_attitude_is_its_own_estimate(impulse):
    from xgo_gym.evaluation import fidelity

    figures = fidelity.wheels_after_a_fall(impulse, firmware=STOCK)
    # Measured: at rest 0.22 s after its fall (the runaway guard's), odometer creep 57 and 48 mm.
    assert figures["fell"] and figures["rest_after_s"] < 0.44 and figures["odometer_creep_m"] < 0.12
    # The stock fusion's accelerometer angles are atan(a / a_z), not atan2: a robot on its back
    # or face reports an attitude its gravity disagrees with (measured 15.9 and 14.1 m/s^2 off).
    assert figures["gravity_error_m_s2"] > 7.0


@pytest.mark.parametrize("scene, reached", [("flat", 1.13), ("slope", 0.53), ("rough", 0.94)])
def test_every_scene_loads_and_the_stock_firmware_balances_and_drives_on_it(scene, reached):
    from xgo_gym.link.sim_link import SimLink
    from xgo_gym.protocol.profile import RICH_PROFILE
    from xgo_gym.rider import Rider

    def run():
        board = VirtualRider(scene, seed=5, profile=RICH_PROFILE, firmware=STOCK)
        rider = Rider(SimLink(board), profile=RICH_PROFILE)
        rider.set_feedback(True)
        rider.set_speed(0.3)
        statuses = [rider.next_feedback().status for _ in range(200)]
        return statuses, board.physics.data.qpos[0]

    statuses, x = run()
    assert set(statuses) == {1.0}
    # Measured (m in 4 s): 1.13 flat, 0.94 rough; up the 5 deg ramp the speed loop's lean is not
    # enough to keep 0.3 m/s, 0.53 m. The same seed drives the same run.
    assert reached / 2 < x < reached * 1.5
    assert run() == (statuses, x)


def test_the_stock_cascade_balances_and_its_position_hold_keeps_it_in_place():
    board = VirtualRider(firmware="stock", seed=2)
    while board.time < 20.0:
        board.tick()
    assert board.mode is Mode.BALANCING
    assert board.snapshot()["hold"][0] == 2.0  # holding, after standing still for 0.5 s
    assert abs(board.physics.position()[0]) < 0.009  # measured 4.4 mm in 20 s


def test_the_stock_cascade_drives_and_turns_as_commanded():
    board = VirtualRider(firmware="stock", seed=1)
    _write(board, "speed", 200)
    board.run(6.0)
    # A P cascade on a drive that must overcome its own damping settles beyond its target:
    # measured 0.914 m/s and a register of 226 against the 119 commanded.
    assert 0.45 < board.physics.forward_velocity() < 1.8
    board = VirtualRider(firmware="stock", seed=1)
    _write(board, "yaw_rate", 200)
    board.run(4.0)
    assert 71.0 < board.physics.yaw_rate() / DEG < 285.0  # measured 152 deg/s for 171 commanded


@pytest.mark.parametrize(
    "byte, speed",
    [(128, 0.0), (153, -0.136), (179, 0.151)],  # neutral, 0.3 and 0.6 m/s uphill: measured m/s
)
def test_on_a_slope_the_stock_speed_loop_is_p_only_and_only_its_position_hold_stands_still(byte, speed):
    # The speed PI's integral is held to +-100 units: at ki 7.33e-4, 0.07 deg of pitch. So on a
    # 6 deg slope a set-point settles off its target: 0.3 m/s uphill rolls down, 0.6 m/s climbs
    # (holding still takes about 0.45 m/s, the reason for the balance task's max_speed of 1 m/s);
    # neutral set-points hold the place the position hold latched after the first slide.
    board = VirtualRider(firmware=STOCK, seed=1)
    board.physics.set_slope(6.0 * DEG, heading=0.0)
    board.reset(yaw=0.0)
    _write(board, "speed", byte)
    board.run(3.0)
    start = board.physics.position()[0]
    board.run(5.0)
    velocity = board.physics.forward_velocity()
    if speed == 0.0:
        assert board.snapshot()["hold"][0] == 2.0
        assert abs(board.physics.position()[0] - start) < 0.01  # measured 3 mm in 5 s
        assert abs(velocity) < 0.01
    else:  # within a factor of 2 of the measured, in its direction
        assert 0.5 < velocity / speed < 2.0


def test_the_stock_cascade_rights_itself_from_beyond_the_balance_tasks_tilt_limit():
    from xgo_gym.evaluation.fidelity import push

    limit = gym.make("XGO/RiderBalance-v1").unwrapped.task.max_tilt
    recovered, fallen = push(1.4, firmware=STOCK), push(1.6, firmware=STOCK)
    # Measured: a 49 deg peak after 1.4 N s, upright again; 1.6 N s tumbles it. The task ends an
    # episode short of the tilt the robot still rights itself from.
    assert not recovered["fell"] and recovered["final_pitch_deg"] < 4.0
    assert math.degrees(limit) < recovered["peak_pitch_deg"] < 60.0
    assert fallen["fell"]


@pytest.mark.parametrize("play, moved", [(0.0, (0.99, 3.95, 0.0)), (0.002, (0.0, 2.0, 2.0))])
def test_the_leg_linkages_backlash_swallows_a_small_height_change_and_holds_on_the_way_back(play, moved):
    # Height bytes +7, +28 and back to neutral: about 1 mm, 4 mm and 0 of leg extension. Within
    # the 2 mm of play the legs do not move; beyond, they lag the target by it, and on the way
    # back they stay where the linkage left them. Measured (mm): 0.99, 3.95, 0.00 without play;
    # 0.00, 2.01, 2.01 with it.
    board = VirtualRider(firmware=STOCK, seed=1)
    board.leg_backlash = play
    legs = list(board.physics.leg_actuators)
    board.run(2.0)
    start = board.physics.data.ctrl[legs].copy()
    for byte, extension in zip((135, 156, 128), moved):
        _write(board, "height", byte)
        board.run(3.0)
        assert board.physics.data.ctrl[legs] - start == pytest.approx([extension / 1000] * 2, abs=0.00015)


def test_a_stock_robot_fallen_forward_drives_its_wheels_until_the_runaway_guard_stops_them():
    board = VirtualRider(firmware="stock", seed=4)
    board.run(2.0)
    board.physics.push(2.0)
    board.run(1.5)
    # Its tilt check needs the roll beyond 60 deg as well: lying on its face it does not trip.
    assert board.mode is Mode.BALANCING and abs(board.snapshot()["wheel_commands"][0]) >= 701
    # Measured: stopped 2.78 s after the push, 350 calls of the runaway guard (seeds 3, 5 and 6:
    # 2.63, 2.13 and 2.66 s).
    board.run(2.5)
    assert (
        board.mode is Mode.FALLEN and not board.physics.data.ctrl[list(board.physics.wheel_actuators)].any()
    )


def test_the_stock_frequency_response_is_the_measured_one_at_its_second_bin():
    measured = measured_frequency_response()
    i = 1  # 6.37 Hz, measured: pitch rate 1.01 at +2.3 deg, wheel 0.96 at -4.4 deg
    simulated = frequency_response(measured["freqs_hz"][i], firmware="stock")
    assert simulated["upright"]
    for ratio in response_ratios(simulated, measured, i):
        assert abs(abs(ratio) - 1.0) <= 0.09 and abs(np.degrees(np.angle(ratio))) <= 9.0


def test_stock_boards_batch_bitwise_and_the_firmware_is_named_or_refused(monkeypatch):
    from test_batched import _compare

    from xgo_gym.envs import workers

    monkeypatch.setattr(workers, "MIN_BATCH", 2)  # a batch of three, as bitwise as a larger one
    # The tasks' own randomization, the stock tick's plans, autoresets: as the envs one by one.
    reference, batched, ends = _compare("XGO/RiderBalance-v1", 3, 80, firmware="stock", max_episode_steps=30)
    assert batched.shared.local.refusal is None and ends >= 6
    reference.close(), batched.close()
    with pytest.raises(XgoError, match="firmware must be one of"):
        gym.make("XGO/RiderBalance-v1", firmware="R-1.1.6")
    with pytest.raises(XgoError, match="a real robot runs its own"):
        gym.make("XGO/RiderBalance-v1", backend="serial", port="loop://", firmware="stock")


def test_the_stock_firmware_flips_at_full_speed_and_turn_on_a_slope_and_not_on_the_flat():
    # docs/results/fidelity.md: 41 of 105 runs at the protocol's corners end in a fall on
    # the stock firmware, 4 on the flat at the lowest height; this one fell with every tick draw
    # tried, and the flat at mid height never did.
    from xgo_gym.evaluation.fidelity import command_at_the_limits

    assert command_at_the_limits(1.5, 6.28, 0.090, slope_deg=6.0, firmware="stock")["fell"] == 1.0
    flat = command_at_the_limits(1.5, 6.28, 0.090, firmware="stock")
    assert flat["fell"] == 0.0 and flat["yaw_rate"] > 2.2  # measured 4.35 rad/s


def test_a_tumbled_stock_robot_reports_its_unwrapped_pitch_and_the_client_keeps_taking_it():
    from xgo_gym.evaluation.fidelity import wheels_after_a_fall
    from xgo_gym.protocol.feedback import Feedback
    from xgo_gym.protocol.plausibility import PlausibilityCheck

    # Through the client: every packet after the fall arrives (none is judged implausible).
    assert wheels_after_a_fall(firmware="stock")["fell"] == 1.0
    check = PlausibilityCheck({"pitch"})
    assert check.accept(Feedback(pitch=293.7 * DEG), 0.0)  # the most, after a 2 N s push
    check.reset()
    assert not check.accept(Feedback(pitch=1e6), 0.0)  # garbage stays garbage


def test_a_stock_robots_recordings_are_replayed_on_the_stock_firmware_and_its_fit_serves_it(tmp_path):
    from xgo_gym.calibration.fit_file import load_calibration
    from xgo_gym.calibration.hidden_robots import record_hidden
    from xgo_gym.calibration.recordings import check_same_robot, load_excitation
    from xgo_gym.calibration.replay import Replayer
    from xgo_gym.errors import CalibrationError, RecordingError

    stock = load_excitation(record_hidden(tmp_path / "stock", [], seeds=[0], firmware="stock")[0])
    lqr = load_excitation(record_hidden(tmp_path / "lqr", [], seeds=[0])[0])
    assert (stock.firmware, lqr.firmware) == ("stock", "lqr")  # from the firmware string read at preflight
    with pytest.raises(RecordingError, match="firmware"):
        check_same_robot([stock, lqr])
    replayer = Replayer(stock.profile, firmware="stock")
    first, again = (replayer.run(stock.setpoints[:200], {}) for _ in range(2))
    assert np.array_equal(first, again, equal_nan=True)  # the same ticks: a replay is one robot
    assert replayer.board.firmware == "R-1.1.6"
    fitted = {"parameters": {"latency": {"value": 0.02, "low": 0.01, "high": 0.03}}, "firmware": "stock"}
    assert load_calibration(fitted).firmware == "stock"
    env = gym.make("XGO/RiderBalance-v1", calibration=fitted)
    env.reset(seed=0)
    assert env.unwrapped.backend.board.firmware_kind == "stock"
    env.close()
    with pytest.raises(CalibrationError, match="firmware"):
        load_calibration({**fitted, "firmware": "RL"})
