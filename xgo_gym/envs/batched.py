"""Envs of one id stepped as a batch: N robots' firmware and physics run together, behind their links.

:class:`BatchedEnvGroup` is what a process of the vector env (:mod:`xgo_gym.envs.vector`) steps
when its envs allow it: the same interface as :class:`~xgo_gym.envs.env_group.EnvGroup` and the same
results, bit for bit. Each env steps as itself, through its wrappers (``TimeLimit``, SB3's
``Monitor``, ...), its task and its client; only its board is not its own while it steps. The
boards are the rows of a :class:`~xgo_gym.sim.board_batch.BoardBatch` (the firmware over arrays,
the physics in one ``mujoco.batch`` call per physics step), and each env's link talks to its
row (:class:`BatchedBoard`) instead of to its :class:`~xgo_gym.sim.virtual_rider.VirtualRider`.

A step of the group runs each env's step as a coroutine (a greenlet): it goes as far as its link's
wait for the robot's next frame, which then waits for the batch; once every stepping env waits,
the batch runs every waiting board until it sends its frame or its link's deadline passes, as the
link would have run it alone, and each env's step goes on from there. What a step writes reaches
the row as bytes; set-point writes and reads of what the firmware's state answers (status,
odometry, attitude) are what the batch's boards take, anything else takes the board out of the
batch for the rest of that step. Whatever reaches an env other than a step of
the group (a reset, an attribute read, a render: :meth:`BatchedEnvGroup.call`) finds its board
given back first.

Envs are batched when all of them are simulated rider envs of one scene and robot profile, with
stream feedback (at any rate, with any fields), no link faults, no wire-time model and no
``human`` render mode (:func:`batch_refusal` says why not otherwise); the group then steps them
one by one as ``EnvGroup`` does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np
from greenlet import getcurrent, greenlet

from xgo_gym.envs.env_group import EnvGroup
from xgo_gym.envs.rider_env import RiderEnv
from xgo_gym.envs.sim_backend import SimBackend
from xgo_gym.sim.board_batch import BatchStateError, BoardBatch

__all__ = ["BatchedBoard", "BatchedEnvGroup", "batch_refusal"]


def batch_refusal(envs: Sequence[gym.Env]) -> str | None:
    """Why these envs cannot be stepped as a batch, or ``None`` if they can."""
    first = envs[0].unwrapped
    for env in envs:
        rider_env = env.unwrapped
        if not isinstance(rider_env, RiderEnv):
            return f"{type(rider_env).__name__} is not a rider env"
        backend = rider_env.backend
        if not isinstance(backend, SimBackend):
            return "a real robot is stepped by itself"
        if backend.faults is not None or backend.wire_time:
            return "link faults and the wire-time model are byte by byte"
        if rider_env.render_mode == "human":
            return "a viewer follows one env"
        if rider_env.feedback != "stream":
            return "the batch runs its boards until their stream's next frame"
        if (backend.scene, backend.profile) != (first.backend.scene, first.backend.profile):
            return "the envs differ in scene or robot profile"
    if first.robot_profile.stream is None:
        return "the profile streams nothing"
    return None


class BatchedBoard:
    """Board ``index`` of a :class:`BatchedEnvGroup`'s batch, as a link sees a board
    (:class:`~xgo_gym.link.sim_link.Board`): bytes in, bytes out, the time, a wait for output."""

    def __init__(self, group: BatchedEnvGroup, index: int, backend: SimBackend) -> None:
        self.group, self.index, self.backend = group, index, backend
        self.tick_time = group.batch.tick_time
        self._times = group.batch.time  # a live view of the batch's times
        self.output = bytearray()
        """What the board has sent (its frames, its replies), for the link to take."""

    @property
    def time(self) -> float:
        return float(self._times[self.index])

    def receive(self, data: bytes) -> None:
        try:
            self.output += self.group.batch.receive(self.index, data)
        except BatchStateError:  # bytes the batch does not take: the board takes them by itself
            self.group.leave_batch(self.index)
            self.backend.board.receive(data)

    def take_output(self) -> bytes:
        data = bytes(self.output)
        self.output.clear()
        return data

    def tick(self) -> None:
        raise BatchStateError("a board of a batch runs only while its link waits for it (run_until)")

    def run_until(self, deadline: float) -> None:
        if not self.output:  # a reply is there already: the board need not run
            self.group.run_board_until(self.index, deadline)

    def push(self, impulse_x: float, impulse_y: float) -> None:
        self.group.batch.push(self.index, impulse_x, impulse_y)

    def chassis_state(self) -> tuple[float, float, float, float, float, float]:
        return self.group.batch.chassis_state(self.index)


class BatchedEnvGroup(EnvGroup):
    """:class:`~xgo_gym.envs.env_group.EnvGroup` over a batch (see the module's docstring).

    Args:
        env_fns: one function per env, each returning a new env.
        threads: threads of the batch's physics (1 where other processes share the cores).
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], threads: int = 1) -> None:
        super().__init__(env_fns)
        self.threads = threads
        self.refusal = batch_refusal(self.envs)
        """Why the envs are stepped one by one (``None``: they are batched)."""
        self.batch: BoardBatch | None = None
        self.boards: list[BatchedBoard] = []
        self._backends: list[SimBackend] = [env.unwrapped.backend for env in self.envs]
        self.in_batch = np.zeros(len(self.envs), dtype=bool)
        self._steps: list[greenlet | None] = [None] * len(self.envs)
        """Each env's coroutine of steps (:meth:`_stepping`)."""
        self._mid_step = np.zeros(len(self.envs), dtype=bool)
        """Which envs' coroutines are within a step."""
        self._deadlines = np.full(len(self.envs), -np.inf)
        """Until when each env's link waits for its board (-inf: it does not wait)."""

    # ------------------------------------------------------------------ EnvGroup's interface

    def reset(self, seeds, options, local=None):
        indices = range(len(self.envs)) if local is None else local
        for i in indices:
            self.leave_batch(i)
        observations, infos = super().reset(seeds, options, local)
        if self.refusal is None:
            if self.batch is None and all(backend.board is not None for backend in self._backends):
                self._build_batch()
            else:
                for i in indices:
                    self._to_batch(i)
        return observations, infos

    def _step_envs(self, actions: np.ndarray, stepping) -> list:
        if self.batch is None:
            return super()._step_envs(actions, stepping)
        return self._step(actions, np.asarray(stepping, dtype=bool))

    def _reset_env(self, i: int) -> tuple:
        self.leave_batch(i)
        observation, info = self.envs[i].reset()
        self._to_batch(i)
        return observation, info

    def call(self, local, function):
        for i in local:
            self.leave_batch(i)
        answers = super().call(local, function)
        for i in local:
            self._to_batch(i)
        return answers

    def close(self) -> None:
        for i in range(len(self.envs)):
            self.leave_batch(i)
        super().close()

    # ------------------------------------------------------------------ boards in and out

    def _build_batch(self) -> None:
        self.batch = BoardBatch([backend.board for backend in self._backends], self.threads)
        self.boards = [BatchedBoard(self, i, backend) for i, backend in enumerate(self._backends)]
        for i, backend in enumerate(self._backends):
            backend.join_batch(self.boards[i])
        self.in_batch[:] = True

    def leave_batch(self, i: int) -> None:
        """Env ``i``'s board takes its state back from the batch, and runs by itself from now on
        (until the group takes it over again: after a step, a reset or an attribute read)."""
        if self.batch is None or not self.in_batch[i]:
            return
        self.batch.store(i)
        self._backends[i].leave_batch()
        self.in_batch[i] = False

    def _to_batch(self, i: int) -> None:
        """The batch takes env ``i``'s board over (it stays by itself if the batch cannot run it)."""
        if self.batch is None or self.in_batch[i]:
            return
        if batch_refusal([self.envs[i]]) is not None:  # a set_attr, say, made it one to step alone
            return
        try:
            self.batch.load(i)
        except BatchStateError:
            return
        self._backends[i].join_batch(self.boards[i])
        self.in_batch[i] = True

    # ------------------------------------------------------------------ a batched step

    def _step(self, actions: np.ndarray, stepping: np.ndarray) -> list:
        """The step results of the ``stepping`` envs, as their wrapper chains return them (``None``
        for the others): each env's step runs until its link waits for the batch; the batch then
        runs the waiting boards, and their steps go on, until every step is done. An env whose
        step raises stops the group's step there, as one by one (the envs before it finish theirs)."""
        results: list = [None] * len(self.envs)
        errors: list[BaseException] = []
        for i in np.flatnonzero(stepping).tolist():
            try:
                if self.in_batch[i]:
                    self._go_on(i, results, (actions[i],))
                else:
                    results[i] = self.envs[i].step(actions[i])
                    self._to_batch(i)
            except Exception as exc:
                errors.append(exc)
                break
        while (self._deadlines > -np.inf).any():
            try:
                waited = self._run_waiting()
            except Exception as exc:  # the physics failed: every waiting step ends with its error
                errors.append(exc)
                for i in np.flatnonzero(self._deadlines > -np.inf).tolist():
                    self._deadlines[i] = -np.inf
                    self._mid_step[i] = False
                    try:
                        self._steps[i].throw(exc)
                    except Exception:
                        pass  # the step's own end: the error already stands first
                break
            for i in waited:
                try:
                    self._go_on(i, results)
                except Exception as exc:
                    errors.append(exc)
        for i in np.flatnonzero(stepping & ~self.in_batch).tolist():
            self._to_batch(i)  # a board that left the batch during its step
        if errors:
            raise errors[0]
        return results

    def _go_on(self, i: int, results: list, start: tuple | None = None) -> None:
        """Start env ``i``'s step (``start``: its action), or go on with it: it runs until its
        link waits (its deadline set) or its step is done (its result in ``results``)."""
        step = self._steps[i]
        if start is not None and self._mid_step[i] and not step.dead:
            step.throw()  # a step left waiting by another's error: it ends, unseen
        if step is None or step.dead:
            step = self._steps[i] = greenlet(self._stepping(i))
        step.parent = getcurrent()
        self._mid_step[i] = True
        try:
            done = step.switch(*start) if start is not None else step.switch()
        except BaseException:
            self._mid_step[i] = False
            raise
        if done is not None:
            self._mid_step[i] = False
            results[i] = done[0]

    def _stepping(self, i: int) -> Callable:
        """The coroutine of env ``i``'s steps: each through its wrapper chain, handed to the group."""
        env = self.envs[i]

        def steps(action):
            while True:
                action = getcurrent().parent.switch((env.step(action),))

        return steps

    def run_board_until(self, i: int, deadline: float) -> None:
        """Env ``i``'s link waits for its board's next bytes until ``deadline``: within a step of the
        group, the step waits for the batch; outside one, the batch runs that board alone."""
        self._deadlines[i] = deadline
        if getcurrent() is self._steps[i]:
            getcurrent().parent.switch(None)
        else:
            self._run_waiting()

    def _run_waiting(self) -> list[int]:
        """Run every waiting board until it sends a frame or its deadline has passed; which
        boards waited (their frames are on their rows' output)."""
        waiting = np.flatnonzero(self._deadlines > -np.inf)
        sent, frames = self.batch.run_until(waiting, self._deadlines)
        for i, frame in zip(np.flatnonzero(sent).tolist(), frames):
            self.boards[i].output += frame.tobytes()
        self._deadlines[:] = -np.inf
        return waiting.tolist()
