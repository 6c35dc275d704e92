# Export hardware recordings or simulated episodes as a Minari or LeRobot dataset (offline RL, imitation).
"""Write episodes as a Minari dataset (the Farama tooling) or a LeRobot one (real-robot learning).

    python train/export_dataset.py --recordings recordings/episode_*.npz --dataset-id xgo/rider-balance-hardware-v0
    python train/export_dataset.py --sim-episodes 20 --env-id XGO/RiderBalance-v1 [--run RUN] --dataset-id xgo/rider-balance-sim-v0

    python train/export_dataset.py --format lerobot --recordings recordings/episode_*.npz --dataset-id xgo/rider-balance-hardware [--root DIR]

Hardware: the hardware evaluation's recordings (``train/evaluate.py --backend serial``); each
recorded step holds the observation after it, and the reset's observation is kept since
recordings have it (``initial_observation``); an older recording's dataset episode starts at its
first recorded observation (its first action is the second recorded one). An episode that ended
in a fall is terminated, any other truncated. Simulation: episodes of the task's reference
controller (or of a trained run's policy), recorded as the hardware evaluation records.

Minari datasets land where Minari keeps them (``MINARI_DATASETS_PATH``, default
``~/.minari/datasets``); load them with ``minari.load_dataset(dataset_id)``. LeRobot datasets
(v3.0, :mod:`xgo_gym.lerobot`) land in ``--root``, or where LeRobot looks for the repo id; load
them with ``LeRobotDataset(dataset_id, root=...)`` or back into recordings with
``train/import_dataset.py``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import gymnasium as gym
import numpy as np

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.envs.observations import element_names
from xgo_gym.errors import RecordingError, XgoError
from xgo_gym.evaluation.suite import reference_policy, run_episode
from xgo_gym.hardware import EpisodeRecorder, load_recording
from xgo_gym.lerobot import write_dataset

#: How a recorded episode that ended in a fall says so (``end_reason``).
FALL_REASONS = ("fallen", "tilt limit")


def hardware_recordings(paths: list[str]) -> tuple[list[dict], str, dict]:
    """Hardware-evaluation recordings (all of one task and observation set), with their env id
    and the env's keyword arguments."""
    recordings, env_id, env_kwargs = [], None, {}
    for path in paths:
        try:
            recording = load_recording(path)
        except XgoError as exc:
            raise RecordingError(str(exc)) from None
        meta = recording["metadata"]
        if "env_id" not in meta:
            raise RecordingError(f"{path} is not a hardware-evaluation episode (an excitation run?)")
        kwargs = {"observation_set": meta.get("observation_set", "stream")}
        if env_id is not None and (meta["env_id"], kwargs) != (env_id, env_kwargs):
            raise RecordingError(
                f"{path} is of {meta['env_id']} {kwargs}, the others of {env_id} {env_kwargs}"
            )
        env_id, env_kwargs = meta["env_id"], kwargs
        recordings.append(recording)
    return recordings, env_id, env_kwargs


def minari_buffers(recordings: list[dict]) -> list:
    """Minari episode buffers of recordings: an episode starts at the reset's observation where the
    recording kept it, else at its first recorded one (its first action is then the second one)."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers = []
    for i, recording in enumerate(recordings):
        obs, actions, rewards = recording["observation"], recording["action"], recording["reward"]
        initial = recording.get("initial_observation")
        if initial is not None:
            obs = np.concatenate([[initial], obs])
        else:
            actions, rewards = actions[1:], rewards[1:]
        n = len(actions)
        if n < 1:
            raise RecordingError(
                f"episode {i} holds {len(recording['time'])} step(s): too short for a transition"
            )
        meta = recording["metadata"]
        terminated = meta.get("end_reason") in FALL_REASONS
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=meta.get("seed"),
                observations=list(obs.astype(np.float32)),
                actions=list(actions.astype(np.float32)),
                rewards=list(rewards.astype(np.float64)),
                terminations=[False] * (n - 1) + [terminated],
                truncations=[False] * (n - 1) + [not terminated],
                infos={},
            )
        )
    return buffers


def main(argv: list[str] | None = None):
    """Export; returns the written dataset (Minari's object, or the LeRobot dataset's folder)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--dataset-id", required=True, help="namespace/name-vN (Minari) or namespace/name (LeRobot's repo id)"
    )
    parser.add_argument(
        "--format", choices=("minari", "lerobot"), default="minari", help="the dataset's format"
    )
    parser.add_argument(
        "--root",
        default=None,
        help="the LeRobot dataset's folder (default: where LeRobot looks for the repo id, "
        "$HF_LEROBOT_HOME/ID, $HF_LEROBOT_HOME defaulting to ~/.cache/huggingface/lerobot)",
    )
    parser.add_argument(
        "--recordings", nargs="*", default=[], help="hardware-evaluation episode_NNN.npz files"
    )
    parser.add_argument("--sim-episodes", type=int, default=0, help="simulated episodes to collect instead")
    parser.add_argument("--env-id", default="XGO/RiderBalance-v1", help="the task of simulated episodes")
    parser.add_argument(
        "--run", default=None, help="a run folder whose policy acts (default: the reference controller)"
    )
    parser.add_argument("--steps", type=int, default=500, help="steps per simulated episode")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first simulated episode")
    parser.add_argument("--author", default=None)
    args = parser.parse_args(argv)
    if bool(args.recordings) == (args.sim_episodes > 0):
        raise SystemExit("export_dataset: give either --recordings or --sim-episodes N (> 0)")
    if args.root is not None and args.format != "lerobot":
        raise SystemExit("export_dataset: --root is the LeRobot dataset's folder: give --format lerobot")
    try:
        if args.recordings:
            recordings, env_id, env_kwargs = hardware_recordings(args.recordings)
            env = gym.make(env_id, **env_kwargs)
            source = "hardware evaluation recordings"
            description = f"{len(recordings)} episode(s) of {env_id} recorded on a robot"
        else:
            recordings, env, source = sim_recordings(args)
            env_id = args.env_id
            description = f"{args.sim_episodes} simulated episode(s) of {args.env_id}"
        if args.format == "lerobot":
            dataset = write_lerobot(args, recordings, env, env_id)
            print(f"LeRobot dataset {args.dataset_id}: {len(recordings)} episodes in {dataset}")
        else:
            import minari

            dataset = minari.create_dataset_from_buffers(
                args.dataset_id,
                minari_buffers(recordings),
                env=env,
                eval_env=env,
                algorithm_name=source,
                author=args.author,
                description=description,
            )
            print(
                f"dataset {args.dataset_id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps"
            )
        env.close()
    except (XgoError, ValueError) as exc:
        raise SystemExit(f"export_dataset: {exc}") from None
    return dataset


def write_lerobot(args, recordings: list[dict], env: gym.Env, env_id: str) -> Path:
    """The recordings as a LeRobot dataset, named and timed after the env they ran in."""
    unwrapped = env.unwrapped
    if args.root is not None:
        root = Path(args.root)
    else:
        home = os.environ.get("HF_LEROBOT_HOME") or Path.home() / ".cache" / "huggingface" / "lerobot"
        root = Path(home) / args.dataset_id
    return write_dataset(
        root,
        recordings,
        fps=round(1.0 / unwrapped.dt),
        task=env_id,
        observation_names=list(element_names(unwrapped.observation_set, unwrapped.goal_group)),
    )


def sim_recordings(args) -> tuple[list[dict], gym.Env, str]:
    """Simulated episodes as recordings (as the hardware evaluation writes them, with the reset's
    observation), the env they ran in, and who acted."""
    kwargs = {"max_episode_steps": args.steps}
    policy_name = "reference controller"
    if args.run:
        from xgo_gym.runs import load_run_policy, read_run_config, run_env_kwargs

        kwargs.update(run_env_kwargs(read_run_config(Path(args.run))))
        policy_name = f"policy of {Path(args.run).name}"
    env = gym.make(args.env_id, **kwargs)
    policy = load_run_policy(Path(args.run)) if args.run else reference_policy(env)
    recordings = []
    for i in range(args.sim_episodes):
        recorder = EpisodeRecorder(None, {"env_id": args.env_id, "policy": policy_name})
        recorder.start()
        episode = run_episode(
            env,
            policy,
            args.seed + i,
            "nominal",
            on_step=lambda obs, action, reward, info, recorder=recorder: recorder.step(
                obs, action, reward, None if info["stale"] else env.unwrapped.rider.latest_feedback_bytes
            ),
            on_reset=recorder.observe_reset,
        )
        recordings.append(recorder.recording({"seed": args.seed + i, "end_reason": episode.end_reason}))
    return recordings, env, policy_name


if __name__ == "__main__":
    main()
