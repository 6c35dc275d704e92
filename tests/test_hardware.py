"""Hardware evaluation against the pty-served virtual Rider: preflight, watchdog, Ctrl-C, recordings."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fakes import Script
from test_serve import served, served_in_thread, wait_until

from xgo_gym.errors import ReadTimeoutError
from xgo_gym.hardware import EpisodeRecorder, LoopTimer, PreflightError, Watchdog, load_recording, preflight
from xgo_gym.link import SerialLink
from xgo_gym.rider import Rider

ROOT = Path(__file__).resolve().parents[1]
EVALUATE = str(ROOT / "train" / "evaluate.py")


def hardware_run(device: str, out: Path, episodes: int, steps: int, *extra: str) -> list[str]:
    """The command line of a confirmed hardware evaluation against ``device``."""
    return [
        sys.executable, EVALUATE, "--backend", "serial", "--port", device, "--yes",
        "--episodes", str(episodes), "--steps", str(steps), "--out", str(out), *extra,
    ]  # fmt: skip


def test_preflight_refuses_a_flat_battery_a_fallen_robot_and_foreign_firmware(board_factory):
    registers = {0x07: b"R-1.2.3\x00\x00\x00", 0x01: bytes([80]), 0x02: bytes([1])}
    cases = [
        ({0x01: bytes([12])}, "battery at 12 %"),
        ({0x02: bytes([0])}, "not balancing"),
        ({0x07: b"M-1.0.0\x00\x00\x00"}, "not a Rider's"),
    ]
    for change, message in cases:
        board = board_factory(Script(registers={**registers, **change}))
        with Rider(SerialLink(board.device)) as rider:
            with pytest.raises(PreflightError, match=message):
                preflight(rider, min_battery=30)
    board = board_factory(Script(registers=registers))
    with Rider(SerialLink(board.device)) as rider:
        assert preflight(rider)["battery"] == 80
    # A Rider whose version string is unlike the documented one: the operator lets it through.
    board = board_factory(Script(registers={**registers, 0x07: b" XGO-R 2.0"}))
    with Rider(SerialLink(board.device)) as rider:
        with pytest.raises(PreflightError, match="pass --firmware-prefix '' to accept any firmware"):
            preflight(rider)
        assert preflight(rider, firmware_prefix="")["firmware"] == " XGO-R 2.0"
        assert preflight(rider, firmware_prefix="XGO-R")["status"] == 1
    board = board_factory(Script(registers={k: v for k, v in registers.items() if k != 0x07}))
    with Rider(SerialLink(board.device)) as rider:
        with pytest.raises(ReadTimeoutError, match="at 0x07"):
            preflight(rider)
        assert preflight(rider, firmware_prefix="")["firmware"] is None


@pytest.mark.realtime
def test_watchdog_sends_neutral_when_the_loop_stalls(board_factory):
    board = board_factory(Script())
    with Rider(SerialLink(board.device)) as rider:
        # A generous deadline: a loaded machine's scheduling hiccups must not count as stalls.
        watchdog = Watchdog(rider, deadline=0.2)
        time.sleep(0.4)
        assert watchdog.trips == 0  # not armed before the first kick
        watchdog.kick()
        rider.set_speed(0.3)
        time.sleep(0.6)  # the "policy" hangs
        assert watchdog.trips == 1
        board.wait_for_writes(3)
        assert board.written(0x30)[-1] == b"\x80" and board.written(0x32)[-1] == b"\x80"
        for _ in range(10):  # a healthy loop does not trip it
            watchdog.kick()
            time.sleep(0.01)
        assert watchdog.trips == 1
        watchdog.close()


def test_loop_timer_reports_rate_overruns_and_jitter():
    timer = LoopTimer(period=0.02)
    timer.starts = [0.0, 0.02, 0.04, 0.10, 0.12]
    report = timer.report()
    assert report["steps"] == 5 and report["overruns"] == 1
    assert report["rate_hz"] == pytest.approx(1 / 0.03)
    assert report["max_period_ms"] == pytest.approx(60.0)


def test_recordings_round_trip(tmp_path):
    recorder = EpisodeRecorder(tmp_path, {"env_id": "x"})
    recorder.start()
    for i in range(3):
        recorder.step(np.full(18, i), np.zeros(3), 1.0, bytes([0x55, 0x00, i]))
    path = recorder.finish({"end_reason": "time limit"})
    data = load_recording(path)
    assert data["observation"].shape == (3, 18) and data["raw_frames"][2] == bytes([0x55, 0x00, 2])
    assert data["metadata"]["end_reason"] == "time limit" and data["metadata"]["env_id"] == "x"


@pytest.mark.slow
def test_hardware_evaluation_records_every_episode(tmp_path):
    with served_in_thread(seed=3) as (device, board, _):
        result = subprocess.run(
            hardware_run(device, tmp_path, 2, 40),
            capture_output=True,
            text=True,
            timeout=120,
        )
        # The end of the run left neutral set-points in the board's memory.
        assert board.memory[0x30] == b"\x80" and board.memory[0x32] == b"\x80"
    assert result.returncode == 0, result.stderr
    assert "preflight: firmware R-1.1.6" in result.stdout and "Hz" in result.stdout  # the default firmware
    for episode in range(2):
        data = load_recording(tmp_path / f"episode_{episode:03d}.npz")
        assert data["observation"].shape == (40, 15)
        frames = [f for f in data["raw_frames"] if f]  # a stale step has no frame of its own
        # The stock packet (45 bytes), and the replies that complete it: the mode (0x02, 9 bytes)
        # and the odometry (0x0B, 24 bytes).
        assert len(frames) >= 30 and all(f[:2] == b"\x55\x00" and len(f) == 45 + 9 + 24 for f in frames)
        meta = data["metadata"]
        assert meta["timing"]["steps"] == 40 and "frames_ok" in meta["link"]


@pytest.mark.slow
def test_hardware_evaluation_of_the_waypoint_task_reports_its_own_metrics(tmp_path):
    with served("--seed", "4") as (device, _):
        command = hardware_run(device, tmp_path, 1, 100, "--env-id", "XGO/RiderWaypoints-v1")
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    # Capped at 0.3 m/s, 2 s do not reach the goal of a course of metres: no success, no time.
    assert "time limit, 100 steps" in result.stdout and "  success: 0.000 " in result.stdout
    assert "max_tilt_deg" in result.stdout and "speed_rmse" not in result.stdout
    meta = load_recording(tmp_path / "episode_000.npz")["metadata"]
    assert meta["env_id"] == "XGO/RiderWaypoints-v1"


@pytest.mark.slow
def test_hardware_evaluation_asks_for_confirmation(tmp_path):
    with served() as (device, _):
        result = subprocess.run(
            [sys.executable, EVALUATE, "--backend", "serial", "--port", device, "--out", str(tmp_path)],
            input="no\n",
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 1 and "not confirmed" in result.stdout
        foreign = subprocess.run(
            [*hardware_run(device, tmp_path, 1, 10), "--firmware-prefix", "M"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert foreign.returncode == 1 and "is not a Rider's (it should start with 'M')" in foreign.stderr
    assert not list(tmp_path.glob("*.npz"))


@pytest.mark.slow
def test_ctrl_c_stops_the_robot_and_keeps_the_recording(tmp_path):
    with served_in_thread() as (device, board, _):
        # Started with SIGINT ignored, as a background job inherits it (`cmd &` in a script, and
        # so under some CI runners): the run must stop on SIGINT all the same.
        process = subprocess.Popen(
            [
                "sh",
                "-c",
                'trap "" INT; exec "$@"',
                "sh",
                *hardware_run(
                    device,
                    tmp_path / "rec",
                    1,
                    5000,
                    "--max-speed",
                    "0.3",
                    "--policy",
                    str(write_driving_policy(tmp_path)),
                ),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # Three set-point writes a step (and 7 to start): 27 steps of driving, the run under way.
        wait_until(lambda: board.counters.writes_applied > 90, deadline=30, what="27 steps of driving")
        assert process.poll() is None, "the run ended before Ctrl-C:\n" + "".join(process.communicate())
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=30)
        assert process.returncode == 130, out + err
        assert "interrupted" in out
        data = load_recording(tmp_path / "rec" / "episode_000.npz")
        assert 20 < len(data["observation"]) < 5000
        # The robot was left on neutral set-points (the board's memory: a stock robot answers no
        # read of a set-point register).
        assert board.memory[0x30] == b"\x80" and board.memory[0x32] == b"\x80"


def write_driving_policy(folder: Path) -> Path:
    """An exported policy that always drives forward at full action."""
    from xgo_gym.deploy import ExportedPolicy

    policy = ExportedPolicy(
        [(np.zeros((3, 15)), np.array([5.0, 0.0, 0.0]))],
        "tanh",
        False,
        np.zeros(15),
        np.ones(15),
        0.0,
        10.0,
        -np.ones(3),
        np.ones(3),
        {"env_id": "XGO/RiderBalance-v1", "observation_set": "stock"},
    )
    path = folder / "drive.json"
    policy.save(path)
    return path


@pytest.mark.slow
def test_replay_reruns_a_recording_in_simulation(tmp_path):
    recorder = EpisodeRecorder(
        tmp_path, {"env_id": "XGO/RiderBalance-v1", "seed": 0, "observation_set": "stock"}
    )
    import gymnasium as gym

    env = gym.make("XGO/RiderBalance-v1", randomize=False)
    obs, _ = env.reset(seed=0)
    recorder.start()
    for i in range(60):
        action = np.array([0.5 if i < 30 else 0.0, 0.0, 0.0], dtype=np.float32)
        obs, reward, _, _, info = env.step(action)
        recorder.step(obs, info["applied_action"], reward, env.unwrapped.rider.latest_feedback_bytes)
    path = recorder.finish({"seed": 0})
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train" / "replay.py"),
            str(path),
            "--out",
            str(tmp_path / "r.png"),
            "--video",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    # Replaying a simulated recording in the same deterministic simulation matches it closely.
    odometer = float(result.stdout.split("RMS difference, odometer (m): ")[1].split()[0])
    # Measured 0.0047 m: the recorded side is what the host computed from the stock odometry,
    # the simulated side the simulator's truth.
    assert odometer < 0.01
    assert (tmp_path / "r.png").stat().st_size > 5000
    # The video: the replay's frames on the left, the signal plot with a moving red cursor on the right.
    import imageio.v3 as iio

    frames = iio.imread(path.with_suffix(".replay.mp4"))
    assert frames.shape[0] == 60 and frames.shape[1] == 240 and frames.shape[2] > 320 + 200

    def cursor(frame) -> float:
        panel = frame[:, 320:].astype(int)
        red = (panel[..., 0] > 180) & (panel[..., 1] < 100) & (panel[..., 2] < 100)
        return float(np.nonzero(red.any(axis=0))[0].mean())

    assert cursor(frames[5]) < cursor(frames[30]) < cursor(frames[55])


@pytest.mark.realtime
@pytest.mark.slow
def test_watchdog_trips_inside_a_hardware_run_when_the_policy_stalls(tmp_path):
    import argparse

    from xgo_gym.evaluation.hardware_run import run_hardware

    calls = {"n": 0}

    def slow_policy(obs):
        calls["n"] += 1
        if calls["n"] == 10:
            time.sleep(0.3)  # a stalled policy: five feedback periods without a command
        return np.array([1.0, 0.0, 0.0], dtype=np.float32)

    with served() as (device, _):
        args = argparse.Namespace(
            port=device,
            steps=30,
            episodes=1,
            seed=0,
            yes=True,
            out=str(tmp_path),
            baud=115200,
            min_battery=30,
            firmware_prefix="R",
            max_speed=0.3,
            max_yaw_rate=1.0,
            watchdog=0.06,
            robot_profile=None,
            feedback="auto",
        )
        assert run_hardware(args, "XGO/RiderBalance-v1", "slow", slow_policy) == 0
    meta = json.loads((tmp_path / "episode_000.json").read_text())
    assert meta["watchdog_trips"] >= 1
    assert meta["timing"]["overruns"] >= 1 and meta["timing"]["max_period_ms"] > 250
