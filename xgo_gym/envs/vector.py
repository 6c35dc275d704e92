"""A Gymnasium vector env of the rider's ids: N envs shared between the calling process and
worker processes; the ids' vector entry point.

Gymnasium's sync vector env steps every env in the calling process (one core), its async one gives
each env a process of its own, which on a 2-core machine costs more in messages (one round trip per
env per step) than the second core gives (SB3's two vector envs are the same two designs). Here the
N envs are split into shares (:class:`SharedEnvs`): the calling process steps the first share
itself while each worker process steps another, and one message per worker carries a step's
actions out and its results back. The worker's wake-up, ~0.2 ms on this project's virtual
machines, is hidden behind the calling process's own share. By default there is a worker per
spare core, and each process steps its share as a batch (below) when it holds
:data:`~xgo_gym.envs.workers.MIN_BATCH` envs or more: a batched env's step is still the env's own,
in Python, so a batch per core beats one batch whose physics alone has every core
(``docs/results/bench_env.md``).

``gym.make_vec("XGO/RiderBalance-v1", num_envs=8)`` (the vector entry point is the default mode
for these ids; ``workers=`` sets the worker processes) gives what Gymnasium's ``SyncVectorEnv``
gives, bitwise: next-step autoreset, infos batched with their ``_name`` masks, ``reset_mask``.
:class:`~xgo_gym.vec_env.WorkerVecEnv` is the same for Stable-Baselines3.

Unlike the vector envs they stand in for, the shares' infos are not deep-copied (each env builds
fresh info dicts every step), and an exception in a worker (a NaN action, say) is raised again in
the calling process as itself, instead of a broken pipe.

Each process steps its share as a batch (:class:`~xgo_gym.envs.batched.BatchedEnvGroup`): each
env's step its own, its robot's board a row of a batched simulator (the firmware of its robots
compiled over arrays, their physics in one ``mujoco.batch`` call per physics step, one thread
when workers share the cores, every core's when the process is alone), the results bitwise those
of the envs stepped one by one (``batched=False``). Why ``mujoco.batch``: ``train/bench_env.py`` measures
the ways to step N physics states between two firmware ticks (``docs/results/bench_env.md``):
a ``mujoco.rollout`` over them with one thread is about as fast as a loop of ``mj_step``, and with a
thread per core it is no faster, even with a persistent pool; ``mujoco.batch`` (MuJoCo's many
simulations of one model on a thread pool, bit-identical to the loop) is the one that gains from a
thread per core.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from xgo_gym.envs.workers import (
    CallMethod,
    EnvMaker,
    GetAttribute,
    SetAttribute,
    SharedEnvs,
)
from xgo_gym.errors import XgoError

__all__ = ["RiderVectorEnv", "make_task_vector_env", "make_vector_env"]


class RiderVectorEnv(gym.vector.VectorEnv):
    """A Gymnasium vector env over :class:`SharedEnvs`, with next-step autoreset (see the
    module's docstring); the registered ids' vector entry point.

    Args:
        env_fns: one function per env, each returning a new env.
        workers: worker processes besides this one (default: one per spare core:
            :class:`SharedEnvs`).
        start_method: multiprocessing start method (default: ``forkserver`` where there is one).
        batched: step each process's envs as a batch where they allow it (see :class:`SharedEnvs`).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int | None = None,
        start_method: str | None = None,
        batched: bool = True,
    ) -> None:
        self.shared = SharedEnvs(env_fns, workers, start_method, batched)
        """The envs and their worker processes."""
        first = self.shared.local.envs[0]
        self.num_envs = len(env_fns)
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(first.observation_space, self.num_envs)
        self.action_space = batch_space(first.action_space, self.num_envs)
        self.metadata = {**first.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}
        self.render_mode = first.render_mode
        self._finished = np.zeros(self.num_envs, dtype=bool)
        self._observations: np.ndarray | None = None

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise XgoError(f"reset needs one seed per env ({self.num_envs}), got {len(seeds)}")
        if options is not None and "reset_mask" in options:
            options = dict(options)
            mask = np.asarray(options.pop("reset_mask"))
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise XgoError(f"options['reset_mask'] must be {self.num_envs} booleans, at least one true")
            if self._observations is None:
                raise XgoError("the first reset resets every env: reset_mask comes later")
        else:
            mask = np.ones(self.num_envs, dtype=bool)
        envs = self.shared
        args = []
        for share in envs.shares:
            local = [j for j, i in enumerate(share) if mask[i]]
            args.append(([seeds[share[j]] for j in local], [options] * len(local), local))
        results = envs.run("reset", args)
        indices = np.flatnonzero(mask)
        observations = [observation for share, _ in results for observation in share]
        if self._observations is None:
            self._observations = np.stack(observations)
        else:
            self._observations[indices] = np.stack(observations)
        infos: dict[str, Any] = {}
        for i, info in zip(indices.tolist(), (info for _, share in results for info in share)):
            infos = self._add_info(infos, info, i)
        self._finished[indices] = False
        return self._observations.copy(), infos

    def step(self, actions):
        actions = np.asarray(actions)
        envs = self.shared
        finished = envs.split(self._finished.tolist())
        results = envs.run(
            "step_or_reset", [(part, done) for part, done in zip(envs.split(actions), finished)]
        )
        observations, rewards, terminations, truncations, share_infos = zip(*results)
        infos: dict[str, Any] = {}
        for i, info in enumerate(info for share in share_infos for info in share):
            infos = self._add_info(infos, info, i)
        terminations, truncations = np.concatenate(terminations), np.concatenate(truncations)
        self._finished = terminations | truncations
        self._observations = np.concatenate(observations)
        return self._observations.copy(), np.concatenate(rewards), terminations, truncations, infos

    def render(self):
        return tuple(self.shared.call(range(self.num_envs), CallMethod("render", (), {})))

    def call(self, name: str, *args, **kwargs) -> tuple[Any, ...]:
        """``env.<name>(*args, **kwargs)`` (or the attribute's value) in every env, as SyncVectorEnv's."""
        return tuple(
            self.shared.call(range(self.num_envs), CallMethod(name, args, kwargs, value_if_attribute=True))
        )

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(self.shared.call(range(self.num_envs), GetAttribute(name)))

    def set_attr(self, name: str, values: list[Any] | tuple[Any, ...] | Any) -> None:
        """Set ``name`` in every env: to ``values[i]`` in env ``i`` if a list or tuple, else to
        ``values`` in all (as SyncVectorEnv's)."""
        if not isinstance(values, (list, tuple)):
            self.shared.call(range(self.num_envs), SetAttribute(name, values))
            return
        if len(values) != self.num_envs:
            raise XgoError(f"set_attr needs one value per env ({self.num_envs}), got {len(values)}")
        for i, value in enumerate(values):
            self.shared.call([i], SetAttribute(name, value))

    def close_extras(self, **kwargs: Any) -> None:
        self.shared.close()


# Picklable callables for SharedEnvs.call (a lambda would not pickle on its way to a worker).


def make_vector_env(
    env_id: str, num_envs: int = 1, workers: int | None = None, batched: bool = True, **kwargs: Any
) -> RiderVectorEnv:
    """The vector entry point of ``env_id``: ``num_envs`` envs made with ``kwargs`` (as
    ``gym.make(env_id, **kwargs)`` would), shared with ``workers`` worker processes, each
    process's share stepped as a batch unless ``batched=False``."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise XgoError(f"num_envs must be a positive integer, got {num_envs!r}")
    if not isinstance(batched, bool):
        raise XgoError(f"batched must be True or False, got {batched!r}")
    return RiderVectorEnv([EnvMaker(env_id, dict(kwargs)) for _ in range(num_envs)], workers, batched=batched)


def make_task_vector_env(
    num_envs: int = 1, *, task: str, workers: int | None = None, batched: bool = True, **kwargs: Any
) -> RiderVectorEnv:
    """The simulation ids' vector entry point: Gymnasium passes the id's ``task`` (or the one given
    to ``make_vec``) and the rest of the env options. The envs are made under the simulation id of
    that task (a task file names its id), so that they are what ``gym.make`` makes for it."""
    from xgo_gym.envs import TASK_IDS
    from xgo_gym.envs.tasks import load_task

    env_id = TASK_IDS.get(task) if isinstance(task, str) else None
    if env_id is None:
        env_id = load_task(task).id
        if env_id not in TASK_IDS.values():
            raise XgoError(
                f"the task {task!r} names the id {env_id!r}, which is not registered: make its envs with "
                "vectorization_mode='sync', or register its id"
            )
    return make_vector_env(env_id, num_envs, workers, batched, task=task, **kwargs)
