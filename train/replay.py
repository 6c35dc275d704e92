# Replay a hardware recording's commands in simulation and plot simulated against recorded motion.
"""Re-run a recorded episode's commands in the simulator; compare the motion.

    python train/replay.py recordings/episode_000.npz [--out replay.png]

The recorded (rate-limited, applied) actions are sent to the virtual Rider in the deterministic
evaluation mode, step for step, with the recording's observation set and robot profile. The
recorded motion is decoded from the recorded wire bytes with that profile. The plot shows recorded
and simulated pitch, odometer and forward speed (those the robot's feedback has); the printed RMS
differences are a sim-to-real gap in one number each.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.envs.observations import observation_groups
from xgo_gym.errors import XgoError
from xgo_gym.evaluation.videos import FRAME_SIZE, write_video
from xgo_gym.geometry import wheel_travel
from xgo_gym.hardware import load_recording
from xgo_gym.protocol.profile import RobotProfile, resolve_profile


def simulate(
    env_id: str, actions: np.ndarray, seed: int, env_kwargs: dict, frames: list | None = None
) -> dict[str, np.ndarray]:
    """Pitch, odometer and speed of the virtual Rider under the recorded actions (stops on a fall);
    with a ``frames`` list, each step's rendered image is appended to it."""
    rendering = {}
    if frames is not None:
        width, height = FRAME_SIZE
        rendering = {"render_mode": "rgb_array", "width": width, "height": height}
    env = gym.make(env_id, randomize=False, max_episode_steps=len(actions) + 1, **rendering, **env_kwargs)
    env.reset(seed=seed)
    rows = []
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        rows.append((info["pitch"], info["odometer"], info["speed"]))
        if frames is not None:
            frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    pitch, odometer, speed = np.array(rows).T
    return {"pitch (deg)": np.degrees(pitch), "odometer (m)": odometer, "speed (m/s)": speed}


def replay_video(frames: list[np.ndarray], fig, ax, t: np.ndarray, path: Path) -> Path:
    """The simulated replay (left) beside the plot of recorded and simulated signals (right), with a
    cursor at each frame's time."""
    from PIL import Image

    height = frames[0].shape[0]
    fig.canvas.draw()
    plot = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    scale = height / plot.shape[0]
    plot = np.asarray(Image.fromarray(plot).resize((int(plot.shape[1] * scale) // 16 * 16, height)))
    # Where each time falls in the plot, in the resized image's pixels (the axes share x).
    to_pixels = ax.transData.transform
    x0, _ = to_pixels((t[0], 0.0))
    x1, _ = to_pixels((t[-1], 0.0))
    columns = np.interp(t, [t[0], t[-1]], [x0 * scale, x1 * scale]).astype(int)
    out = []
    for i, frame in enumerate(frames):
        panel = plot.copy()
        # Four pixels wide: the video's chroma is sampled at half resolution, which fades a
        # narrower line into its white neighbours.
        panel[:, max(0, columns[i] - 2) : columns[i] + 2] = (220, 40, 40)
        out.append(np.concatenate([frame, panel], axis=1))
    return write_video(out, path)


def recorded_motion(recording: dict, profile: RobotProfile) -> dict[str, np.ndarray]:
    """Pitch, odometer (from the episode's first packet) and speed, decoded from the recorded bytes
    with the recording's robot profile (NaN where its feedback had no such field); a stock robot's
    displacement and speed are what the env computed on it (:func:`observed_motion`)."""
    packets = [profile.decode_feedback(raw) for raw in recording["raw_frames"]]
    pitch = np.array([p.pitch for p in packets])
    odometer = np.array([p.odometer for p in packets])
    speed = np.array([wheel_travel(p.left_wheel_speed, p.right_wheel_speed, p.gyro_y) for p in packets])
    if not np.isfinite(odometer).any():  # a stock robot: what the env computed from its odometry
        odometer, speed = observed_motion(recording)
    finite = odometer[np.isfinite(odometer)]
    origin = finite[0] if finite.size else 0.0
    return {"pitch (deg)": np.degrees(pitch), "odometer (m)": odometer - origin, "speed (m/s)": speed}


def observed_motion(recording: dict) -> tuple[np.ndarray, np.ndarray]:
    """Displacement and speed as the env computed them on the robot, from its packets' times (the
    ``motion`` group of a stock observation set's vector, :mod:`xgo_gym.envs.estimators`); NaN for
    a set without it."""
    observations = np.asarray(recording["observation"], dtype=float)
    name = recording["metadata"].get("observation_set", "stream")
    start = 0
    for group in observation_groups(name):
        if group.name == "motion":
            return observations[:, start], observations[:, start + 1]
        start += group.size
    return np.full(len(observations), np.nan), np.full(len(observations), np.nan)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Replay, plot, print the RMS differences; returns them."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", help="an episode_NNN.npz written by the hardware evaluation")
    parser.add_argument("--out", default=None, help="plot file (default: next to the recording)")
    parser.add_argument(
        "--video",
        action="store_true",
        help="also write <recording>.replay.mp4: the simulated replay beside the recorded signals",
    )
    args = parser.parse_args(argv)
    try:
        recording = load_recording(args.recording)
        meta = recording["metadata"]
        profile = resolve_profile(meta.get("robot_profile"))
    except XgoError as exc:
        raise SystemExit(str(exc)) from None
    env_id = meta["env_id"]
    env_kwargs = {"observation_set": meta.get("observation_set", "stream"), "robot_profile": profile}
    recorded = recorded_motion(recording, profile)
    frames: list | None = [] if args.video else None
    simulated = simulate(env_id, recording["action"], int(meta.get("seed", 0)), env_kwargs, frames)
    n = min(len(recording["action"]), len(simulated["pitch (deg)"]))
    series = {
        name: (recorded[name][:n], simulated[name][:n])
        for name in recorded
        if np.isfinite(recorded[name][:n]).any()
    }
    if not series:
        raise SystemExit(f"{args.recording} holds no decodable feedback bytes for its robot profile")
    differences = {}
    for name, (real, sim) in series.items():
        both = np.isfinite(real) & np.isfinite(sim)
        differences[name] = float(np.sqrt(np.mean((real[both] - sim[both]) ** 2))) if both.any() else math.nan

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(series), 1, figsize=(7, 2.2 * len(series)), sharex=True, squeeze=False)
    axes = axes[:, 0]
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
    if frames:
        video = replay_video(frames[:n], fig, axes[-1], t, Path(args.recording).with_suffix(".replay.mp4"))
        print(f"video: {video}")
    plt.close(fig)
    for name, value in differences.items():
        print(f"RMS difference, {name}: {value:.4f}" if math.isfinite(value) else f"{name}: n/a")
    print(f"plot: {out}")
    return differences


if __name__ == "__main__":
    main()
