"""The robot-side install: the protocol, the client, the serial env, the probe, the hardware
evaluation and exported policies run without MuJoCo or numba (the ``sim`` extra)."""

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np
import pytest

from xgo_gym.deploy import ExportedPolicy

ROOT = Path(__file__).parents[1]

#: Python run with MuJoCo and numba made unimportable, as on an install without the extra.
WITHOUT_SIMULATION = "import sys; sys.modules['mujoco'] = sys.modules['numba'] = None\n"


def run_python(python: str, code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_the_serial_path_imports_and_makes_without_mujoco_and_simulation_names_the_extra():
    code = WITHOUT_SIMULATION + (
        "import gymnasium as gym, xgo_gym\n"
        "import xgo_gym.probe, xgo_gym.evaluation.hardware_run, xgo_gym.deploy, xgo_gym.hardware\n"
        "env = gym.make('XGO/RiderBalance-v1', backend='serial', port='loop://')\n"
        "print(env.observation_space.shape)\n"
        "try:\n"
        "    gym.make('XGO/RiderBalance-v1')\n"
        "except xgo_gym.SimulationExtraError as exc:\n"
        "    print('refused:', exc)\n"
        "assert 'mujoco' not in sys.modules or sys.modules['mujoco'] is None\n"
    )
    result = run_python(sys.executable, code)
    assert result.returncode == 0, result.stderr
    shape, refusal = result.stdout.splitlines()
    assert shape == "(15,)"
    assert "needs mujoco and numba" in refusal and 'pip install "xgo_gym[sim]"' in refusal


def test_serve_without_the_extra_is_a_one_line_error():
    code = WITHOUT_SIMULATION + "from xgo_gym.cli import main\nraise SystemExit(main(['serve']))\n"
    result = run_python(sys.executable, code)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip() == (
        "xgo-gym serve: xgo-gym serve needs mujoco and numba, which this install lacks: "
        'pip install "xgo_gym[sim]" (a robot needs only backend="serial")'
    )


def tiny_stock_policy(path: Path) -> None:
    """A small random policy over the stock observation set, as train/export.py writes one."""
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(8, 15)) * 0.01, np.zeros(8)), (rng.normal(size=(3, 8)) * 0.01, np.zeros(3))]
    metadata = {"env_id": "XGO/RiderBalance-v1", "observation_set": "stock"}
    ExportedPolicy(
        layers, "tanh", False, np.zeros(15), np.ones(15), 1e-8, 10.0, -np.ones(3), np.ones(3), metadata
    ).save(path)


@pytest.fixture
def served_stock_robot():
    """``xgo-gym serve`` (this install, with the extra): the stock robot on a pty, in real time."""
    server = subprocess.Popen(
        [str(Path(sys.executable).parent / "xgo-gym"), "serve"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    try:
        port = server.stdout.readline().strip()  # the first line, or "" if the server died
        assert port.startswith("/dev/"), server.stderr.read()
        yield port
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.mark.slow
def test_a_venv_without_the_sim_extra_probes_runs_the_env_and_evaluates_a_policy_on_a_robot(
    tmp_path, served_stock_robot
):
    """The base install from the project's own files (numpy, pyserial, gymnasium), and nothing
    else, against a served stock robot over a real pty."""
    env_dir = tmp_path / "robot-venv"
    venv.create(env_dir, with_pip=True)
    python = str(env_dir / "bin" / "python")
    install = subprocess.run(
        [python, "-m", "pip", "install", "--quiet", str(ROOT)], capture_output=True, text=True, timeout=600
    )
    assert install.returncode == 0, install.stderr[-2000:]
    listed = subprocess.run([python, "-m", "pip", "list", "--format=json"], capture_output=True, text=True)
    installed = {p["name"].lower() for p in json.loads(listed.stdout)}
    assert {"xgo_gym", "numpy", "pyserial", "gymnasium"} <= installed
    assert not {"mujoco", "numba", "torch", "stable_baselines3"} & installed

    port = served_stock_robot
    probe = subprocess.run(
        [str(env_dir / "bin" / "xgo-gym"), "probe", "--port", port],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert probe.returncode == 0, probe.stderr[-2000:]
    assert "firmware 'R-1.1.6'" in probe.stdout  # served as a stock robot

    session = run_python(
        python,
        "import gymnasium as gym, numpy as np, xgo_gym\n"
        f"env = gym.make('XGO/RiderBalance-v1', backend='serial', port={port!r})\n"
        "obs, info = env.reset(seed=0)\n"
        "for _ in range(20):\n"
        "    obs, reward, terminated, truncated, info = env.step(np.zeros(3))\n"
        "env.close()\n"
        "print(obs.shape, bool(terminated))\n",
        timeout=120,
    )
    assert session.returncode == 0, session.stderr[-2000:]
    assert session.stdout.strip() == "(15,) False"

    policy = tmp_path / "policy.json"
    tiny_stock_policy(policy)
    evaluation = subprocess.run(
        [
            python,
            str(ROOT / "train" / "evaluate.py"),
            "--backend",
            "serial",
            "--port",
            port,
            "--policy",
            str(policy),
        ]
        + ["--yes", "--episodes", "1", "--steps", "50", "--out", str(tmp_path / "eval")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert evaluation.returncode == 0, evaluation.stderr[-2000:]
    assert "episode 0: time limit, 50 steps" in evaluation.stdout
