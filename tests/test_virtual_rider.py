"""The virtual Rider's fidelity targets on the emulation's LQR firmware, in simulated time,
through the real client path (the stock firmware's are in test_stock_firmware.py).

Each test drives the emulated board with the project's own Rider client over a SimLink: every
command is encoded, parsed and decoded exactly as it would be for a real robot.
"""

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from xgo_gym.evaluation import fidelity
from xgo_gym.geometry import CHASSIS_ABOVE_AXLE, LEG_TRAVEL, TRACK_WIDTH, WHEEL_RADIUS
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.protocol.registers import DEG
from xgo_gym.rider import Rider
from xgo_gym.sim.actuators import HUB_COMMAND_LIMIT, HUB_TORQUE_PER_UNIT, MOTOR_NO_LOAD_SPEED
from xgo_gym.sim.model import load_model
from xgo_gym.sim.parameters import NOMINAL
from xgo_gym.sim.virtual_rider import Mode, VirtualRider

#: The firmware whose design targets these are (explicit: the default is to become the stock one).
LQR = "lqr"


@pytest.fixture
def board():
    return VirtualRider("flat", seed=3, profile=RICH_PROFILE, firmware=LQR)


@pytest.fixture
def rider(board):
    client = Rider(SimLink(board), profile=RICH_PROFILE)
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


# Each figure measured by `python train/fidelity.py` (v1, 2026-12-21, noise seed 3), held to at most
# twice that: standing pitch RMS 0.112 deg, drift 0.07 mm; speed step 90 % in 0.74 s, steady
# error 6.6 mm/s; yaw rate within 0.70 % (gyro) and 0.82 % (true); height span 41.85 mm; a
# 0.2 N s push peaks at 6.48 deg and settles to 0.05 deg.


def test_standing_still_for_ten_seconds():
    figures = fidelity.standing(firmware=LQR)
    assert figures["pitch_rms_deg"] < 0.22
    assert figures["drift_m"] < 0.00014


def test_the_model_is_the_measured_robot_and_the_constants_it_is_built_to():
    # The MJCF states each number once more; here each is held to the constant the code uses and
    # to the measurement in models/README.md.
    m = load_model("flat", 0)
    chassis, left, right = (m.body(n).id for n in ("chassis", "left_wheel", "right_wheel"))
    assert m.body_subtreemass[chassis] == pytest.approx(0.5783, abs=0.0005)  # the mass audit's 578.3 g
    for name in ("left_wheel", "right_wheel", "left_tyre", "right_tyre"):
        assert m.geom(name).size[0] == WHEEL_RADIUS == 0.0308
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    assert abs(data.xpos[left][1] - data.xpos[right][1]) == pytest.approx(TRACK_WIDTH, abs=1e-12)
    assert data.xpos[chassis][2] - data.xpos[left][2] == pytest.approx(CHASSIS_ABOVE_AXLE, abs=1e-12)
    for leg in ("left_leg", "right_leg"):
        assert tuple(m.joint(leg).range) == (0.0, LEG_TRAVEL) and tuple(m.actuator(leg).ctrlrange) == (
            0.0,
            LEG_TRAVEL,
        )
    for wheel in ("left_wheel", "right_wheel"):
        drive = m.actuator(wheel)
        assert drive.gainprm[0] == HUB_TORQUE_PER_UNIT and tuple(drive.ctrlrange) == (
            -HUB_COMMAND_LIMIT,
            HUB_COMMAND_LIMIT,
        )
        assert (
            m.actuator_delay[drive.id] == NOMINAL["drive_dead_time"]
            and drive.dynprm[0] == NOMINAL["drive_lag"]
        )
        assert m.dof_frictionloss[m.joint(wheel).dofadr[0]] == NOMINAL["wheel_friction"]
    for sensor in ("gyro", "accelerometer", "orientation"):
        assert m.sensor_delay[m.sensor(sensor).id] == NOMINAL["imu_delay"]


def test_speed_step_to_half_a_metre_per_second():
    figures = fidelity.speed_step(0.5, firmware=LQR)
    assert 0.37 <= figures["rise_90_s"] <= 1.48
    assert figures["steady_error_m_s"] < 0.03  # measured 0.0154 (python train/fidelity.py)


def test_yaw_rate_of_ninety_degrees_per_second():
    figures = fidelity.yaw_tracking(90 * DEG, firmware=LQR)
    assert figures["gyro_relative_error"] < 0.014
    assert figures["true_relative_error"] < 0.016


def test_height_from_lowest_to_highest_and_back():
    figures = fidelity.height_span(firmware=LQR)
    assert not figures["fell"]
    # The slide legs' 36 mm, less the legs' give under the body (kp 1200 N/m): measured 35.3 mm.
    assert figures["span_m"] == pytest.approx(LEG_TRAVEL, abs=0.0014)
    assert figures["return_error_m"] < 1e-4


def test_small_push_is_recovered():
    figures = fidelity.push(0.2, firmware=LQR)
    assert not figures["fell"]
    assert 3.2 < figures["peak_pitch_deg"] < 13.0
    assert figures["final_pitch_deg"] < 0.1


@pytest.mark.parametrize("height", fidelity.LIMIT_HEIGHTS)
@pytest.mark.parametrize("speed, yaw_rate", fidelity.LIMIT_COMMANDS)
def test_every_corner_of_the_set_point_range_is_driven_without_a_fall(speed, yaw_rate, height):
    """The firmware tracks the set-points scaled down to what the wheels can do with torque to
    spare (measured: the speed it reaches is within 0.04 m/s of that on the flat, 0.07 on slopes)."""
    figures = fidelity.command_at_the_limits(speed, yaw_rate, height, firmware=LQR)
    assert not figures["fell"]
    assert figures["speed"] == pytest.approx(figures["tracked_speed"], abs=0.08)
    assert figures["yaw_rate"] == pytest.approx(figures["tracked_yaw_rate"], abs=0.1)
    # 75 % of the motors' no-load rim speed
    assert abs(figures["tracked_speed"]) <= 0.75 * MOTOR_NO_LOAD_SPEED * WHEEL_RADIUS + 1e-9


@pytest.mark.parametrize("height", fidelity.LIMIT_HEIGHTS)
@pytest.mark.parametrize("slope", [6.0, -6.0])
@pytest.mark.parametrize("payload", [0.0, 0.15])
@pytest.mark.parametrize("speed, yaw_rate", fidelity.LIMIT_COMMANDS)
def test_the_corners_on_a_six_degree_slope_with_payload(speed, yaw_rate, slope, payload, height):
    """The task's slope and payload ranges at their extremes (measured: within 0.07 m/s)."""
    figures = fidelity.command_at_the_limits(speed, yaw_rate, height, slope, payload, firmware=LQR)
    assert not figures["fell"]
    assert figures["speed"] == pytest.approx(figures["tracked_speed"], abs=0.14)


@pytest.mark.parametrize("impulse", [2.0, -2.0])  # onto its back, onto its front
def test_a_fallen_robots_wheels_stop_and_its_imu_reads_gravity(impulse):
    # Measured: at rest 0.86-0.88 s after the fall, odometer creep under 0.032 mm, gravity within
    # 0.07 m/s^2 (on its back) and 0.093 (on its front).
    figures = fidelity.wheels_after_a_fall(impulse, firmware=LQR)
    assert figures["fell"]
    assert figures["rest_after_s"] < 1.5
    assert figures["odometer_creep_m"] < 6e-5
    assert figures["gravity_error_m_s2"] < 0.17


def test_big_push_falls_and_action_255_stands_up(board, rider):
    run(rider, 0.5)
    board.physics.push(2.0)
    run(rider, 2.0)
    assert rider.latest_feedback.status == 0
    assert rider.read_status() == 0
    assert board.mode is Mode.FALLEN
    # Motors off: no drive, only the hubs' drag, and by now the wheels are at rest.
    assert max(abs(c) for c in board.physics.data.ctrl[2:4]) < 1e-6
    rider.default_posture()
    run(rider, 4.0)
    assert rider.read_status() == 1
    tail = run(rider, 2.0, lambda fb: (fb.status, fb.pitch))
    assert all(status == 1 for status, _ in tail)
    assert max(abs(pitch) for _, pitch in tail) < 3 * DEG


@pytest.mark.parametrize("scene", ["flat", "slope", "rough"])
def test_every_scene_loads_and_balances(scene):
    board = VirtualRider(scene, seed=5, profile=RICH_PROFILE, firmware=LQR)
    rider = Rider(SimLink(board), profile=RICH_PROFILE)
    rider.set_feedback(True)
    rider.set_speed(0.3)
    statuses = run(rider, 4.0, lambda fb: fb.status)
    assert all(s == 1 for s in statuses)
    assert board.physics.data.qpos[0] > 0.8  # drove off (on the slope: up the ramp)


def test_same_seed_same_run():
    def trajectory():
        board = VirtualRider("rough", seed=9, profile=RICH_PROFILE, firmware=LQR)
        rider = Rider(SimLink(board), profile=RICH_PROFILE)
        rider.set_feedback(True)
        rider.set_speed(0.2)
        return run(rider, 1.0, lambda fb: (fb.pitch, fb.odometer))

    assert trajectory() == trajectory()


def test_boards_of_one_model_share_the_controller_design_and_others_get_their_own():
    from xgo_gym.sim import controller

    controller._lqr_gains.cache_clear()
    first = VirtualRider("flat", seed=1, profile=RICH_PROFILE, firmware=LQR)
    second = VirtualRider("flat", seed=2, profile=RICH_PROFILE, firmware=LQR)
    designed = controller._lqr_gains.cache_info()
    assert (designed.misses, designed.hits) == (2, 2)  # each board: both ends of the leg travel
    assert second.gain_schedule == first.gain_schedule
    first.physics.stand(LEG_TRAVEL)  # the pose of the second design
    params = first.physics.pendulum_parameters()
    weights = first.gains
    q = np.diag([weights.q_position, weights.q_pitch, weights.q_velocity, weights.q_pitch_rate])
    ad, bd = controller.discretize(*controller.pendulum_matrices(params), first.tick_time)
    uncached = controller.dlqr(ad, bd, q, np.array([[weights.r_torque]]))[0].tolist()
    high = [low + slope * LEG_TRAVEL for low, slope in zip(*first.gain_schedule)]
    # The same design, within the rounding of low + slope * travel.
    assert uncached == pytest.approx(high, rel=1e-12)

    heavier_pitch = VirtualRider("flat", seed=1, profile=RICH_PROFILE, firmware=LQR)
    heavier_pitch.gains.q_pitch *= 2.0
    heavier_pitch.design_controller()
    assert controller._lqr_gains.cache_info().misses == 4
    assert heavier_pitch.gain_schedule[0] != first.gain_schedule[0]


def test_the_measured_frequency_response_is_the_published_one():
    measured = fidelity.measured_frequency_response()
    assert [round(f, 2) for f in measured["freqs_hz"]] == [4.92, 6.37, 6.94, 7.52, 8.68, 9.84, 11.57, 13.89]
    assert (
        round(measured["rate_mag"][4] * 1e3, 2) == 8.98 and round(measured["rate_phase_deg"][-1], 1) == -153.0
    )
    assert round(measured["wheel_mag"][0] * 1e3, 2) == 12.29 and sum(measured["counts"]) == 99
    assert "LuwuDynamics/xgorider2_rl" in measured["source"] and "Apache-2.0" in measured["licence"]


def test_the_probe_measures_the_loop_it_drives_linearly_and_the_table_says_what_misses():
    # The probe is independent of the loop's noise: half the amplitude gives the same response.
    full, half = (
        fidelity.frequency_response(8.68, firmware=LQR),
        fidelity.frequency_response(8.68, amplitude=50.0, firmware=LQR),
    )
    assert full["upright"] and half["upright"]
    assert abs(half["rate"] / full["rate"] - 1) < 0.02 and abs(half["wheel"] / full["wheel"] - 1) < 0.02
    rows = {round(r["hz"], 2): r for r in fidelity.frequency_response_table(firmware=LQR)}
    # Measured (python train/fidelity.py --only frf): the published body and wheel drive give
    # 1.01-1.16 times the real pitch rate and 0.96-1.17 times its wheel speed, phases from -4.7 to
    # +14.6 deg off, and 2 of the 8 frequencies within both targets. The top one leads most: the
    # firmware's filtered pitch rate and the speed register's low-pass are not emulated.
    for row in rows.values():
        assert 0.92 < row["rate"]["magnitude_ratio"] < 1.25 and 0.9 < row["wheel"]["magnitude_ratio"] < 1.3
        assert (
            abs(row["rate"]["phase_difference_deg"]) < 20.0
            and abs(row["wheel"]["phase_difference_deg"]) < 25.0
        )
    assert sum(row["met"] for row in rows.values()) == 2
    assert rows[13.89]["wheel"]["phase_difference_deg"] > 9.0


def test_the_drive_fitted_to_the_real_response_meets_the_targets_at_six_frequencies(tmp_path):
    # docs/results/frf_fit.json is `train/calibrate.py --frf models/measured_frf.json`'s fit;
    # docs/virtual-rider.md quotes what it gives.
    root = Path(__file__).resolve().parents[1]
    fit = root / "docs/results/frf_fit.json"
    out = subprocess.run(
        [sys.executable, str(root / "train/fidelity.py"), "--only", "frf", "--firmware", LQR, "--calibration", str(fit)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "6 of 8 frequencies meet both targets" in out.stdout and "drive_lag 0.008842" in out.stdout
    both = subprocess.run(
        [sys.executable, str(root / "train/calibrate.py"), "recording.npz", "--frf", str(fit), "--out", str(tmp_path / "f.json")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert both.returncode != 0 and "without recordings" in both.stderr and not (tmp_path / "f.json").exists()


def test_a_board_restored_from_a_snapshot_goes_on_as_it_did_from_there():
    from xgo_gym.protocol.frames import encode_write
    from xgo_gym.protocol.registers import BY_NAME

    board = VirtualRider("flat", seed=4, profile=RICH_PROFILE, sensor_noise=None, firmware=LQR)
    board.receive(encode_write(BY_NAME["feedback"].address, b"\x01"))
    board.receive(encode_write(BY_NAME["speed"].address, b"\xc0"))
    board.run(0.4)
    board.take_output()
    physics = board.physics
    size = mujoco.mj_stateSize(physics.model, mujoco.mjtState.mjSTATE_INTEGRATION)
    saved_physics = np.empty(size)
    mujoco.mj_getState(physics.model, physics.data, saved_physics, mujoco.mjtState.mjSTATE_INTEGRATION)
    saved_sensors = physics.data.sensordata.copy()  # one substep behind the state, as mj_step leaves them
    saved = board.snapshot()
    board.run(0.3)
    first = board.take_output(), board.feedback(), board.odometry
    assert board.time > saved["time"] + 0.29  # the snapshot is a copy, not a view
    mujoco.mj_setState(physics.model, physics.data, saved_physics, mujoco.mjtState.mjSTATE_INTEGRATION)
    physics.data.sensordata[:] = saved_sensors
    board.restore(saved)
    assert board.time == saved["time"]
    board.run(0.3)
    assert (board.take_output(), board.feedback(), board.odometry) == first
    assert len(first[0]) > 0 and first[2][3] != 0.0  # frames were sent, the odometry ran
