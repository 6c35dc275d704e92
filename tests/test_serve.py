"""``xgo-gym serve``: the virtual Rider on a pty, for any serial client, in real time."""

import json
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from robots import ROBOTS

from xgo_gym.errors import ProfileFormatWarning
from xgo_gym.profiles import shipped_profile_path
from xgo_gym.protocol.registers import DEG
from xgo_gym.rider import Rider
from xgo_gym.server import PtyServer
from xgo_gym.sim.virtual_rider import VirtualRider


@contextmanager
def served(*args: str):
    """Run ``python -m xgo_gym serve``; yield the device path; stop it with SIGINT."""
    process = subprocess.Popen(
        [sys.executable, "-m", "xgo_gym", "serve", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        device = process.stdout.readline().strip()
        assert device.startswith("/dev/"), process.stderr.read()
        yield device, process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
        assert process.wait(timeout=10) == 0
        process.stdout.close()
        process.stderr.close()


@contextmanager
def served_in_thread(**board_options):
    """The virtual Rider on a pty, served in real time by a thread of this process, so that a
    test can watch the board (its counters, its memory) while a subprocess drives it. Yields
    (device, board, stop); ``stop()`` takes the port away (an adapter pulled out)."""
    board = VirtualRider(**board_options)
    server = PtyServer(board)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    stopped = False

    def stop() -> None:
        nonlocal stopped
        if not stopped:
            stopped = True
            server.stop()
            thread.join(timeout=10)
            server.close()

    try:
        yield server.device, board, stop
    finally:
        stop()


def wait_until(condition, deadline: float, what: str) -> None:
    """Poll ``condition()`` until it holds; fail after ``deadline`` s."""
    end = time.monotonic() + deadline
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"{what} did not happen within {deadline} s")
        time.sleep(0.01)


def until(rider: Rider, condition, deadline: float):
    """Stream feedback until ``condition(feedback)`` holds; fail after ``deadline`` s."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        feedback = rider.next_feedback(timeout=0.5)
        if feedback is not None and condition(feedback):
            return feedback
    raise AssertionError(f"the condition did not hold within {deadline} s (last: {rider.latest_feedback})")


def poll_until(read, condition, deadline: float):
    """Call ``read()`` (a read over the line, which paces the loop) until ``condition(value)``
    holds; fail after ``deadline`` s."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        value = read()
        if condition(value):
            return value
    raise AssertionError(f"the condition did not hold within {deadline} s (last value {value!r})")


@pytest.mark.slow
def test_plain_client_writes_setpoints_and_reads_attitude():
    # The rich simulation stream: the odometer and wheel speeds on every packet.
    rich = str(shipped_profile_path("rider_rich"))
    with served("--seed", "4", "--profile", rich) as (device, _):
        with Rider.open(device, profile=rich) as rider:
            assert rider.read_firmware().startswith("R")
            rider.set_feedback(True)
            rider.set_speed(0.3)
            feedback = until(rider, lambda fb: fb.odometer > 0.1, deadline=5.0)  # it drives off
            assert feedback.status == 1
            roll, pitch, yaw = rider.read_attitude()
            assert abs(roll) < 5 * DEG and abs(pitch) < 15 * DEG
            assert abs(feedback.left_wheel_speed) > 5.0  # 0.3 m/s on 30.8 mm tyres is 9.7 rad/s
        # The context manager's exit sent neutral: a new client finds it slowing to a stop.
        with Rider.open(device, profile=rich) as rider:
            rider.set_feedback(True)
            until(rider, lambda fb: abs(fb.left_wheel_speed) < 2.0, deadline=5.0)


def test_sigterm_stops_the_server_cleanly():
    with served() as (device, process):
        assert Path(device).exists()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=10) == 0


def test_console_script_is_installed():
    script = Path(sys.executable).with_name("xgo-gym")
    assert script.exists()
    result = subprocess.run([str(script), "serve", "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "pty" in result.stdout


@pytest.mark.slow
def test_the_vendors_xgolib_drives_the_simulator():
    xgolib = pytest.importorskip("xgolib.xgolib_rider")
    with served() as (device, _):
        robot = xgolib.XGO_RIDER(device)  # reads firmware and yaw, sends action 255
        try:
            assert robot.read_firmware() == "R-1.1.6"  # served as a stock robot
            assert robot.rider_read_battery() == 95
            robot.rider_move_x(0.5)  # TYPE 0x01 write, as the vendor library sends it
            # Accelerating, a balancing robot leans forward (degrees, positive forward).
            poll_until(robot.rider_read_pitch, lambda pitch: pitch > 2.0, deadline=3.0)
            robot.rider_move_x(0)  # encodes as 0x7F: the firmware's deadband stops the robot
            start = robot.rider_read_yaw()
            robot.rider_turn(90)  # deg/s, left
            poll_until(robot.rider_read_yaw, lambda yaw: (yaw - start + 180) % 360 - 180 > 30, deadline=3.0)
            roll = robot.rider_read_roll()
            assert abs(roll) < 5
        finally:
            robot.rider_turn(0)
            robot.ser.close()


def test_serve_takes_a_profile_of_the_first_published_format(tmp_path):
    # No imu_order or write_types: the keys added since load with their stated defaults.
    old = {k: v for k, v in ROBOTS["reversed_speed"].items() if k not in ("imu_order", "write_types")}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    with served("--profile", str(path)) as (device, process):
        with (
            pytest.warns(ProfileFormatWarning, match="'imu_order'"),
            Rider.open(device, profile=path) as rider,
        ):
            assert rider.read_firmware().startswith("R")
            rider.set_feedback(True)
            assert until(rider, lambda fb: fb.status == 1, deadline=5.0)
        process.send_signal(signal.SIGINT)
        process.wait(timeout=10)
        assert "written before the profile format had 'imu_order'" in process.stderr.read()
