"""A process's share of a vector env's envs, stepped one after another.

:class:`EnvGroup` is what a worker process (or the calling process) runs for its share
(:mod:`xgo_gym.envs.workers`); :class:`~xgo_gym.envs.batched.BatchedEnvGroup` steps the same share
as one batch, with the same results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from xgo_gym.errors import XgoError

__all__ = ["EnvGroup"]


class EnvGroup:
    """Some envs stepped in turn: what one worker (or the calling process) runs for its share.

    Args:
        env_fns: one function per env, each returning a new env.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]]) -> None:
        self.envs = [fn() for fn in env_fns]
        if len({id(env.unwrapped) for env in self.envs}) != len(self.envs):
            raise XgoError("each env function must return a new env (got the same one twice)")

    def step_and_reset(self, actions: np.ndarray):
        """SB3's step: each env steps with its action; a finished episode is reset at once."""
        results = self._step_envs(actions, [True] * len(self.envs))
        observations, rewards, dones, infos, reset_infos = [], [], [], [], []
        for i, (observation, reward, terminated, truncated, info) in enumerate(results):
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            reset_info = None
            if done:
                info["terminal_observation"] = observation
                observation, reset_info = self._reset_env(i)
            observations.append(observation)
            rewards.append(reward)
            dones.append(done)
            infos.append(info)
            reset_infos.append(reset_info)
        # float32 rewards and bool dones: what DummyVecEnv's buffers hold.
        rewards = np.array(rewards, dtype=np.float32)
        return np.stack(observations), rewards, np.array(dones, dtype=bool), infos, reset_infos

    def step_or_reset(self, actions: np.ndarray, finished: Sequence[bool]):
        """Gymnasium's next-step autoreset: an env whose episode ``finished`` at the last step is
        reset (reward 0, neither terminated nor truncated), the others step."""
        results = self._step_envs(actions, [not reset for reset in finished])
        for i, reset in enumerate(finished):
            if reset:
                observation, info = self._reset_env(i)
                results[i] = (observation, 0.0, False, False, info)
        observations, rewards, terminations, truncations, infos = zip(*results)
        return (
            np.stack(observations),
            np.array(rewards, dtype=np.float64),
            np.array(terminations, dtype=bool),
            np.array(truncations, dtype=bool),
            list(infos),
        )

    def _step_envs(self, actions: np.ndarray, stepping: Sequence[bool]) -> list:
        """Each ``stepping`` env's step result (``None`` for the others)."""
        return [env.step(action) if step else None for env, action, step in zip(self.envs, actions, stepping)]

    def _reset_env(self, i: int) -> tuple:
        """Env ``i`` reset (no seed: its generator goes on), for an autoreset."""
        return self.envs[i].reset()

    def reset(
        self, seeds: Sequence[int | None], options: Sequence[dict | None], local: Sequence[int] | None = None
    ):
        """Reset the envs at the ``local`` indices (default: all) with their seeds and options:
        their observations and reset infos, as lists."""
        envs = self.envs if local is None else [self.envs[i] for i in local]
        observations, reset_infos = [], []
        for env, seed, option in zip(envs, seeds, options):
            observation, info = env.reset(seed=seed, options=option)
            observations.append(observation)
            reset_infos.append(info)
        return observations, reset_infos

    def call(self, local: Sequence[int], function: Callable[[gym.Env], Any]) -> list[Any]:
        """``function(env)`` for the envs at the ``local`` indices."""
        return [function(self.envs[i]) for i in local]

    def close(self) -> None:
        for env in self.envs:
            env.close()
