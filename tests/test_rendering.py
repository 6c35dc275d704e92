"""Headless rendering without setup, policy videos (decoded back), and the hardware status line."""

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from xgo_gym.errors import RenderError
from xgo_gym.evaluation.videos import FRAME_SIZE, caption
from xgo_gym.hardware import StatusLine
from xgo_gym.rendering import select_gl_platform

ROOT = Path(__file__).resolve().parents[1]


def headless_env() -> dict:
    """This process's environment without MUJOCO_GL or a display, as a new user's shell."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
    }
    return env


def run_python(code: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)


def test_rgb_array_renders_on_a_headless_machine_with_mujoco_gl_unset():
    result = run_python(
        "import os, gymnasium as gym, xgo_gym\n"
        "env = gym.make('XGO/RiderBalance-v1', render_mode='rgb_array', width=64, height=48)\n"
        "env.reset(seed=0)\n"
        "frame = env.render()\n"
        "print(os.environ['MUJOCO_GL'], frame.shape, int(frame.std() > 5))\n",
        headless_env(),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split() == ["egl", "(48,", "64,", "3)", "1"]


def test_the_platform_choice_leaves_a_user_setting_and_a_display_alone():
    has = {"egl": True, "osmesa": True}.get
    environ: dict = {}
    assert select_gl_platform(environ, "Linux", has) == "egl" and environ["MUJOCO_GL"] == "egl"
    environ = {}
    assert select_gl_platform(environ, "Linux", lambda p: p == "osmesa") == "osmesa"
    assert environ == {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    for environ in ({"MUJOCO_GL": "glfw"}, {"DISPLAY": ":0"}, {"WAYLAND_DISPLAY": "wayland-0"}):
        before = dict(environ)
        assert select_gl_platform(environ, "Linux", has) is None and environ == before
    assert select_gl_platform({}, "Darwin", has) is None
    environ = {}
    assert select_gl_platform(environ, "Linux", lambda p: False) is None and environ == {}


def test_a_mujoco_gl_naming_a_missing_library_is_one_clear_error():
    with pytest.raises(
        RenderError, match="MUJOCO_GL=osmesa but libOSMesa.so.8 is not installed: install libegl1"
    ):
        select_gl_platform({"MUJOCO_GL": "osmesa"}, "Linux", lambda p: False)
    result = (
        run_python("import xgo_gym", {**headless_env(), "MUJOCO_GL": "osmesa"}) if not _has_osmesa() else None
    )
    if result is not None:
        assert result.returncode == 1 and "RenderError: MUJOCO_GL=osmesa but" in result.stderr


def _has_osmesa() -> bool:
    from xgo_gym.rendering import _loadable

    return _loadable("osmesa")


def test_rendering_after_mujoco_chose_glfw_says_what_to_set():
    result = run_python(
        "import mujoco, gymnasium as gym, xgo_gym\n"
        "env = gym.make('XGO/RiderBalance-v1', render_mode='rgb_array', width=64, height=48)\n"
        "env.reset(seed=0)\n"
        "try:\n    env.render()\nexcept xgo_gym.RenderError as exc:\n    print(exc)\n",
        headless_env(),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "imported before xgo_gym, with MUJOCO_GL unset" in result.stdout
    assert "set MUJOCO_GL=egl before importing mujoco" in result.stdout


def test_a_window_on_a_headless_machine_is_a_render_error_not_an_abort():
    # Without a display, GLFW aborts the whole process inside MuJoCo's viewer. A "human" env draws
    # from its reset on, and Gymnasium's check_env tries every render mode of the metadata.
    result = run_python(
        "import time, gymnasium as gym, xgo_gym\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "env = gym.make('XGO/RiderBalance-v1', render_mode='human')\n"
        "started = time.monotonic()\n"
        "for attempt in (lambda: env.reset(seed=0), lambda: check_env(gym.make('XGO/RiderVelocity-v1').unwrapped)):\n"
        "    try:\n        attempt()\n    except xgo_gym.RenderError as exc:\n        print(exc)\n"
        "print(f'{time.monotonic() - started:.1f}')\n",
        headless_env(),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    *messages, seconds = result.stdout.splitlines()
    assert len(messages) == 2 and all("this machine has no display" in m for m in messages)
    assert "render_mode='rgb_array'" in messages[0]
    assert float(seconds) < 10.0


def test_a_caption_writes_light_text_over_the_top_left_only():
    frame = np.full((240, 320, 3), 90, dtype=np.uint8)
    out = caption(frame, ["policy   t  1.00 s", "speed +0.10 m/s"], alert="push 0.20 N s")
    changed = np.any(out != frame, axis=2)
    assert changed[:50, :160].sum() > 300 and not changed[60:].any()
    red = (out[..., 0] > 200) & (out[..., 1] < 120)
    assert red[28:50].sum() > 20  # the push alert, below the lines


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    args = [
        "--total-timesteps",
        "1024",
        "--runs-dir",
        str(runs),
        "--run-name",
        "tiny",
        "--eval-freq",
        "100000",
    ]
    result = subprocess.run(
        [sys.executable, str(ROOT / "train" / "train.py"), *args, "--no-progress-bar"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return runs / "tiny"


def decode(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(path)


@pytest.mark.slow
def test_evaluate_writes_a_side_by_side_video_per_family(tiny_run, tmp_path):
    out = tmp_path / "eval"
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train" / "evaluate.py"),
            "--run",
            str(tiny_run),
            "--episodes",
            "1",
            "--steps",
            "40",
            "--families",
            "nominal,pushes",
            "--out",
            str(out),
            "--video",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=headless_env(),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    width, height = FRAME_SIZE
    for family in ("nominal", "pushes"):
        frames = decode(out / f"video_{family}.mp4")
        assert frames.shape == (40, height, 2 * width, 3)
        # Both halves carry their caption (light text on the dark top-left of the scene).
        for half in (frames[20, :40, :150], frames[20, :40, width : width + 150]):
            assert (half.min(axis=2) > 200).sum() > 100
        assert f"[{family}](video_{family}.mp4)" in (out / "report.md").read_text()


@pytest.mark.slow
def test_enjoy_writes_one_episode_to_a_file_and_explains_without_a_display(tiny_run, tmp_path):
    video = tmp_path / "one.mp4"
    command = [sys.executable, str(ROOT / "train" / "enjoy.py"), str(tiny_run), "--steps", "25"]
    result = subprocess.run(
        [*command, "--out", str(video)], capture_output=True, text=True, timeout=300, env=headless_env()
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert decode(video).shape[0] == 25
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, env=headless_env())
    assert result.returncode == 1 and "no display to open a window on: give --out" in result.stderr


def test_the_status_line_is_plain_text_when_stdout_is_not_a_terminal():
    stream = io.StringIO()
    status = StatusLine(episodes=2, steps=500, stream=stream)
    for step in range(1, 501):
        status.update(episode=0, step=step, rate_hz=49.8, stale=3, tilt_deg=1.25, battery=87, trips=0)
    status.close()
    lines = stream.getvalue().splitlines()
    assert lines == [
        f"episode 1/2 step {n}/500 49.8 Hz, stale 3, tilt 1.2°, battery 87 %, watchdog 0" for n in (250, 500)
    ]
    assert "\x1b" not in stream.getvalue()


def test_the_status_line_is_redrawn_in_place_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Terminal()
    status = StatusLine(episodes=1, steps=100, stream=stream)
    status.update(episode=0, step=10, rate_hz=50.0, stale=0, tilt_deg=0.5, battery=None, trips=1)
    status.close()
    text = stream.getvalue()
    assert (
        "\x1b[" in text
        and "episode 1/1 step 10/100 50.0 Hz, stale 0, tilt 0.5°, battery ?, watchdog 1" in text
    )
