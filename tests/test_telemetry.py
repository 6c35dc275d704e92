"""Telemetry in Rerun: recordings written by the evaluation, the excitation, the probe and
``xgo-gym serve``, read back with Rerun's own reader."""

import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_serve import served

from xgo_gym.calibration.excitation import run_excitation, sequence
from xgo_gym.link.sim_link import SimLink
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider
from xgo_gym.telemetry import Telemetry, read_recording

ROOT = Path(__file__).resolve().parents[1]
#: What a stock robot's packets hold (its stream, and the mode and odometry read after each).
FEEDBACK_SERIES = (
    "pitch",
    "roll",
    "yaw",
    "accel/x",
    "accel/y",
    "accel/z",
    "leg/left",
    "leg/right",
    "odometry/distance",
    "mode",
    "battery",
)


@pytest.mark.slow
def test_a_simulated_evaluation_records_every_step_with_pose_and_camera(tmp_path):
    path = tmp_path / "eval.rrd"
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train" / "evaluate.py"),
            "--episodes",
            "1",
            "--steps",
            "30",
            "--families",
            "nominal,pushes",
            "--out",
            str(tmp_path / "eval"),
            "--rerun",
            str(path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    series = read_recording(path)
    for family in ("nominal", "pushes"):
        prefix = f"{family}/neutral/seed_1000/"
        for name in FEEDBACK_SERIES:
            assert len(series[prefix + "feedback/" + name]) == 30, name
        for name in ("speed", "yaw_rate", "height"):
            assert len(series[prefix + "setpoint/" + name]) == 30
        assert series[prefix + "setpoint/speed"] == [0.0] * 30  # neutral set-points: still
        assert series[prefix + "link/stale"] == [0.0] * 30
        assert len(series[prefix + "world/robot"]) == 30 and len(series[prefix + "world/camera"]) == 3
        assert max(abs(p) for p in series[prefix + "feedback/pitch"]) < 10  # degrees, not radians
    assert "telemetry: " in result.stdout


@pytest.mark.slow
def test_the_excitation_and_the_probe_record_what_they_send_and_receive(tmp_path):
    board = VirtualRider(seed=0)
    rider = Rider(SimLink(board, wire_time=True))
    path = tmp_path / "excite.rrd"
    telemetry = Telemetry(path)
    try:
        run_excitation(rider, path.parent / "excite_recordings", watchdog=None, telemetry=telemetry)
    finally:
        telemetry.close()
    series = read_recording(path)
    steps = len(sequence())
    # One packet a step but where the stock firmware's jittered stream (47 a second) left a step
    # without a fresh one: measured 987 of 1001 (the LQR's regular tick: every step).
    assert 0.97 * steps <= len(series["feedback/pitch"]) <= steps
    assert series["setpoint/speed"] == pytest.approx([float(s[0]) for s in sequence()])

    from xgo_gym.probe import probe

    probe_path = tmp_path / "probe.rrd"
    telemetry = Telemetry(probe_path)
    board = VirtualRider(seed=1)
    try:
        report = probe(Rider(SimLink(board, wire_time=True)), move=True, telemetry=telemetry)
    finally:
        telemetry.close()
    assert "profile" in report
    series = read_recording(probe_path)
    # Once read with the starting profile, once with the inferred one: the same frames.
    assert len(series["feedback/pitch"]) == len(series["probed_profile/feedback/pitch"]) > 100
    assert set(series["setpoint/speed"]) > {0.0}


@pytest.mark.slow
def test_serve_records_the_board_and_a_hardware_evaluation_records_the_robot(tmp_path):
    served_path, robot_path = tmp_path / "serve.rrd", tmp_path / "robot.rrd"
    with served("--rerun", str(served_path)) as (device, _):
        result = subprocess.run(
            [
                sys.executable,
                str(ROOT / "train" / "evaluate.py"),
                "--backend",
                "serial",
                "--port",
                device,
                "--yes",
                "--episodes",
                "1",
                "--steps",
                "50",
                "--out",
                str(tmp_path / "hw"),
                "--rerun",
                str(robot_path),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
        # The status line falls back to plain text when stdout is not a terminal: no control characters.
        assert "\x1b[" not in result.stdout
    robot = read_recording(robot_path)
    prefix = "hardware/pass_through/episode_000/"
    assert len(robot[prefix + "feedback/pitch"]) == 50 and len(robot[prefix + "setpoint/speed"]) == 50
    assert prefix + "world/robot" not in robot  # a real robot has no simulated pose
    board = read_recording(served_path)
    # The board logged every 20 ms for as long as it served (at least the episode's 1 s).
    assert len(board["feedback/pitch"]) >= 50 and len(board["world/robot"]) == len(board["feedback/pitch"])
    assert max(board["link/writes_applied"]) >= 150  # three set-points per step, 50 steps


def test_telemetry_without_a_destination_is_a_clear_error():
    from xgo_gym.errors import XgoError

    started = time.monotonic()
    with pytest.raises(XgoError, match="needs a file"):
        Telemetry(None, spawn=False)
    assert time.monotonic() - started < 1.0
