"""Envs shared between the calling process and worker processes (:class:`SharedEnvs`): the calling
process steps the first share itself while each worker process steps another, one message per
worker per step; each share is an :class:`~xgo_gym.envs.env_group.EnvGroup`, or a
:class:`~xgo_gym.envs.batched.BatchedEnvGroup` where its envs batch (:func:`make_group`). The
vector envs of :mod:`xgo_gym.envs.vector` (Gymnasium) and :mod:`xgo_gym.vec_env` (SB3) are built
on it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import CloudpickleWrapper

from xgo_gym.envs.env_group import EnvGroup
from xgo_gym.errors import XgoError

__all__ = [
    "CallMethod",
    "EnvMaker",
    "GetAttribute",
    "SetAttribute",
    "SharedEnvs",
    "WorkerError",
    "default_workers",
    "make_group",
    "process_context",
]

#: How long a process polls for the next message before it blocks on it, s (see
#: :func:`_spin_until_readable`): longer than a policy's forward pass between two steps.
SPIN_SECONDS = 0.002


class WorkerError(XgoError):
    """A worker process failed in a way that cannot be raised again as itself (it died, or raised
    something that does not pickle)."""


def process_context(start_method: str | None = None):
    """The multiprocessing context worker processes start in: ``forkserver`` where there is one
    (as SB3's ``SubprocVecEnv``: safe with torch's threads in the calling process), else ``spawn``."""
    if start_method is None:
        start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    return mp.get_context(start_method)


def default_workers(n_envs: int) -> int:
    """Worker processes for ``n_envs`` envs: one per core besides the calling
    process's own, and fewer than the envs (the calling process keeps a share)."""
    return max(0, min(n_envs - 1, (os.cpu_count() or 1) - 1))


#: The EnvGroup methods a worker runs on request.
_COMMANDS = frozenset({"step_and_reset", "step_or_reset", "reset", "call"})


def _spin_until_readable(connection, seconds: float) -> None:
    """Poll ``connection`` for up to ``seconds`` before the caller blocks on it: a process woken
    from a blocking read starts ~0.2 ms late on a virtual machine, longer than a step's message.
    Within a rollout the next message comes sooner than that; between rollouts (while the policy
    trains) the wait is long and the caller blocks, leaving the core to the training."""
    deadline = time.perf_counter() + seconds
    while not connection.poll():
        if time.perf_counter() > deadline:
            return


#: The fewest envs a process steps as a batch: each env's step is its own, in Python, around the
#: batch's physics, and below 8 the batch's own cost outweighs what it saves (bench_env.md).
MIN_BATCH = 8


def make_group(env_fns: Sequence[Callable[[], gym.Env]], batched: bool = True, threads: int = 1) -> EnvGroup:
    """The envs of one process: a :class:`~xgo_gym.envs.batched.BatchedEnvGroup` (stepped as a batch
    where they allow it, with ``threads`` physics threads), or one by one if not ``batched`` or
    fewer than :data:`MIN_BATCH`."""
    if not batched or len(env_fns) < MIN_BATCH:
        return EnvGroup(env_fns)
    from xgo_gym.envs.batched import BatchedEnvGroup  # numba's import waits until a batch is made

    return BatchedEnvGroup(env_fns, threads=threads)


def _serve(remote, parent_remote, env_fns: CloudpickleWrapper, batched: bool = True) -> None:
    """A worker's loop: build its envs, then run the commands it is sent until told to close."""
    # Ctrl-C reaches the whole process group: the calling process decides what an interrupt means
    # (train.py saves, a sweep stops its trial) and closes its workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_remote.close()
    group = None
    try:
        group = make_group(env_fns.fn, batched)
        remote.send(("ok", None))
        while True:
            _spin_until_readable(remote, SPIN_SECONDS)
            command, args = remote.recv()
            if command == "close":
                break
            try:
                if command not in _COMMANDS:
                    raise WorkerError(f"unknown worker command {command!r}")
                answer = getattr(group, command)(*args)
            except Exception as exc:  # raised again in the calling process
                remote.send(("error", _portable(exc)))
            else:
                remote.send(("ok", answer))
    except (EOFError, BrokenPipeError):
        pass  # the calling process is gone: nothing to answer
    except Exception as exc:  # building the envs failed
        remote.send(("error", _portable(exc)))
    finally:
        if group is not None:
            group.close()
        remote.close()


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a :class:`WorkerError` carrying its traceback."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        text = "".join(traceback.format_exception(exc))
        return WorkerError(f"a worker raised {type(exc).__name__}: {exc}\n{text}")


class SharedEnvs:
    """N envs split into ``workers + 1`` contiguous shares: the first stepped in this process, each
    other one in a worker process of its own.

    Args:
        env_fns: one function per env, each returning a new env (sent to the workers with
            cloudpickle).
        workers: worker processes besides this one; 0 runs every env here. By default
            :func:`default_workers`, batched or not: a batched env's step is the env's own, in
            Python, around its batch's physics, so a batch per core beats one batch whose physics
            alone has every core (``docs/results/bench_env.md``).
        start_method: multiprocessing start method (default: ``forkserver`` where there is one,
            as SB3's ``SubprocVecEnv``: safe with torch's threads in the calling process).
        batched: each process steps its share as a batch where the envs allow it
            (:mod:`xgo_gym.envs.batched`: the same results, faster); ``False`` steps them one by one.
        threads: physics threads of this process's batch (default: every core without workers,
            else one: each process has a core).
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int | None = None,
        start_method: str | None = None,
        batched: bool = True,
        threads: int | None = None,
    ) -> None:
        n_envs = len(env_fns)
        if n_envs < 1:
            raise XgoError("a vector env needs at least one env function")
        if isinstance(threads, bool) or not (threads is None or isinstance(threads, int) and threads >= 1):
            raise XgoError(f"threads must be a positive integer, got {threads!r}")
        self.local: EnvGroup | None = None
        if workers is None:
            workers = default_workers(n_envs)
        if isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers < n_envs:
            raise XgoError(
                f"workers must be an integer in 0..{n_envs - 1} (each worker and this process need "
                f"an env at least), got {workers!r}"
            )
        self.workers = workers
        self.shares = [share.tolist() for share in np.array_split(np.arange(n_envs), workers + 1)]
        """The env indices of each share; share 0 is this process's."""
        self._where = [(s, i) for s, share in enumerate(self.shares) for i in range(len(share))]
        self._remotes: list = []
        self._processes: list = []
        self._pending = False
        self.closed = False
        self.batched = bool(batched)
        if workers:
            self._start([[env_fns[i] for i in share] for share in self.shares[1:]], start_method)
        if self.local is None:
            try:
                if threads is None:  # a process alone gives its physics every core; side by side, one each
                    threads = 1 if workers else (os.cpu_count() or 1)
                self.local = make_group([env_fns[i] for i in self.shares[0]], self.batched, threads)
            except BaseException:
                self._stop_workers()
                raise

    @property
    def processes(self) -> list:
        """The worker processes (``multiprocessing.Process``), share 1 onwards."""
        return list(self._processes)

    def _start(self, shares: list[list[Callable[[], gym.Env]]], start_method: str | None) -> None:
        context = process_context(start_method)
        for fns in shares:
            remote, work_remote = context.Pipe()
            # daemon: a worker dies with the calling process, never outlives it
            process = context.Process(
                target=_serve, args=(work_remote, remote, CloudpickleWrapper(fns), self.batched), daemon=True
            )
            process.start()
            work_remote.close()
            self._remotes.append(remote)
            self._processes.append(process)
        try:
            self._gather(range(len(self._remotes)))  # each worker has built its envs (or says why not)
        except WorkerError as exc:
            self._stop_workers()
            raise WorkerError(
                f"a worker process exited before it had built its envs ({exc}). A worker starts by importing the main module "
                f"({context.get_start_method()} start): a script that makes vector envs as it runs needs its code under "
                '`if __name__ == "__main__":`; or pass workers=0 to step every env in this process'
            ) from None
        except BaseException:
            self._stop_workers()
            raise

    # ------------------------------------------------------------------ messages

    def _send(self, worker: int, command: str, args: tuple) -> None:
        try:
            self._remotes[worker].send((command, args))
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

    def _gather(self, workers) -> list[Any]:
        """Each of ``workers``' answers; the first failure is raised once all have answered."""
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
                self._send(worker, "close", ())
            except WorkerError:
                pass
        for process in self._processes:
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
        for remote in self._remotes:
            remote.close()

    # ------------------------------------------------------------------ running the shares

    def start(self, command: str, args_per_share: Sequence[tuple]) -> None:
        """Send ``command`` to every worker with its share's arguments (share 0's are kept for
        :meth:`finish`, which runs it here while the workers work)."""
        for worker, args in enumerate(args_per_share[1:]):
            self._send(worker, command, args)
        self._pending = (command, args_per_share[0])

    def finish(self) -> list[Any]:
        """Run the started command on share 0, then collect the workers' answers: one result per
        share, in order. If any share fails, every worker's answer is still taken off the line
        and the first failure is raised."""
        command, args = self._pending
        self._pending = False
        try:
            own = getattr(self.local, command)(*args)
        except BaseException:
            try:
                self._gather(range(len(self._remotes)))
            finally:
                raise
        return [own, *self._gather(range(len(self._remotes)))]

    def run(self, command: str, args_per_share: Sequence[tuple]) -> list[Any]:
        """:meth:`start` and :meth:`finish`."""
        self.start(command, args_per_share)
        return self.finish()

    def split(self, values: Sequence[Any]) -> list[Any]:
        """``values`` (one per env) cut into the shares' parts."""
        return [values[share[0] : share[-1] + 1] for share in self.shares]

    def call(self, indices: Sequence[int], function: Callable[[gym.Env], Any]) -> list[Any]:
        """``function(env)`` (picklable) for each env at ``indices``, in that order."""
        locals_by_share: dict[int, list[int]] = {}
        for i in indices:
            share, local = self._where[i]
            locals_by_share.setdefault(share, []).append(local)
        args = [(locals_by_share.get(share, []), function) for share in range(len(self.shares))]
        answers = self.run("call", args)
        taken = [0] * len(self.shares)
        ordered = []
        for i in indices:
            share = self._where[i][0]
            ordered.append(answers[share][taken[share]])
            taken[share] += 1
        return ordered

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._pending:
            try:
                self._gather(range(len(self._remotes)))
            except Exception:
                pass  # closing anyway
        self.local.close()
        self._stop_workers()


class GetAttribute:
    def __init__(self, name: str) -> None:
        self.name = name

    def __call__(self, env: gym.Env) -> Any:
        return env.get_wrapper_attr(self.name)


class SetAttribute:
    def __init__(self, name: str, value: Any) -> None:
        self.name, self.value = name, value

    def __call__(self, env: gym.Env) -> None:
        env.set_wrapper_attr(self.name, self.value)


class CallMethod:
    def __init__(self, name: str, args: tuple, kwargs: dict, value_if_attribute: bool = False) -> None:
        self.name, self.args, self.kwargs = name, args, kwargs
        self.value_if_attribute = value_if_attribute

    def __call__(self, env: gym.Env) -> Any:
        function = env.get_wrapper_attr(self.name)
        if self.value_if_attribute and not callable(function):
            return function  # Gymnasium's call(): an attribute's value
        return function(*self.args, **self.kwargs)


class EnvMaker:
    """``gym.make(env_id, **kwargs)`` in whichever process calls it (xgo_gym registers the ids)."""

    def __init__(self, env_id: str, kwargs: dict[str, Any]) -> None:
        self.env_id, self.kwargs = env_id, kwargs

    def __call__(self) -> gym.Env:
        import xgo_gym.envs  # noqa: F401 - registers the ids in a fresh worker

        return gym.make(self.env_id, **self.kwargs)
