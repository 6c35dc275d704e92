"""Bad input as a new user would try it: each a clear ``XgoError`` within a second, robot left neutral."""

import json
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import xgo_gym  # noqa: F401
from xgo_gym.deploy import ExportedPolicy, PolicyFileError
from xgo_gym.envs.tasks import TaskFileError, load_task
from xgo_gym.errors import ActionError, ProtocolError, SimulationError, XgoError
from xgo_gym.link.sim_link import SimLink
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider

ROOT = Path(__file__).resolve().parents[1]
BALANCE = (ROOT / "envs" / "rider_balance_v1.toml").read_text()


class within_a_second:
    def __enter__(self):
        self.started = time.monotonic()

    def __exit__(self, *exc):
        assert time.monotonic() - self.started < 1.0


def task_file(tmp_path, old: str, new: str) -> Path:
    assert old in BALANCE
    path = tmp_path / "task.toml"
    path.write_text(BALANCE.replace(old, new))
    return path


def test_a_negative_payload_is_refused_instead_of_hanging_reset():
    with within_a_second(), pytest.raises(TaskFileError, match=r"payload_mass .* within \[0, 0.5\]"):
        gym.make("XGO/RiderBalance-v1", randomization={"payload_mass": [-5, -4]})


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "payload_mass = [0.0, 0.15]",
            "payload_mass = [-5.0, -4.0]",
            r"randomization.payload_mass must be a number or \[low, high\] within \[0, 0.5\]",
        ),
        ("sigma = 0.15 }", "sigma = 0 }", r"rewards.upright.sigma must be in \[1e-06"),
        ("drift = { weight = 10.0 }", "drift = { weight = -10.0 }", r"rewards.drift.weight must be in \[0"),
        ('scene = "flat"', 'scene = "nosuch"', "scene must be one of"),
    ],
)
def test_task_files_with_meaningless_values_are_refused(tmp_path, old, new, message):
    with within_a_second(), pytest.raises(TaskFileError, match=message):
        gym.make("XGO/RiderBalance-v1", task=str(task_file(tmp_path, old, new)))


def test_a_diverging_simulation_raises_instead_of_spinning(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT in the working directory
    board = VirtualRider(seed=0)
    board.physics.set_mass(scale=1.0, payload=-5.0, com_offset_x=0.0)  # past every validation
    rider = Rider(SimLink(board))
    with within_a_second(), pytest.raises(SimulationError, match="diverged"):
        rider.set_feedback(True)
        for _ in range(100):
            rider.next_feedback()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"max_missing_packets": -5}, "max_missing_packets must be a non-negative integer"),
        ({"feedback_timeout": -1}, "feedback_timeout must be a positive number"),
        ({"ready_timeout": float("nan")}, "ready_timeout must be a positive number"),
        ({"scene": "nosuch"}, "unknown scene 'nosuch'"),
        ({"task": "/tmp"}, "is a directory, not a task file"),
        ({"task": 42}, "catalogue name or a path"),
        ({"observation_set": "everything"}, "observation_set must be one of"),
        ({"feedback": "telepathy"}, "feedback must be one of"),
        ({"randomization": [1, 2]}, "randomization must be a table of ranges"),
        (
            {"render_mode": "rgb_array", "width": 0},
            "render width must be a whole number of pixels from 1 to 640",
        ),
        ({"render_mode": "rgb_array", "height": -1}, "render height must be .* from 1 to 480"),
        ({"width": 2.5}, "render width must be a whole number"),
        ({"width": 641}, "from 1 to 640 .the scene's offscreen buffer., got 641"),
        (
            {"render_mode": "rgb_array", "camera": "overhead"},
            "unknown camera 'overhead'; the flat scene has follow",
        ),
    ],
)
def test_wrong_env_arguments_fail_at_make(kwargs, message):
    with within_a_second(), pytest.raises(XgoError, match=message):
        gym.make("XGO/RiderBalance-v1", **kwargs)


@pytest.mark.parametrize("value", ["0.2", None, True, [0.2], complex(0.2, 0)])
def test_set_points_must_be_real_numbers(value):
    board = VirtualRider(seed=0)
    with Rider(SimLink(board)) as rider:
        with pytest.raises(ProtocolError, match="must be a real number"):
            rider.set_speed(value)
        with pytest.raises(ProtocolError, match="must be a real number"):
            rider.write("yaw_rate", value)
    assert board.speed_setpoint == 0.0 and board.memory[0x30] == b"\x80"


@pytest.mark.parametrize("addr, count", [([0x07], 2), (7.0, 2), (0x07, [2]), (0x100, 2)])
def test_a_raw_read_of_a_wrong_address_or_count_is_refused_before_it_is_sent(addr, count):
    board = VirtualRider(seed=0)
    with Rider(SimLink(board)) as rider:
        sent = rider.counters.reads
        with within_a_second(), pytest.raises(ProtocolError, match="ADDR|read count"):
            rider.read_raw(addr, count)
        assert rider.counters.reads == sent


@pytest.mark.parametrize(
    "action, message",
    [
        ("abc", "three real numbers"),
        (np.array([0.1, 0.2, 0.3]) + 1j, "three real numbers"),
        (np.array([1.0, np.nan, 0.0]), "finite"),
        ([0.1, 0.2], r"shape \(3,\)"),
        ({"speed": 1}, "three real numbers"),
    ],
)
def test_bad_actions_send_neutral_and_raise(action, message):
    env = gym.make("XGO/RiderBalance-v1", randomize=False, disable_env_checker=True)
    env.reset(seed=0)
    env.step(np.array([1.0, 1.0, 0.0], dtype=np.float32))  # moving
    with pytest.raises(ActionError, match=message) as caught:
        env.step(action)
    assert isinstance(caught.value, ValueError)  # Gymnasium's convention for a bad argument
    board = env.unwrapped.backend.board
    assert board.speed_setpoint == 0.0 and board.yaw_rate_setpoint == 0.0


def test_a_step_before_reset_or_after_close_is_a_clear_error():
    # Gymnasium's order check sits in a wrapper; the env itself, as SB3 and tools hold it, has none.
    env = gym.make("XGO/RiderBalance-v1", disable_env_checker=True).unwrapped
    with within_a_second(), pytest.raises(XgoError, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros(3, dtype=np.float32))
    env.reset(seed=0)
    env.close()
    with within_a_second(), pytest.raises(XgoError, match="or it is closed"):
        env.step(np.zeros(3, dtype=np.float32))


def test_a_policy_file_with_a_negative_variance_is_refused(tmp_path):
    policy = ExportedPolicy(
        [(np.zeros((3, 18)), np.zeros(3))], "tanh", False, np.zeros(18), -np.ones(18), 1e-8, 10.0,
        -np.ones(3), np.ones(3),
    )  # fmt: skip
    path = tmp_path / "p.json"
    path.write_text(json.dumps(policy.to_dict()))
    with pytest.raises(PolicyFileError, match="obs_var \\+ epsilon > 0"):
        ExportedPolicy.load(path)


def run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_damaged_run_folders_and_zero_episodes_are_one_line_errors(tmp_path):
    evaluate = str(ROOT / "train" / "evaluate.py")
    truncated = tmp_path / "truncated"
    truncated.mkdir()
    (truncated / "config.json").write_text('{"args": {"env_id": "XGO/RiderBal')
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.json").write_text(
        json.dumps({"args": {"env_id": "XGO/RiderBalance-v1", "algo": "ddpg"}})
    )
    for folder, message in ((truncated, "is not valid JSON"), (foreign, "names algorithm 'ddpg'")):
        result = run(evaluate, "--run", str(folder), "--episodes", "1")
        assert result.returncode == 1 and message in result.stderr and "Traceback" not in result.stderr
    result = run(evaluate, "--episodes", "0")
    assert result.returncode == 1 and "--episodes and --steps must be at least 1" in result.stderr
    assert "Traceback" not in result.stderr


def test_serve_refuses_a_zero_baud_rate():
    result = run("-m", "xgo_gym", "serve", "--baud", "0")
    assert result.returncode == 2 and "baud rate must be positive" in result.stderr


def test_a_task_file_that_is_a_directory_is_named_as_such(tmp_path):
    with pytest.raises(TaskFileError, match="is a directory"):
        load_task(tmp_path)


def test_a_task_files_episode_length_is_obeyed(tmp_path):
    env = gym.make(
        "XGO/RiderBalance-v1",
        task=str(task_file(tmp_path, "max_episode_steps = 1000", "max_episode_steps = 5")),
    )
    env.reset(seed=0)
    for step in range(1, 6):
        _, _, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
        assert truncated == (step == 5) and not terminated
    assert info["end_reason"] == "time limit"
