# Export hardware recordings or simulated episodes as a Minari dataset (offline RL, imitation).
"""Write episodes as a Minari dataset, for offline-RL and imitation users of the Farama tooling.

    python train/export_dataset.py --recordings recordings/episode_*.npz --dataset-id xgo/rider-balance-hardware-v0
    python train/export_dataset.py --sim-episodes 20 --env-id XGO/RiderBalance-v1 [--run RUN] --dataset-id xgo/rider-balance-sim-v0

Hardware: the hardware evaluation's recordings (``train/evaluate.py --backend serial``); each
recorded step holds the observation after it, so a dataset episode starts at the first recorded
observation (its first action is the second recorded one). An episode that ended in a fall is
terminated, any other truncated. Simulation: episodes of the task's reference controller (or of a
trained run's policy). Datasets land where Minari
keeps them (``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``); load them with
``minari.load_dataset(dataset_id)``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.errors import RecordingError, XgoError
from xgo_gym.evaluation.suite import reference_policy
from xgo_gym.hardware import load_recording

#: How a recorded episode that ended in a fall says so (``end_reason``).
FALL_REASONS = ("fallen", "tilt limit")


def hardware_buffers(paths: list[str]) -> tuple[list, str, dict]:
    """Minari episode buffers from hardware-evaluation recordings (all of one task and set)."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers, env_id, env_kwargs = [], None, {}
    for i, path in enumerate(paths):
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
        obs, actions, rewards = recording["observation"], recording["action"], recording["reward"]
        if len(obs) < 2:
            raise RecordingError(f"{path} holds {len(obs)} steps: too short for a transition")
        terminated = meta.get("end_reason") in FALL_REASONS
        n = len(obs) - 1
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=meta.get("seed"),
                observations=list(obs.astype(np.float32)),
                actions=list(actions[1:].astype(np.float32)),
                rewards=list(rewards[1:].astype(np.float64)),
                terminations=[False] * (n - 1) + [terminated],
                truncations=[False] * (n - 1) + [not terminated],
                infos={},
            )
        )
    return buffers, env_id, env_kwargs


def main(argv: list[str] | None = None):
    """Export; returns the written dataset."""
    import minari

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--dataset-id", required=True, help="namespace/name-vN, e.g. xgo/rider-balance-sim-v0"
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
    try:
        if args.recordings:
            buffers, env_id, env_kwargs = hardware_buffers(args.recordings)
            env = gym.make(env_id, **env_kwargs)
            source = "hardware evaluation recordings"
            description = f"{len(buffers)} episode(s) of {env_id} recorded on a robot"
        else:
            buffers, env, source = sim_buffers(args)
            description = f"{args.sim_episodes} simulated episode(s) of {args.env_id}"
        dataset = minari.create_dataset_from_buffers(
            args.dataset_id,
            buffers,
            env=env,
            eval_env=env,
            algorithm_name=source,
            author=args.author,
            description=description,
        )
        env.close()
    except (XgoError, ValueError) as exc:
        raise SystemExit(f"export_dataset: {exc}") from None
    print(f"dataset {args.dataset_id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps")
    return dataset


def sim_buffers(args) -> tuple[list, gym.Env, str]:
    """Minari episode buffers of simulated episodes, the env they ran in, and who acted."""
    # Collected by hand into buffers: Minari's DataCollector would need jax.
    from minari.data_collector.episode_buffer import EpisodeBuffer

    kwargs = {"max_episode_steps": args.steps}
    policy_name = "reference controller"
    if args.run:
        from xgo_gym.runs import load_run_policy, read_run_config, run_env_kwargs

        kwargs.update(run_env_kwargs(read_run_config(Path(args.run))))
        policy_name = f"policy of {Path(args.run).name}"
    env = gym.make(args.env_id, **kwargs)
    policy = load_run_policy(Path(args.run)) if args.run else reference_policy(env)
    buffers = []
    for i in range(args.sim_episodes):
        obs, _ = env.reset(seed=args.seed + i)
        episode = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
        while True:
            action = np.asarray(policy(obs), dtype=np.float32)
            obs, reward, terminated, truncated, _ = env.step(action)
            for key, value in zip(
                ("observations", "actions", "rewards", "terminations", "truncations"),
                (obs, action, float(reward), bool(terminated), bool(truncated)),
            ):
                episode[key].append(value)
            if terminated or truncated:
                break
        buffers.append(EpisodeBuffer(id=i, seed=args.seed + i, infos={}, **episode))
    return buffers, env, policy_name


if __name__ == "__main__":
    main()
