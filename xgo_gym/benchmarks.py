"""Measuring the environments: throughput against the physics bound and Hopper-v5, and where the
figures go (``docs/measurements/``, one file per benchmark, stamped with date, command and commit).

The README quotes figures from those files rather than restating them, so a figure is regenerated
by re-running the command written at the top of its file.
"""

from __future__ import annotations

import contextlib
import io
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

import xgo_gym
from xgo_gym.data import checkout_git
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.sim.virtual_rider import TICKS_PER_FEEDBACK

#: MuJoCo steps in one env step (20 ms): the physics-only bound of an env step.
PHYSICS_STEPS_PER_ENV_STEP = SUBSTEPS * TICKS_PER_FEEDBACK


def time_env(env: gym.Env, action: np.ndarray, steps: int) -> float:
    """Seconds per step over ``steps`` steps (resets excluded)."""
    spent = 0.0
    for _ in range(steps):
        started = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        spent += time.perf_counter() - started
        if terminated or truncated:
            env.reset()
    return spent / steps


def time_physics(model: mujoco.MjModel, source: mujoco.MjData, scratch: mujoco.MjData, steps: int) -> float:
    """Seconds per env step of raw physics, from a copy of the env's current state."""
    mujoco.mj_copyData(scratch, model, source)
    started = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, scratch, PHYSICS_STEPS_PER_ENV_STEP)
    return (time.perf_counter() - started) / steps


def env_throughput(steps: int, trials: int, env_ids=xgo_gym.ENV_IDS) -> list[dict]:
    """Per id: µs per step, the physics bound, the fraction of it, and speed relative to Hopper-v5.

    Env and physics trials alternate, so a burst of load on the shared machine hits both alike;
    each figure is the median over ``trials``. The last row is Hopper-v5 itself.
    """
    hopper = gym.make("Hopper-v5")
    hopper.reset(seed=0)
    hopper_action = np.zeros(hopper.action_space.shape, dtype=np.float32)
    hopper_cost = statistics.median(time_env(hopper, hopper_action, steps) for _ in range(trials))
    hopper.close()
    rows = []
    for env_id in env_ids:
        env = gym.make(env_id)
        env.reset(seed=0)
        physics = env.unwrapped.physics
        scratch = mujoco.MjData(physics.model)
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        costs, bounds = [], []
        for _ in range(trials):
            bounds.append(time_physics(physics.model, physics.data, scratch, steps))
            costs.append(time_env(env, action, steps))
        env.close()
        cost, bound = statistics.median(costs), statistics.median(bounds)
        rows.append(
            {
                "env_id": env_id,
                "us_per_step": cost * 1e6,
                "steps_per_s": 1 / cost,
                "physics_us": bound * 1e6,
                "of_bound": bound / cost,
                "vs_hopper": hopper_cost / cost,
            }
        )
    rows.append(
        {
            "env_id": "Hopper-v5",
            "us_per_step": hopper_cost * 1e6,
            "steps_per_s": 1 / hopper_cost,
            "physics_us": float("nan"),
            "of_bound": float("nan"),
            "vs_hopper": 1.0,
        }
    )
    return rows


def throughput_table(rows: list[dict]) -> str:
    """The rows of :func:`env_throughput` as a markdown table."""
    lines = [
        "| env | µs/step | steps/s | physics-only µs | of bound | vs Hopper-v5 |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        bound = "" if np.isnan(row["physics_us"]) else f"{row['physics_us']:.1f}"
        share = "" if np.isnan(row["of_bound"]) else f"{row['of_bound']:.2f}"
        lines.append(
            f"| {row['env_id']} | {row['us_per_step']:.1f} | {row['steps_per_s']:.0f} | {bound} | {share} | "
            f"{row['vs_hopper']:.2f} |"
        )
    return "\n".join(lines)


def _commit() -> str:
    commit = checkout_git("rev-parse", "--short", "HEAD")
    if not commit:
        return "unknown"
    dirty = checkout_git("status", "--porcelain", "--untracked-files=no")
    return commit + (" with uncommitted changes" if dirty else "")


def add_report_argument(parser) -> None:
    """A script's ``--report FILE``: what it prints, also written as a measurement file."""
    parser.add_argument(
        "--report",
        default=None,
        help="also write what is printed to this markdown file, stamped with date, command and commit",
    )


def measurement_header(title: str, argv: list[str] | None = None) -> str:
    """The stamp a measurement file starts with: what, when, by which command, where."""
    argv = sys.argv if argv is None else argv
    script = os.path.relpath(argv[0]) if argv and os.path.exists(argv[0]) else (argv[0] if argv else "")
    command = shlex.join(["python", script, *argv[1:]])
    return (
        f"# {title}\n\n"
        f"Measured {time.strftime('%Y-%m-%d %H:%M %Z')} by `{command}` (commit {_commit()}), "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, MuJoCo {mujoco.__version__}.\n"
    )


def write_measurement(path: str | Path, title: str, body: str, argv: list[str] | None = None) -> Path:
    """Write ``body`` under :func:`measurement_header` to ``path`` (folders made as needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(measurement_header(title, argv) + "\n" + body.rstrip() + "\n")
    return path


class _Tee(io.TextIOBase):
    """Writes to the terminal and keeps a copy."""

    def __init__(self, stream) -> None:
        self.stream, self.copy = stream, io.StringIO()

    def write(self, text: str) -> int:
        self.copy.write(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


@contextlib.contextmanager
def recorded_output(path: str | Path | None, title: str, markdown: bool = False):
    """Print as usual and, if ``path`` is given, write what was printed to a measurement file
    (:func:`write_measurement`) when the block ends without an exception; as a code block unless
    what is printed is ``markdown`` already."""
    if path is None:
        yield
        return
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        yield
    printed = tee.copy.getvalue().rstrip()
    written = write_measurement(path, title, printed if markdown else f"```\n{printed}\n```")
    print(f"written: {written}")
