"""The environment on its two backends: rendering on the simulator, a whole episode over a serial port."""

import copy
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from test_serve import served

from xgo_gym.errors import XgoError

ROOT = Path(__file__).resolve().parents[1]


def test_rgb_array_rendering_shows_the_robot_and_its_leds():
    env = gym.make("XGO/RiderBalance-v1", render_mode="rgb_array", width=160, height=120, randomize=False)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image
    for index in range(1, 5):
        env.unwrapped.rider.set_led(index, (255, 0, 0))
    env.step(np.zeros(3, dtype=np.float32))
    lit = env.render()
    red = (lit[..., 0].astype(int) - lit[..., 1]) > 100
    assert red.sum() > (frame[..., 0].astype(int) - frame[..., 1] > 100).sum()
    env.close()


def test_record_video_writes_a_file(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.make("XGO/RiderBalance-v1", render_mode="rgb_array", width=160, height=120)
    env = gym.wrappers.RecordVideo(
        env, str(tmp_path), episode_trigger=lambda episode: True, disable_logger=True
    )
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.zeros(3, dtype=np.float32))
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


@pytest.mark.slow
def test_whole_episode_over_a_serial_port_against_the_served_simulator():
    with served("--seed", "2") as (device, _):
        env = gym.make("XGO/RiderVelocitySerial-v1", port=device, max_episode_steps=60)
        obs, info = env.reset(seed=0)
        assert "x_position" not in info  # no simulator truth through a serial port
        with pytest.raises(XgoError, match="cannot be copied"):
            copy.deepcopy(env)  # two copies would drive one robot
        steps, done = 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(np.array([0.3, 0.0, 0.0], dtype=np.float32))
            assert env.observation_space.contains(obs)
            assert sum(v for k, v in info.items() if k.startswith("reward_")) == pytest.approx(reward)
            steps += 1
            done = terminated or truncated
        assert truncated and not terminated and steps == 60
        assert obs[env.unwrapped.observation_structure["motion"]][0] > 0.05  # it drove (displacement, m)
        env.close()


@pytest.mark.slow
def test_pip_install_then_gym_make_from_another_directory(tmp_path):
    """The wheel carries envs/ and models/: gym.make works outside the checkout."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # Dependencies come from the test environment; the project itself is installed for real.
    deps = subprocess.run(
        [sys.executable, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    target = tmp_path / "installed"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(ROOT),
        ],
        check=True,
    )
    Path(site, "deps.pth").write_text(f"{target}\n{deps}\n")
    script = textwrap.dedent(
        """
        import gymnasium as gym, xgo_gym, numpy as np
        env = gym.make("XGO/RiderBalance-v1")
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(np.zeros(3, dtype=np.float32))
        print(xgo_gym.__file__, obs.shape)
        """
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run(
        [str(python), "-c", script], cwd=elsewhere, capture_output=True, text=True, env=env
    )
    assert result.returncode == 0, result.stderr
    installed_from, shape = result.stdout.split()
    assert installed_from.startswith(str(target)) and shape == "(15,)"


def test_the_package_runs_from_a_checkout_that_was_never_installed(tmp_path):
    """Without the editable install (python -S skips its .pth finder), the checkout's own
    top-level envs/ and models/ are found: the mapping to xgo_gym.tasks/models is not needed."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import numpy

    root = Path(__file__).resolve().parents[1]
    site_packages = Path(numpy.__file__).resolve().parents[1]
    code = (
        "import xgo_gym, gymnasium as gym\n"
        "from xgo_gym.data import task_folder, model_folder\n"
        "env = gym.make('XGO/RiderBalance-v1'); env.reset(seed=0); env.step(env.action_space.sample())\n"
        "print(xgo_gym.__file__, task_folder(), model_folder())\n"
    )
    result = subprocess.run(
        [sys.executable, "-S", "-c", code],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{site_packages}"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    package, tasks, models = result.stdout.split()
    assert package == str(root / "xgo_gym" / "__init__.py")
    assert (tasks, models) == (str(root / "envs"), str(root / "models"))
