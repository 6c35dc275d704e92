"""A Stable-Baselines3 vector env of the rider: N envs shared between the training process and
worker processes (:class:`~xgo_gym.envs.workers.SharedEnvs`, whose module says how and why).

``train/train.py`` uses :class:`WorkerVecEnv` by default, each process's envs stepped as one batch where they are enough
(:mod:`xgo_gym.envs.batched`; ``batched=False`` steps them one by one). An SB3 algorithm sees exactly what a
``DummyVecEnv`` of the same envs would give it: the same autoreset (``terminal_observation`` and
``TimeLimit.truncated`` in ``infos``, the reset's info in ``reset_infos``), float32 rewards, seeds
that go to the same envs; a training run is the same run, bitwise (``tests/test_vec_env.py``). It
does not deep-copy each step's infos as ``DummyVecEnv`` does (~12 µs per env-step: the rider's
envs build fresh info dicts every step), and a worker's exception is raised as itself.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from xgo_gym.envs.workers import CallMethod, GetAttribute, SharedEnvs, WorkerError, default_workers

__all__ = ["WorkerError", "WorkerVecEnv", "default_workers"]


class WorkerVecEnv(VecEnv):
    """An SB3 vector env over :class:`SharedEnvs` (see the module's docstring).

    Args:
        env_fns: one function per env, each returning a new env (as for SB3's vec envs).
        workers: worker processes besides the training process (default: one per spare core:
            :class:`SharedEnvs`).
        start_method: multiprocessing start method (default: ``forkserver`` where there is one).
        batched: step each process's envs as a batch where they allow it (:mod:`xgo_gym.envs.batched`:
            the same results, faster); ``False`` steps them one by one.
        threads: physics threads of the training process's batch (default: every core without
            workers, else one).
    """

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        workers: int | None = None,
        start_method: str | None = None,
        batched: bool = True,
        threads: int | None = None,
    ) -> None:
        self.shared = SharedEnvs(env_fns, workers, start_method, batched, threads)
        """The envs and their worker processes."""
        first = self.shared.local.envs[0]
        super().__init__(len(env_fns), first.observation_space, first.action_space)

    @property
    def workers(self) -> int:
        return self.shared.workers

    def step_async(self, actions: np.ndarray) -> None:
        self.shared.start("step_and_reset", [(part,) for part in self.shared.split(actions)])

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos, reset_infos = zip(*self.shared.finish())
        for i, reset_info in enumerate(r for share in reset_infos for r in share):
            if reset_info is not None:
                self.reset_infos[i] = reset_info
        infos = [info for share in infos for info in share]
        return np.concatenate(observations), np.concatenate(rewards), np.concatenate(dones), infos

    def reset(self) -> VecEnvObs:
        envs = self.shared
        options = [option or None for option in self._options]  # DummyVecEnv passes only options given
        results = envs.run("reset", list(zip(envs.split(self._seeds), envs.split(options))))
        self.reset_infos = [info for _, share in results for info in share]
        self._reset_seeds()
        self._reset_options()
        return np.stack([observation for share, _ in results for observation in share])

    def close(self) -> None:
        self.shared.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self.shared.call(self._get_indices(indices), GetAttribute(attr_name))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self.shared.call(self._get_indices(indices), _Setter(attr_name, value))

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        return self.shared.call(
            self._get_indices(indices), CallMethod(method_name, method_args, method_kwargs)
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self.shared.call(self._get_indices(indices), _WrapperCheck(wrapper_class))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self.shared.call(range(self.num_envs), CallMethod("render", (), {}))


# Picklable callables for SharedEnvs.call.


class _Setter:
    def __init__(self, name: str, value: Any) -> None:
        self.name, self.value = name, value

    def __call__(self, env: gym.Env) -> None:
        setattr(env, self.name, self.value)  # on the outermost wrapper, as DummyVecEnv does


class _WrapperCheck:
    def __init__(self, wrapper_class: type) -> None:
        self.wrapper_class = wrapper_class

    def __call__(self, env: gym.Env) -> bool:
        while isinstance(env, gym.Wrapper):
            if isinstance(env, self.wrapper_class):
                return True
            env = env.env
        return False
