"""Envs of one id stepped as a batch: the rider's envs' steps for N robots in a few compiled calls.

Over 500 lines: the batch re-does, over arrays, the client's receive path and the balance and
velocity tasks' step (:meth:`BatchedEnvGroup._complete_steps`), and loads and stores each env's
state; task functions over n >= 1 rows, shared with :class:`~xgo_gym.envs.rider_env.RiderEnv`,
would take that second copy away.

:class:`BatchedEnvGroup` is what a process of the vector env (:mod:`xgo_gym.envs.vector`) steps
when its envs allow it: the same interface as :class:`~xgo_gym.envs.env_group.EnvGroup` and the same
results, bit for bit, computed for all its envs at once:

* the actions are checked, clipped and rate-limited, turned into set-points and encoded into the
  three write frames each robot gets (:func:`~xgo_gym.envs.batch_kernels.setpoint_frames`);
* the boards take those frames and run a feedback period in a :class:`~xgo_gym.sim.board_batch.BoardBatch`
  (the firmware over arrays, the physics in one ``mujoco.batch`` call per tick), pushes included;
* the feedback frames are checked and decoded, judged by the plausibility check and placed on the
  20 ms grid, as the client does (:func:`~xgo_gym.envs.batch_kernels.receive_packets`);
* for the :class:`~xgo_gym.envs.rider_env.RiderEnv` tasks (balance, velocity), the observation,
  reward inputs, truth and episode end are computed over arrays too
  (:func:`~xgo_gym.envs.batch_kernels.task_arrays`), the reward terms by the task's own functions
  compiled (:func:`~xgo_gym.envs.batch_kernels.reward_terms`), the infos one dict per env; a
  subclass (the waypoint task) gets its own scalar ``_complete_step`` per env.

Each env stays a whole env: it is reset, randomized, seeded, rendered and asked for attributes as
itself, through its wrappers (``TimeLimit``, SB3's ``Monitor``, ...). Its step result, made by the
batch, is handed to its own wrapper chain, so that every wrapper does what it does. The batch
loads an env's state after each reset and gives it back whenever anything other than a batched
step touches the env (:meth:`BatchedEnvGroup.call`, a reset); a step that leaves the common path
(an implausible frame, an invalid action, a board in a state the batch does not step) is finished
by the env's own objects from where the batch stands.

Envs are batched when all of them are simulated rider envs of one task, profile and observation
set, with stream feedback, no link faults, no wire-time model, no ``human`` render mode and no
action wrapper, a stream of one frame per step that carries every documented field
(:func:`batch_refusal` says why not otherwise); the group then steps them one by one as
``EnvGroup`` does.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import astuple

import gymnasium as gym
import numpy as np

from xgo_gym.envs.batch_kernels import TERM_CODES, receive_packets, reward_terms, setpoint_frames, task_arrays
from xgo_gym.envs.env_group import EnvGroup
from xgo_gym.envs.rewards import upright_gate
from xgo_gym.envs.rider_env import END_FALLEN, END_TILT, END_TIME_LIMIT, RiderEnv
from xgo_gym.envs.sim_backend import SimBackend
from xgo_gym.errors import LinkDisconnectedError, LinkError, ProtocolError
from xgo_gym.geometry import WHEEL_RADIUS
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, ODOMETRY_FIELDS, Feedback
from xgo_gym.protocol.frame_arrays import encode_frames
from xgo_gym.protocol.frames import WRITE_TYPES, Frame
from xgo_gym.protocol.plausibility import CIRCULAR_FIELDS, PLAUSIBLE_RANGES, PLAUSIBLE_RATES, PLAUSIBLE_STEPS
from xgo_gym.protocol.registers import BY_NAME
from xgo_gym.rider import FEEDBACK_PERIOD, PACING_TOLERANCE
from xgo_gym.sim.board_batch import SETPOINT_REGISTERS, BatchStateError, BoardBatch

__all__ = ["BatchedEnvGroup", "batch_refusal"]

_FIELD = {name: i for i, name in enumerate(FEEDBACK_FIELDS)}
_TRUTH_KEYS = (
    "x_position", "y_position", "z_position", "forward_velocity", "forward_displacement", "heading",
    "yaw_rate", "sim_time",
)  # fmt: skip


def batch_refusal(envs: Sequence[gym.Env]) -> str | None:
    """Why these envs cannot be stepped as a batch, or ``None`` if they can."""
    first = envs[0].unwrapped
    for env in envs:
        rider_env = env.unwrapped
        if not isinstance(rider_env, RiderEnv):
            return f"{type(rider_env).__name__} is not a rider env"
        wrapper = env
        while isinstance(wrapper, gym.Wrapper):
            if isinstance(wrapper, gym.ActionWrapper):
                return f"the wrapper {type(wrapper).__name__} changes the actions"
            wrapper = wrapper.env
        backend = rider_env.backend
        if not isinstance(backend, SimBackend):
            return "a real robot is stepped by itself"
        if backend.faults is not None or backend.wire_time:
            return "link faults and the wire-time model are byte by byte"
        if rider_env.render_mode == "human":
            return "a viewer follows one env"
        if rider_env.feedback != "stream" or rider_env.feedback_timeout < FEEDBACK_PERIOD:
            return "the batch takes the stream's frame of every feedback period"
        same = (
            type(rider_env),
            rider_env.task.path,
            rider_env.robot_profile,
            rider_env.observation_set,
            backend.scene,
        )
        if same != (
            type(first),
            first.task.path,
            first.robot_profile,
            first.observation_set,
            first.backend.scene,
        ):
            return "the envs differ in task, profile, observation set or scene"
    profile = first.robot_profile
    if profile.stream is None or abs(profile.stream.rate_hz * FEEDBACK_PERIOD - 1.0) > 1e-9:
        return "the profile streams at another rate than one frame per step"
    if profile.documented_fields - profile.streamed_fields:
        return "the stream leaves fields to be read from registers every step"
    if profile.streamed_fields & set(ODOMETRY_FIELDS):
        return "the batched envs are not checked bitwise on a stream that carries the stock odometry"
    return None


class _SetpointFrames:
    """The client's set-point writes over arrays: each robot's speed, yaw rate and height, encoded
    by the profile's codecs within the client's safety caps, as write frames of its write TYPE."""

    def __init__(self, client, height_mid: float, height_half: float) -> None:
        self.height_mid, self.height_half = height_mid, height_half
        codecs = [client.registers[name].codec for name in SETPOINT_REGISTERS]
        self.neutral = np.array([c.neutral for c in codecs])
        self.step = np.array([c.step for c in codecs])
        caps = np.array([client.limits.get(name, math.inf) for name in SETPOINT_REGISTERS])
        self.low = np.maximum([c.minimum - c._tolerance for c in codecs], -caps)
        self.high = np.minimum([c.maximum + c._tolerance for c in codecs], caps)
        addresses = [BY_NAME[name].address for name in SETPOINT_REGISTERS]
        every_byte = np.arange(256, dtype=np.uint8)[:, None]
        # Every frame a write can be, by TYPE, register and byte (as Rider.use_write_type builds them).
        self.types = sorted(WRITE_TYPES)
        self.table = np.stack(
            [np.stack([encode_frames(t, address, every_byte) for address in addresses]) for t in self.types]
        )

    def frames(
        self, actions: np.ndarray, previous: np.ndarray, rows: np.ndarray, action, write_types: list[int]
    ):
        """The applied actions ``(n, 3)`` of the ``rows`` (``RiderEnv._applied_action``'s: the others
        keep their ``previous`` ones), their set-points (``RiderEnv._send_action``'s, with the
        task's ``action`` table) and their ``(n, 3, 9)`` write frames; a set-point the client would
        refuse is a :class:`ProtocolError`."""
        n = len(actions)
        applied, setpoints = np.empty((n, 3)), np.zeros((n, 3))
        frames = np.zeros((n, 3, 9), dtype=np.uint8)
        type_index = np.array([self.types.index(t) for t in write_types])
        bad = setpoint_frames(
            actions, previous, action.max_change, rows, action.deadzone, action.max_speed,
            action.max_yaw_rate, self.height_mid, self.height_half, self.neutral, self.step, self.low,
            self.high, self.table, type_index, applied, setpoints, frames,
        )  # fmt: skip
        if bad >= 0:
            raise ProtocolError(f"set-points {setpoints[bad].tolist()} of env {bad} cannot all be sent")
        return applied, setpoints, frames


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
        self.rider_envs: list[RiderEnv] = [env.unwrapped for env in self.envs]
        self.batch: BoardBatch | None = None
        self._in_batch = np.zeros(len(self.envs), dtype=bool)
        self._vectorized_task = self.refusal is None and type(self.rider_envs[0]) is RiderEnv

    # ------------------------------------------------------------------ EnvGroup's interface

    def reset(self, seeds, options, local=None):
        indices = range(len(self.envs)) if local is None else local
        for i in indices:
            self._to_scalar(i)
        observations, infos = super().reset(seeds, options, local)
        if self.refusal is None:
            if self.batch is None and all(rider_env.rider is not None for rider_env in self.rider_envs):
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
        self._to_scalar(i)
        observation, info = self.envs[i].reset()
        self._to_batch(i)
        return observation, info

    def call(self, local, function):
        for i in local:
            self._to_scalar(i)
        answers = super().call(local, function)
        for i in local:
            self._to_batch(i)
        return answers

    def close(self) -> None:
        for i in range(len(self.envs)):
            self._to_scalar(i)
        super().close()

    # ------------------------------------------------------------------ the batch's state

    def _build_batch(self) -> None:
        first = self.rider_envs[0]
        self.batch = BoardBatch([rider_env.backend.board for rider_env in self.rider_envs], self.threads)
        n = len(self.rider_envs)
        spec = first.task.action
        self._action = spec
        self._setpoint_frames = _SetpointFrames(first.rider, first.height_mid, first.height_half)
        layout = first.robot_profile.stream
        streamed = first.robot_profile.streamed_fields
        ranged = [f for f in FEEDBACK_FIELDS if f in streamed]
        self._range_columns = np.array([_FIELD[f] for f in ranged], dtype=np.int64)
        self._range_low = np.array([PLAUSIBLE_RANGES[f][0] for f in ranged])
        self._range_high = np.array([PLAUSIBLE_RANGES[f][1] for f in ranged])
        rated = [f for f in PLAUSIBLE_RATES if f in streamed]
        self._rate_columns = np.array([_FIELD[f] for f in rated], dtype=np.int64)
        self._rates = np.array([PLAUSIBLE_RATES[f] for f in rated])
        self._circular = np.array([f in CIRCULAR_FIELDS for f in rated])
        stepped = [f for f in PLAUSIBLE_STEPS if f in streamed]
        self._step_columns = np.array([_FIELD[f] for f in stepped], dtype=np.int64)
        self._steps = np.array([PLAUSIBLE_STEPS[f] for f in stepped])
        self._frame_type, self._addr, self._frame_size = layout.frame_type, layout.addr, layout.frame_size
        self._frame_margins = (layout.framing.head_bytes, layout.framing.tail_bytes)
        self._decoded = np.zeros((n, len(FEEDBACK_FIELDS)))
        self._scratch = np.zeros(1, dtype=np.uint32)
        zeros = lambda *shape: np.zeros((n, *shape))  # noqa: E731 - local shorthand
        self.previous_action, self.command = zeros(3), zeros(2)
        self.command_steps_left = np.zeros(n, dtype=np.int64)
        self.elapsed_steps = np.zeros(n, dtype=np.int64)
        self.odometer_origin = zeros()
        self.feedback = zeros(len(FEEDBACK_FIELDS))
        """Each env's current packet (the last plausible one), in ``FEEDBACK_FIELDS`` order."""
        self.accepted_time, self.accepted = zeros(), zeros(len(FEEDBACK_FIELDS))
        self.has_accepted = np.zeros(n, dtype=bool)
        self.before_time, self.before = zeros(), zeros(len(FEEDBACK_FIELDS))
        self.has_before = np.zeros(n, dtype=bool)
        self.gap = np.zeros(n, dtype=bool)
        self.rejected_time, self.rejected = zeros(), zeros(len(FEEDBACK_FIELDS))
        self.has_rejected = np.zeros(n, dtype=bool)
        self.last_frames = np.zeros((n, self._frame_size), dtype=np.uint8)
        self.missing = np.zeros(n, dtype=np.int64)
        self.step_due = zeros()
        """When each env's client expects its next packet (``Rider._step_due``: the 20 ms grid)."""
        self.has_step_due = np.zeros(n, dtype=bool)
        self.start = zeros(3)
        """Each env's starting pose (x, y, heading), for the displacement its info reports."""
        self._writes = np.zeros(n, dtype=np.int64)
        self._frames = np.zeros(n, dtype=np.int64)
        terms = first._reward_terms
        self._term_codes = np.array([TERM_CODES[name] for name, *_ in terms], dtype=np.int64)
        self._term_weights = np.array([weight for _, weight, *_ in terms], dtype=np.float64)
        self._term_sigmas = np.array(
            [params.get("sigma", math.nan) for *_, params in terms], dtype=np.float64
        )
        self._upright_gate = functools.partial(upright_gate, sigma=first.task.upright_gate_sigma)
        self._info_keys = (
            (*("reward_" + name for name, *_ in terms), *_TRUTH_KEYS),
            ("speed", "odometer", "pitch", "roll", "yaw_rate"),
        )
        self._build_observation(first)
        self._in_batch[:] = True
        for i in range(n):
            self._load_env(i)
        for i in range(n):
            try:
                self.batch.load(i)
            except BatchStateError:
                self._in_batch[i] = False

    def _build_observation(self, rider_env: RiderEnv) -> None:
        from xgo_gym.envs.observations import observed_fields

        fields = observed_fields(rider_env.observation_set)
        self._observed = np.array([_FIELD[f] for f in fields], dtype=np.int64)
        self._task_columns = (
            _FIELD["status"], _FIELD["pitch"], _FIELD["roll"], _FIELD["odometer"],
            np.array([_FIELD["left_wheel_speed"], _FIELD["right_wheel_speed"]]), _FIELD["gyro_y"], _FIELD["gyro_z"],
        )  # fmt: skip
        self._odometer_column = fields.index("odometer") if "odometer" in fields else None
        self._observes_goal = rider_env._observes_goal
        self._observes_previous_action = rider_env._observes_previous_action
        self._obs_low, self._obs_high = rider_env._obs_low, rider_env._obs_high

    def _load_env(self, i: int) -> None:
        """Take env ``i``'s client state (and, for a vectorized task, its task state) into the arrays."""
        rider_env = self.rider_envs[i]
        check = rider_env.rider.plausibility
        self.previous_action[i] = rider_env._previous_action
        self.feedback[i] = astuple(rider_env._feedback)
        self.missing[i] = rider_env._missing
        self.has_accepted[i] = check._accepted is not None
        if check._accepted is not None:
            self.accepted_time[i], accepted = check._accepted
            self.accepted[i] = astuple(accepted)
        self.has_rejected[i] = check._rejected is not None
        if check._rejected is not None:
            self.rejected_time[i], rejected = check._rejected
            self.rejected[i] = astuple(rejected)
        self.has_before[i] = check._before is not None
        if check._before is not None:
            self.before_time[i], before = check._before
            self.before[i] = astuple(before)
        self.gap[i] = check._gap
        self._writes[i] = self._frames[i] = 0
        client = rider_env.rider
        self.has_step_due[i] = client._step_due is not None
        self.step_due[i] = client._step_due or 0.0
        if client.latest_feedback_frame is not None:
            self.last_frames[i] = np.frombuffer(client.latest_feedback_frame.encode(), dtype=np.uint8)
        if self._vectorized_task:
            self.command[i] = rider_env._command
            self.command_steps_left[i] = rider_env._command_steps_left
            self.elapsed_steps[i] = rider_env._elapsed_steps
            self.odometer_origin[i] = rider_env._odometer_origin
            self.start[i] = rider_env.backend._start

    def _store_env(self, i: int) -> None:
        """Give env ``i`` the state the arrays hold of it."""
        rider_env = self.rider_envs[i]
        client = rider_env.rider
        rider_env._previous_action = tuple(self.previous_action[i].tolist())
        rider_env._feedback = Feedback(*self.feedback[i].tolist())
        rider_env._missing = int(self.missing[i])
        check = client.plausibility
        check._accepted = (
            (float(self.accepted_time[i]), Feedback(*self.accepted[i].tolist()))
            if self.has_accepted[i]
            else None
        )
        check._rejected = (
            (float(self.rejected_time[i]), Feedback(*self.rejected[i].tolist()))
            if self.has_rejected[i]
            else None
        )
        check._before = (
            (float(self.before_time[i]), Feedback(*self.before[i].tolist())) if self.has_before[i] else None
        )
        check._gap = bool(self.gap[i])
        if self.has_accepted[i]:
            # The client's view of the last packet: when it came, its frame, the 20 ms grid.
            client.latest_feedback = Feedback(*self.accepted[i].tolist())
            client.latest_feedback_time = float(self.accepted_time[i])
            header, tail = self._frame_margins
            payload = self.last_frames[i].tobytes()[header:-tail]
            client.latest_feedback_frame = Frame(self._frame_type, self._addr, payload)
        client._step_due = float(self.step_due[i]) if self.has_step_due[i] else None
        self._flush_counters(i)
        if self._vectorized_task:
            rider_env._command = tuple(self.command[i].tolist())
            rider_env._command_steps_left = int(self.command_steps_left[i])
            rider_env._elapsed_steps = int(self.elapsed_steps[i])

    def _flush_counters(self, i: int) -> None:
        client = self.rider_envs[i].rider
        frames = int(self._frames[i])
        client.counters.writes += int(self._writes[i])
        client.counters.feedback_frames += frames
        client.parser.counters.frames_ok += frames
        client.parser.counters.bytes_fed += frames * self._frame_size
        self._writes[i] = self._frames[i] = 0

    def _to_scalar(self, i: int) -> None:
        """Env ``i``'s own objects take over its state from the batch."""
        if self.batch is None or not self._in_batch[i]:
            return
        self.batch.store(i)
        self._store_env(i)
        self._in_batch[i] = False

    def _to_batch(self, i: int) -> None:
        """The batch takes env ``i``'s state over (it stays with the env if the batch cannot step it)."""
        if self.batch is None or self._in_batch[i]:
            return
        if batch_refusal([self.envs[i]]) is not None:  # a set_attr, say, made it one to step alone
            return
        try:
            self.batch.load(i)
        except BatchStateError:
            return
        self._load_env(i)
        self._in_batch[i] = True

    # ------------------------------------------------------------------ a batched step

    def _step(self, actions: np.ndarray, stepping: np.ndarray) -> list:
        """The step results (observation, reward, terminated, truncated, info) of the ``stepping``
        envs, as their wrapper chains return them (``None`` for the others)."""
        n = len(self.envs)
        results: list = [None] * n
        try:
            values = np.asarray(actions, dtype=np.float64)
            valid = values.shape == (n, 3) and bool(np.isfinite(values).all())
        except (TypeError, ValueError):
            valid = False
        batched = stepping & self._in_batch
        for i, rider_env in enumerate(
            self.rider_envs
        ):  # a listener on a client hears its own bytes: by itself
            if rider_env.rider.frame_listener is not None or rider_env.rider.byte_listener is not None:
                batched[i] = False
        if not valid:
            batched[:] = False  # each env raises its own ActionError, with neutral sent
        by_themselves = [] if batched.all() else np.flatnonzero(stepping & ~batched).tolist()
        for i in by_themselves:
            self._to_scalar(i)
            results[i] = self.envs[i].step(actions[i])
        if batched.any():
            self._batched_step(actions, values, batched, results)
        for i in by_themselves:  # after the batch's period: their own step has been taken
            self._to_batch(i)
        return results

    def _batched_step(self, actions, values: np.ndarray, batched: np.ndarray, results: list) -> None:
        """The step of the ``batched`` envs, into ``results``."""
        batch = self.batch
        previous = self.previous_action.copy()
        try:
            applied, setpoints, frames = self._setpoint_frames.frames(
                values,
                previous,
                batched,
                self._action,
                [rider_env.rider.write_type for rider_env in self.rider_envs],
            )
        except ProtocolError:
            # A set-point the client refuses: each env raises its own error, as itself.
            for i in np.flatnonzero(batched).tolist():
                self._to_scalar(i)
                results[i] = self.envs[i].step(actions[i])
                self._to_batch(i)
            return
        start = batch.time.copy()
        batch.receive_setpoints(frames)
        self._writes += 3 * batched
        pushed = self._push(batched)
        out, sent = batch.run_feedback_period()
        arrival = batch.time
        received = self._receive(out, sent & batched, arrival)  # the envs' new packets, taken
        if self._vectorized_task:
            step_results = self._complete_steps(received, applied, previous, setpoints, pushed, arrival)
        else:
            step_results = self._scalar_tasks(received, applied, previous, setpoints, pushed)
        for i, result in step_results:
            self.rider_envs[i]._batched_result = result
            results[i] = self.envs[i].step(actions[i])
        escaped = batched & ~received
        if escaped.any():
            for i in np.flatnonzero(escaped).tolist():
                results[i] = self._finish_by_itself(
                    i, actions[i], applied[i], previous[i], setpoints[i], out[i], sent[i], pushed[i], start[i]
                )

    def _push(self, batched: np.ndarray) -> np.ndarray:
        """Each env's push of this step (``SimBackend.disturb``, drawn from the env's generator)."""
        pushed = np.zeros(len(self.envs))
        for i in np.flatnonzero(batched).tolist():
            rider_env = self.rider_envs[i]
            backend = rider_env.backend
            if backend.pushes:
                push = backend.draw_push(rider_env.np_random)
                if push is not None:
                    pushed[i] = push[0]
                    self.batch.push(i, push[1], push[2])
        return pushed

    def _receive(self, frames: np.ndarray, expected: np.ndarray, arrival: np.ndarray) -> np.ndarray:
        """The client's parsing and plausibility check of each robot's frame: which envs have a new
        packet, now their ``feedback`` (the others leave the common path). Decoded values are in
        ``self._decoded``."""
        wire = self.batch.layout  # the stream layout's descriptors, as the board encodes with them
        return receive_packets(
            frames, expected, wire.framed, wire.frame_type, wire.addr, wire.offsets, wire.codes,
            wire.big_endian, wire.scales, wire.columns, self._decoded, self._range_columns,
            self._range_low, self._range_high, self._rate_columns, self._rates, self._circular,
            self._step_columns, self._steps, arrival, FEEDBACK_PERIOD, PACING_TOLERANCE,
            self.accepted_time, self.accepted, self.has_accepted, self.before_time, self.before,
            self.has_before, self.gap, self.rejected_time, self.rejected, self.has_rejected,
            self.step_due, self.has_step_due,
            self.last_frames, self._frames, self.feedback, self.missing, self._scratch,
        )  # fmt: skip

    def _finish_by_itself(
        self, i: int, action, applied, previous, setpoints, frame, sent, pushed, start
    ) -> tuple:
        """Env ``i``'s step, from the batch's feedback period on, by its own objects: its client waits
        on for a packet (the frame was implausible, or none came) as it would have."""
        self._to_scalar(i)
        rider_env = self.rider_envs[i]
        rider_env._setpoints = tuple(setpoints.tolist())
        board = rider_env.backend.board
        if sent:
            board.wire.output += frame.tobytes()  # what the client reads next, as it would have
        try:
            feedback = rider_env.rider.next_feedback(start + rider_env.feedback_timeout - board.time)
        except LinkError as exc:
            rider_env._stop()
            raise LinkDisconnectedError(
                f"the link to the robot failed mid-episode ({exc}); neutral set-points were attempted"
            ) from exc
        exchanged = rider_env._received(feedback, float(pushed))
        rider_env._batched_result = rider_env._complete_step(
            tuple(applied.tolist()), tuple(previous.tolist()), *exchanged
        )
        result = self.envs[i].step(action)
        self._to_batch(i)
        return result

    def _scalar_tasks(self, rows, applied, previous, setpoints, pushed) -> list:
        """Each env's own ``_complete_step`` (a task whose goal the batch does not vectorize)."""
        results = []
        for i in np.flatnonzero(rows).tolist():
            rider_env = self.rider_envs[i]
            self.batch.store_chassis(i)  # the env's info reports the simulator's truth
            self._flush_counters(i)
            rider_env._setpoints = tuple(setpoints[i].tolist())
            feedback = Feedback(*self.feedback[i].tolist())
            exchanged = rider_env._received(feedback, float(pushed[i]))
            result = rider_env._complete_step(
                tuple(applied[i].tolist()), tuple(previous[i].tolist()), *exchanged
            )
            self.previous_action[i] = rider_env._previous_action
            results.append((i, result))
        return results

    def _complete_steps(self, rows, applied, previous, setpoints, pushed, arrival) -> list:
        """``RiderEnv._complete_step`` over arrays: each env's (observation, reward, terminated,
        truncated, info), for the ``rows``."""
        first = self.rider_envs[0]
        task = first.task
        fb = self.feedback
        steps_left = self.command_steps_left
        steps_left -= rows
        due = rows & (steps_left <= 0)  # a new command (RiderEnv._advance_goal)
        if due.any():
            for i in np.flatnonzero(due).tolist():
                rider_env = self.rider_envs[i]
                rider_env._sample_command()
                self.command[i], steps_left[i] = rider_env._command, rider_env._command_steps_left
        n = len(fb)
        observation = np.empty((n, len(self._obs_low)), dtype=np.float32)
        # zeros: the gate below is taken of every row's tilt (an uninitialized one could overflow it)
        reward_inputs, truth, ends = np.zeros((n, 3)), np.zeros((n, 13)), np.zeros((n, 3), dtype=np.bool_)
        qpos, qvel = self.batch.chassis_positions()
        task_arrays(
            rows, fb, self.command, applied, self.previous_action, self.elapsed_steps,
            task.max_episode_steps, self.odometer_origin, self.start, qpos, qvel, arrival,
            self._observed, -1 if self._odometer_column is None else self._odometer_column,
            self._observes_goal, self._observes_previous_action, self._obs_low, self._obs_high,
            task.max_tilt, *self._task_columns, WHEEL_RADIUS, observation, reward_inputs, truth, ends,
        )  # fmt: skip
        tilt, speed, odometer = reward_inputs.T
        terms = len(self._term_codes)
        numbers = np.empty((n, terms + 8))  # the info's reward terms and truth, in key order
        reward = np.zeros(n)
        reward_terms(
            rows, self._term_codes, self._term_weights, self._term_sigmas, fb[:, _FIELD["pitch"]],
            fb[:, _FIELD["roll"]], speed, fb[:, _FIELD["gyro_z"]], odometer, self.command, applied, previous,
            exact(self._upright_gate, tilt), numbers, reward,
        )  # fmt: skip
        numbers[:, terms:] = truth[:, :8]
        fallen, terminated, truncated = ends.T
        self._writes += 2 * terminated  # the client's neutral set-points (RiderEnv._stop)
        head = numbers.tolist()
        tail = truth[:, 8:].tolist()
        commands, applied_list, setpoint_list = self.command.tolist(), applied.tolist(), setpoints.tolist()
        rewards, pushes = reward.tolist(), pushed.tolist()
        ended = (terminated | truncated).tolist()
        head_keys, tail_keys = self._info_keys
        results = []
        for i in np.flatnonzero(rows).tolist():
            info = dict(zip(head_keys, head[i]))
            info["stale"] = False
            info["command"] = tuple(commands[i])
            info["applied_action"] = tuple(applied_list[i])
            info["setpoints"] = tuple(setpoint_list[i])
            info.update(zip(tail_keys, tail[i]))
            if pushes[i]:
                info["push_impulse"] = pushes[i]
            if ended[i]:
                info["end_reason"] = (
                    (END_FALLEN if fallen[i] else END_TILT) if terminated[i] else END_TIME_LIMIT
                )
                if truncated[i]:
                    self._flush_counters(i)
                    info["link"] = self.rider_envs[i].rider.link_counters()
            results.append((i, (observation[i], rewards[i], bool(terminated[i]), bool(truncated[i]), info)))
        return results


def exact(function, *arrays: np.ndarray) -> np.ndarray:
    """``function`` (a ``math`` one) applied element by element: the very floats an env alone
    computes, where numpy's vectorized kernel may differ in the last bit."""
    return np.fromiter(map(function, *(a.tolist() for a in arrays)), dtype=np.float64, count=len(arrays[0]))
