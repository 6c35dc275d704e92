"""Stable-Baselines3 vector envs for the rider: N envs stepped in K worker processes.

SB3 ships two: :class:`~stable_baselines3.common.vec_env.DummyVecEnv` steps every env in the
training process (one core), and :class:`~stable_baselines3.common.vec_env.SubprocVecEnv` gives
each env a process of its own, which on a 2-core machine costs more in messages (one round trip per
env per step) than the second core gives. :class:`WorkerVecEnv` sits between them: the N envs are
shared among K workers (K = the cores, by default), each worker steps its share in turn, and one
message per worker carries a step's actions out and its results back.

What an SB3 algorithm sees is exactly what a ``DummyVecEnv`` of the same envs would give it: the
same autoreset (``terminal_observation`` and ``TimeLimit.truncated`` in ``infos``, the reset's
info in ``reset_infos``), float32 rewards, and seeds that go to the same envs. A training run is
the same run, bitwise, with either (``tests/test_vec_env.py``).

Two more differences from SB3's own: a step's ``infos`` are not deep-copied (each env builds fresh
info dicts every step, so a copy of the list is enough; the deep copy cost ~12 µs per env-step,
as much as the rider's whole reward computation), and an exception in a worker (a NaN action,
say) is raised again in the training process as itself, instead of a broken pipe.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from xgo_gym.errors import XgoError

__all__ = ["EnvGroup", "WorkerError", "WorkerVecEnv", "default_workers"]

#: How long a process polls for the next message before it blocks on it, s (see
#: :func:`_spin_until_readable`): longer than a policy's forward pass between two steps.
SPIN_SECONDS = 0.002


class WorkerError(XgoError):
    """A worker process failed in a way that cannot be raised again as itself (it died, or raised
    something that does not pickle)."""


def default_workers(n_envs: int) -> int:
    """Worker processes for ``n_envs`` envs: one per core besides the training process's own, and
    fewer than the envs (the training process keeps a share)."""
    return max(0, min(n_envs - 1, (os.cpu_count() or 1) - 1))


class EnvGroup:
    """Some envs stepped in turn with SB3's autoreset; what one worker (or the training process,
    with no workers) runs.

    Args:
        env_fns: one function per env, each returning a new env.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]]) -> None:
        self.envs = [fn() for fn in env_fns]
        if len({id(env.unwrapped) for env in self.envs}) != len(self.envs):
            raise XgoError("each env function must return a new env (got the same one twice)")

    def step(self, actions: np.ndarray):
        """Step each env with its action; a finished episode is reset at once, as in SB3."""
        observations, rewards, dones, infos, reset_infos = [], [], [], [], []
        for env, action in zip(self.envs, actions):
            observation, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            reset_info = None
            if done:
                info["terminal_observation"] = observation
                observation, reset_info = env.reset()
            observations.append(observation)
            rewards.append(reward)
            dones.append(done)
            infos.append(info)
            reset_infos.append(reset_info)
        # float32 rewards and bool dones: what DummyVecEnv's buffers hold.
        return (
            np.stack(observations),
            np.array(rewards, dtype=np.float32),
            np.array(dones, dtype=bool),
            infos,
            reset_infos,
        )

    def reset(self, seeds: Sequence[int | None], options: Sequence[dict]):
        """Reset every env (with its seed and options); the observations and the reset infos."""
        observations, reset_infos = [], []
        for env, seed, option in zip(self.envs, seeds, options):
            observation, info = env.reset(seed=seed, **({"options": option} if option else {}))
            observations.append(observation)
            reset_infos.append(info)
        return np.stack(observations), reset_infos

    def call(self, local: Sequence[int], function: Callable[[gym.Env], Any]) -> list[Any]:
        """``function(env)`` for the envs at the ``local`` indices."""
        return [function(self.envs[i]) for i in local]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _spin_until_readable(connection, seconds: float) -> None:
    """Poll ``connection`` for up to ``seconds`` before the caller blocks on it: a process woken
    from a blocking read starts ~0.2 ms late on a virtual machine, longer than a step's message.
    Within a rollout the next message comes sooner than that; between rollouts (while the policy
    trains) the wait is long and the caller blocks, leaving the core to the training."""
    deadline = time.perf_counter() + seconds
    while not connection.poll():
        if time.perf_counter() > deadline:
            return


def _is_wrapped(env: gym.Env, wrapper_class: type) -> bool:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, wrapper_class):
            return True
        env = env.env
    return False


def _serve(remote, parent_remote, env_fns: CloudpickleWrapper) -> None:
    """A worker's loop: build its envs, then answer commands until told to close."""
    parent_remote.close()
    group = None
    try:
        group = EnvGroup(env_fns.var)
        remote.send(("ok", None))
        while True:
            _spin_until_readable(remote, SPIN_SECONDS)
            command, data = remote.recv()
            try:
                if command == "step":
                    answer = group.step(data)
                elif command == "reset":
                    answer = group.reset(*data)
                elif command == "call":
                    answer = group.call(*data)
                elif command == "close":
                    break
                else:
                    raise WorkerError(f"unknown worker command {command!r}")
            except Exception as exc:  # raised again in the training process
                remote.send(("error", _portable(exc)))
            else:
                remote.send(("ok", answer))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass  # the training process is gone: nothing to answer
    except Exception as exc:  # building the envs failed
        remote.send(("error", _portable(exc)))
    finally:
        if group is not None:
            group.close()
        remote.close()


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a :class:`WorkerError` carrying its traceback."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        text = "".join(traceback.format_exception(exc))
        return WorkerError(f"a worker raised {type(exc).__name__}: {exc}\n{text}")


class WorkerVecEnv(VecEnv):
    """N envs shared between the training process and ``workers`` worker processes (see the
    module's docstring).

    The training process steps the first share itself while the workers step theirs, so that a
    worker's wake-up (~0.2 ms on this project's virtual machines, per message) is hidden behind
    work: on 2 cores one worker, and the step costs the larger share plus the return of the
    results.

    Args:
        env_fns: one function per env, each returning a new env (as for SB3's vec envs; they are
            sent to the workers with cloudpickle).
        workers: worker processes besides the training process (default: :func:`default_workers`);
            0 steps every env here. The envs are split into ``workers + 1`` contiguous shares, as
            evenly as they go.
        start_method: multiprocessing start method (default: ``forkserver`` where there is one,
            as SB3's ``SubprocVecEnv``: safe with torch's threads in the training process).
    """

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        workers: int | None = None,
        start_method: str | None = None,
    ) -> None:
        n_envs = len(env_fns)
        if n_envs < 1:
            raise XgoError("a vector env needs at least one env function")
        workers = default_workers(n_envs) if workers is None else workers
        if isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers < n_envs:
            raise XgoError(
                f"workers must be an integer in 0..{n_envs - 1} (one env each at least), got {workers!r}"
            )
        self.workers = workers
        self.closed = False
        self._waiting = False
        self._remotes: list = []
        self._processes: list = []
        self._shares = [share.tolist() for share in np.array_split(np.arange(n_envs), workers + 1)]
        self._where = [(w, i) for w, share in enumerate(self._shares) for i in range(len(share))]
        if workers:
            self._start([[env_fns[i] for i in share] for share in self._shares[1:]], start_method)
        try:
            self._group = EnvGroup([env_fns[i] for i in self._shares[0]])
        except BaseException:
            self._stop_workers()
            raise
        first = self._group.envs[0]
        super().__init__(n_envs, first.observation_space, first.action_space)

    def _start(self, shares: list[list[Callable[[], gym.Env]]], start_method: str | None) -> None:
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        context = mp.get_context(start_method)
        for fns in shares:
            remote, work_remote = context.Pipe()
            # daemon: a worker dies with the training process, never outlives it
            process = context.Process(
                target=_serve, args=(work_remote, remote, CloudpickleWrapper(fns)), daemon=True
            )
            process.start()
            work_remote.close()
            self._remotes.append(remote)
            self._processes.append(process)
        try:
            self._gather()  # each worker says it has built its envs (or why not)
        except BaseException:
            self._stop_workers()
            raise

    # ------------------------------------------------------------------ messages

    def _send(self, worker: int, command: str, data: Any = None) -> None:
        try:
            self._remotes[worker].send((command, data))
        except (BrokenPipeError, OSError) as exc:
            raise WorkerError(f"worker {worker + 1} is gone ({exc}); its envs cannot be reached") from None

    def _receive(self, worker: int) -> Any:
        remote = self._remotes[worker]
        try:
            _spin_until_readable(remote, SPIN_SECONDS)
            status, answer = remote.recv()
        except (EOFError, OSError):
            self._processes[worker].join(timeout=1.0)
            code = self._processes[worker].exitcode
            raise WorkerError(f"worker {worker + 1} died (exit code {code}); its envs are lost") from None
        if status == "error":
            raise answer
        return answer

    def _gather(self, workers: Sequence[int] | None = None) -> list[Any]:
        """Each worker's answer; the first failure is raised once all have answered."""
        workers = range(len(self._remotes)) if workers is None else workers
        answers, failure = [], None
        for worker in workers:
            try:
                answers.append(self._receive(worker))
            except Exception as exc:
                failure = failure or exc
                answers.append(None)
        if failure is not None:
            raise failure
        return answers

    def _stop_workers(self) -> None:
        for worker in range(len(self._remotes)):
            try:
                self._send(worker, "close")
            except WorkerError:
                pass
        for process in self._processes:
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
        for remote in self._remotes:
            remote.close()

    # ------------------------------------------------------------------ the VecEnv interface

    def step_async(self, actions: np.ndarray) -> None:
        # The workers start at once; the training process steps its own share in step_wait.
        shares = self._shares
        for worker, share in enumerate(shares[1:]):
            self._send(worker, "step", actions[share[0] : share[-1] + 1])
        self._actions = actions[: len(shares[0])]
        self._waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        self._waiting = False
        try:
            own = self._group.step(self._actions)
        except BaseException:
            try:
                self._gather()  # the workers stepped too: take their answers off the line
            finally:
                raise
        results = [own, *self._gather()]
        observations, rewards, dones, infos, reset_infos = zip(*results)
        for i, reset_info in enumerate(r for share in reset_infos for r in share):
            if reset_info is not None:
                self.reset_infos[i] = reset_info
        infos = [info for share in infos for info in share]
        return np.concatenate(observations), np.concatenate(rewards), np.concatenate(dones), infos

    def reset(self) -> VecEnvObs:
        seeds, options, shares = self._seeds, self._options, self._shares
        for worker, share in enumerate(shares[1:]):
            self._send(worker, "reset", ([seeds[i] for i in share], [options[i] for i in share]))
        own = self._group.reset([seeds[i] for i in shares[0]], [options[i] for i in shares[0]])
        results = [own, *self._gather()]
        self.reset_infos = [info for _, share in results for info in share]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([observations for observations, _ in results])

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._waiting:
            try:
                self._gather()
            except Exception:
                pass  # closing anyway
        self._group.close()
        self._stop_workers()

    def _call(self, indices: VecEnvIndices, function: Callable[[gym.Env], Any]) -> list[Any]:
        """``function(env)`` for each env at ``indices``, in that order."""
        indices = list(self._get_indices(indices))
        by_share: dict[int, list[int]] = {}
        for i in indices:
            share, local = self._where[i]
            by_share.setdefault(share, []).append(local)
        remote = [share for share in by_share if share > 0]
        for share in remote:
            self._send(share - 1, "call", (by_share[share], function))
        try:
            answers = {0: self._group.call(by_share[0], function)} if 0 in by_share else {}
        except BaseException:
            try:
                self._gather([share - 1 for share in remote])  # take the workers' answers off the line
            finally:
                raise
        answers.update(zip(remote, self._gather([share - 1 for share in remote])))
        taken = dict.fromkeys(by_share, 0)
        ordered = []
        for i in indices:
            share = self._where[i][0]
            ordered.append(answers[share][taken[share]])
            taken[share] += 1
        return ordered

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call(indices, _Getter(attr_name))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call(indices, _Setter(attr_name, value))

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        return self._call(indices, _MethodCall(method_name, method_args, method_kwargs))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call(indices, _WrapperCheck(wrapper_class))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self._call(None, _MethodCall("render", (), {}))


# Picklable callables for _call (lambdas would need cloudpickle on the way back as well).


class _Getter:
    def __init__(self, name: str) -> None:
        self.name = name

    def __call__(self, env: gym.Env) -> Any:
        return env.get_wrapper_attr(self.name)


class _Setter:
    def __init__(self, name: str, value: Any) -> None:
        self.name, self.value = name, value

    def __call__(self, env: gym.Env) -> None:
        setattr(env, self.name, self.value)  # on the outermost wrapper, as DummyVecEnv does


class _MethodCall:
    def __init__(self, name: str, args: tuple, kwargs: dict) -> None:
        self.name, self.args, self.kwargs = name, args, kwargs

    def __call__(self, env: gym.Env) -> Any:
        return env.get_wrapper_attr(self.name)(*self.args, **self.kwargs)


class _WrapperCheck:
    def __init__(self, wrapper_class: type) -> None:
        self.wrapper_class = wrapper_class

    def __call__(self, env: gym.Env) -> bool:
        return _is_wrapped(env, self.wrapper_class)
