# Replay a hardware recording's commands in simulation and plot simulated against recorded motion.
"""Re-run a recorded episode's commands in the simulator; compare the motion.

    python train/replay.py recordings/episode_000.npz [--out replay.png]

The recorded (rate-limited, applied) actions are sent to the virtual Rider in the deterministic
evaluation mode, step for step. The plot shows recorded and simulated pitch, odometer and forward
speed; the printed RMS differences are a sim-to-real gap in one number each.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.hardware import load_recording
from xgo_gym.sim.model import WHEEL_RADIUS


def simulate(env_id: str, actions: np.ndarray, seed: int) -> np.ndarray:
    """Observations of the virtual Rider under the recorded actions (stops early on a fall)."""
    env = gym.make(env_id, randomize=False, max_episode_steps=len(actions) + 1)
    obs, _ = env.reset(seed=seed)
    observations = []
    for action in actions:
        obs, _, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        if terminated or truncated:
            break
    env.close()
    return np.array(observations)


def speed(observations: np.ndarray, structure: dict[str, slice]) -> np.ndarray:
    """Forward speed as the robot measures it: wheel radius x (mean wheel speed + pitch rate)."""
    wheels = observations[:, structure["wheel_speeds"]].mean(axis=1)
    return WHEEL_RADIUS * (wheels + observations[:, structure["gyro"]][:, 1])


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Replay, plot, print the RMS differences; returns them."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", help="an episode_NNN.npz written by the hardware evaluation")
    parser.add_argument("--out", default=None, help="plot file (default: next to the recording)")
    args = parser.parse_args(argv)
    recording = load_recording(args.recording)
    meta = recording["metadata"]
    env_id = meta["env_id"]
    recorded = recording["observation"]
    simulated = simulate(env_id, recording["action"], int(meta.get("seed", 0)))
    n = min(len(recorded), len(simulated))
    recorded, simulated = recorded[:n], simulated[:n]
    structure = gym.make(env_id).unwrapped.observation_structure
    series = {
        "pitch (deg)": (
            np.degrees(recorded[:, structure["pitch"]][:, 0]),
            np.degrees(simulated[:, structure["pitch"]][:, 0]),
        ),
        "odometer (m)": (recorded[:, structure["odometer"]][:, 0], simulated[:, structure["odometer"]][:, 0]),
        "speed (m/s)": (speed(recorded, structure), speed(simulated, structure)),
    }
    differences = {name: float(np.sqrt(np.mean((a - b) ** 2))) for name, (a, b) in series.items()}

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(series), 1, figsize=(7, 2.2 * len(series)), sharex=True)
    t = np.arange(n) * 0.02
    for ax, (name, (real, sim)) in zip(axes, series.items()):
        ax.plot(t, real, label="recorded")
        ax.plot(t, sim, label="simulated", linestyle="--")
        ax.set_ylabel(name)
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{Path(args.recording).name}: {env_id}, {n} steps", fontsize=10)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    out = Path(args.out) if args.out else Path(args.recording).with_suffix(".replay.png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    for name, value in differences.items():
        print(f"RMS difference, {name}: {value:.4f}" if math.isfinite(value) else f"{name}: n/a")
    print(f"plot: {out}")
    return differences


if __name__ == "__main__":
    main()
