"""N virtual Riders stepped together: the emulated firmware compiled over arrays of N boards, the
physics in one ``mujoco.batch`` call per tick.

:class:`BoardBatch` runs what :meth:`VirtualRider.tick <xgo_gym.sim.virtual_rider.VirtualRider.tick>`
runs -- due writes, the 50 Hz slow loop, the 250 Hz balance loop, the physics, the feedback frame --
for N boards at once, with no Python per robot in the tick: each quantity of the firmware is an
array over the robots (:data:`~xgo_gym.sim.firmware_kernel.COLUMNS`), and one compiled call per
tick (:func:`~xgo_gym.sim.firmware_kernel.firmware_tick`) runs every board's firmware. It takes
bytes and gives bytes, as one board does: the host's set-point writes arrive as frames, are checked
as the board's parser checks them and applied through the board's own set-point tables
(:meth:`VirtualRider.setpoint_tables`), with its latency; feedback leaves as frames of the
profile's layout (:class:`~xgo_gym.protocol.frame_arrays.LayoutArrays`).

The :class:`VirtualRider` objects stay what every other piece of code talks to. A board is reset,
randomized, probed and read as before; :meth:`BoardBatch.load` then takes its whole state into
the arrays, and :meth:`BoardBatch.store` gives it back, so that the board can be read or ticked by
itself again (a renderer, a tool reading its registers, a step that leaves the batch's common
path). The batch covers what an environment's episode does with a board: set-points of speed, yaw
rate and height, balancing or fallen. A board in any other state (standing up, a motion sequence,
periodic posture, a stream rate other than one frame per five ticks) is refused at ``load`` with a
:class:`BatchStateError`, for the caller to tick that board by itself.

The arithmetic is the board's, operation for operation, and the transcendental functions are the
C library's, as Python's ``math`` calls them: numpy's own ``arcsin``, ``arctan2`` and ``tan`` differ
from them in the last bit on this project's machines (SIMD kernels), and a batch that is bitwise
the scalar board can be tested as such. The physics is ``mujoco.batch``'s, bit-identical to
``mj_step`` on one ``MjData`` at any thread count.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco import batch as mujoco_batch

from xgo_gym.errors import XgoError
from xgo_gym.geometry import WHEEL_RADIUS
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, ODOMETRY_FIELDS
from xgo_gym.protocol.frame_arrays import LayoutArrays
from xgo_gym.protocol.registers import BY_NAME
from xgo_gym.sim.actuators import (
    MOTOR_NO_LOAD_SPEED,
)
from xgo_gym.sim.firmware_kernel import COLUMNS, firmware_tick, receive_setpoints
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.sim.sensors import _BLOCK as NOISE_BLOCK
from xgo_gym.sim.virtual_rider import TICKS_PER_FEEDBACK, Mode, VirtualRider, divergence

__all__ = ["SETPOINT_REGISTERS", "BatchStateError", "BoardBatch"]

#: The registers a batch takes writes of, in the order the host sends them each step.
SETPOINT_REGISTERS = ("speed", "yaw_rate", "height")
_SETPOINT_ADDRESSES = tuple(BY_NAME[name].address for name in SETPOINT_REGISTERS)
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


class BatchStateError(XgoError):
    """A board is in a state the batch does not step (it is stepped by itself instead)."""


class BoardBatch:
    """The firmware loops and physics of N virtual boards, stepped together.

    Args:
        boards: the boards, each reset (any scene, randomization and profile the batch can step:
            one frame per :data:`~xgo_gym.sim.virtual_rider.TICKS_PER_FEEDBACK` ticks, the same
            stream layout and model structure for all).
        threads: threads of the physics (``mujoco.batch``): 1 where other processes share the cores.

    The batch does not keep the stock odometry (0x0B): a board it stepped answers a read of it
    with the values it had when the batch took it, and a stream that carries it is refused.
    """

    def __init__(self, boards: Sequence[VirtualRider], threads: int = 1) -> None:
        self.boards = list(boards)
        if not self.boards:
            raise XgoError("a batch needs at least one board")
        first = self.boards[0]
        for board in self.boards:
            if board.layout is None or board._ticks_per_frame != TICKS_PER_FEEDBACK:
                raise BatchStateError(
                    "a batch steps boards that stream one frame per feedback period (50 Hz); "
                    f"this board's profile streams {'nothing' if board.layout is None else board.layout.rate_hz}"
                )
            if board.layout != first.layout or board.tick_time != first.tick_time:
                raise BatchStateError("the boards of a batch share one stream layout and tick")
            odometry = set(ODOMETRY_FIELDS) & {f.name for f in board.layout.fields}
            if odometry:
                raise BatchStateError(
                    f"a batch does not compute the stock odometry, and this board's stream carries {sorted(odometry)}"
                )
        n = self.n = len(self.boards)
        self.layout = LayoutArrays(first.layout)
        self.tick_time = first.tick_time
        self._period = first.tick_time * TICKS_PER_FEEDBACK
        self._write_types = np.array(sorted(first.wire.write_types))
        self._setpoint_addresses = np.array(_SETPOINT_ADDRESSES)
        tables = first.setpoint_tables()
        self._tables = np.array([tables[name] for name in SETPOINT_REGISTERS])
        physics = first.physics
        self._physics = mujoco_batch.Batch(physics.model, nsim=n, nthread=threads)
        self._models = [board.physics.model for board in self.boards]
        self._state = self._physics.state
        self._qpos = self._physics.bind("qpos")
        self._qvel = self._physics.bind("qvel")
        self._ctrl = self._physics.bind("ctrl")
        self._time = self._physics.bind("time")
        self._sensordata = self._physics.bind("sensordata")
        self._actuators = np.array([*physics.wheel_actuators, *physics.leg_actuators], dtype=np.int64)
        zeros = lambda *shape: np.zeros((n, *shape))  # noqa: E731 - local shorthand
        self.sensors = zeros(physics.model.nsensordata)
        """The next tick's sensor sample per board (one substep behind the state, as ``mj_step``'s)."""
        self.sample = zeros(physics.model.nsensordata)
        """The last tick's sample (``VirtualRider._sensors``: what reads and set-origin use)."""
        self.noise = zeros(7)
        """This tick's IMU noise per board."""
        self.values = zeros(len(FEEDBACK_FIELDS))
        """The feedback values of the last feedback period's end, a row per board."""
        self.time = zeros()
        self.ticks = np.zeros(n, dtype=np.int64)
        self.balancing = np.ones(n, dtype=bool)
        """Mode per board: balancing, else fallen (motors off)."""
        self.feedback_enabled = np.zeros(n, dtype=bool)
        self.heading_hold = np.zeros(n, dtype=bool)
        self.roll_balance = np.zeros(n, dtype=bool)
        self.firmware = zeros(len(COLUMNS))
        """The firmware's float state, a row per board and a column per quantity (:data:`COLUMNS`);
        each column is also an attribute (``batch.charge``, ``batch.speed_setpoint``, ...)."""
        for column, name in enumerate(COLUMNS):
            setattr(self, name, self.firmware[:, column])
        self.gains = zeros(4)
        self.gains_low = zeros(4)
        self.gains_slope = zeros(4)
        self.setpoint_bytes = np.zeros((n, 3), dtype=np.uint8)
        """The last applied byte of each set-point register (the board's register memory)."""
        # The leg servo bus: a ring of commands per board (its length is the board's delay + 2).
        self.leg_queue = zeros(2, 2)
        self.leg_queue_size = np.ones(n, dtype=np.int64)
        self.leg_queue_index = np.zeros(n, dtype=np.int64)
        self.leg_early, self.leg_late, self.leg_position = zeros(2), zeros(2), zeros(2)
        # IMU noise, drawn in blocks by each board's own generator as its NoiseStream does.
        self.noise_blocks = zeros(2 * NOISE_BLOCK, 7)
        """Each board's noise rows still to come: ``noise_blocks[i, noise_index[i]:noise_end[i]]``."""
        self.noise_index = np.zeros(n, dtype=np.int64)
        self.noise_end = np.zeros(n, dtype=np.int64)
        self.noisy = np.zeros(n, dtype=bool)
        # Writes waiting out the latency: a ring of (due time, three set-point bytes) per board.
        self.pending_due = zeros(1)
        self.pending_bytes = np.zeros((n, 1, 3), dtype=np.uint8)
        self.pending_valid = np.zeros((n, 1, 3), dtype=bool)
        self.pending_head = np.zeros(n, dtype=np.int64)
        self.pending_count = np.zeros(n, dtype=np.int64)
        # What each board's counters gain at the next store.
        self._frames_received = np.zeros(n, dtype=np.int64)
        self._writes_applied = np.zeros(n, dtype=np.int64)
        self._feedback_sent = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)
        self._diverged = np.full(1, -1, dtype=np.int64)
        self._tick_start = np.zeros_like(self._state)
        self._stepped = np.zeros(n, dtype=bool)
        """Which boards the batch has ticked since their load (their MjData is then behind)."""
        self._state_arrays: tuple | None = None
        self._models_changed = True
        self._periods_of_noise = 0
        """Periods every noisy board has rows for, beyond the next one (no refill needed till then)."""
        for i in range(n):
            self.load(i)

    # ------------------------------------------------------------------ boards in and out

    def load(self, i: int) -> None:
        """Take board ``i``'s whole state (after its reset, or after it was stepped by itself)."""
        board = self.boards[i]
        if board.mode in (Mode.STANDING_UP, Mode.WAITING_UPRIGHT) or board.motion is not None:
            raise BatchStateError(
                f"board {i} is {board.mode.value if board.motion is None else 'in a motion'}"
            )
        if board.periodic_roll_level or board.periodic_height_level:
            raise BatchStateError(f"board {i} runs a periodic posture")
        if board.excitation:
            raise BatchStateError(f"board {i} is being probed")
        if board._ticks % TICKS_PER_FEEDBACK or board._next_frame_tick != board._ticks + TICKS_PER_FEEDBACK:
            raise BatchStateError(f"board {i} is between two feedback frames")
        physics = board.physics
        mujoco.mj_getState(physics.model, physics.data, self._state[i], _INTEGRATION)
        self._stepped[i] = False
        self._models[i] = physics.model
        self._models_changed = True  # mujoco.batch reads a model's edits only when it is set again
        self.sensors[i] = physics.data.sensordata
        self.sample[i] = board._sensors
        self.time[i] = board.time
        self.ticks[i] = board._ticks
        self.balancing[i] = board.mode is Mode.BALANCING
        self.feedback_enabled[i] = board.feedback_enabled
        self.heading_hold[i] = board.heading_hold
        self.roll_balance[i] = board.roll_balance
        self.speed_setpoint[i] = board.speed_setpoint
        self.yaw_rate_setpoint[i] = board.yaw_rate_setpoint
        self.height_setpoint[i] = board.height_setpoint
        self.roll_setpoint[i] = board.roll_setpoint
        self.speed_command[i] = board._speed_command
        self.yaw_rate_command[i] = board._yaw_rate_command
        self.torque[i] = board._torque
        controller, gains = board.controller, board.gains
        if controller.dt != self.tick_time:
            raise BatchStateError(f"board {i}'s controller runs at another period")
        self.position_ref[i] = controller.position_ref
        self.speed_ref[i] = controller.speed_ref
        self.heading_ref[i] = controller.heading_ref
        self.yaw_rate_ref[i] = controller.yaw_rate_ref
        self.yaw_integral[i] = controller.yaw_integral
        self.gains[i] = controller.k
        self.gains_low[i] = board._k_low
        self.gains_slope[i] = board._k_slope
        self.gain_scale[i] = board.gain_scale
        for name in (
            "max_acceleration max_yaw_acceleration max_position_error heading_kp heading_kd yaw_rate_ki roll_kp"
        ).split():
            getattr(self, name)[i] = getattr(controller.gains, name)
        self.max_rim_speed[i] = gains.max_wheel_speed_fraction * MOTOR_NO_LOAD_SPEED * WHEEL_RADIUS
        self.dead_zone[i] = board.dead_zone
        self.pitch_trim[i] = controller.pitch_trim
        self.drag_feedforward[i] = controller.drag_feedforward
        self.turn_feedforward[i] = controller.turn_feedforward
        self.leg_difference[i] = board.leg_difference
        self.charge[i] = board.battery.charge
        self.yaw_offset[i] = board._yaw_offset
        self.odometer_offset[i] = board._odometer_offset
        self.latency[i] = board.wire.latency
        memory = board.wire.memory
        self.setpoint_bytes[i] = [memory[address][0] for address in _SETPOINT_ADDRESSES]
        self._load_legs(i, board)
        self._load_noise(i, board)
        self._load_pending(i, board)

    def _load_legs(self, i: int, board: VirtualRider) -> None:
        legs = board.legs
        size = len(legs._queue)
        if size > self.leg_queue.shape[1]:
            grown = np.zeros((self.n, size, 2))
            grown[:, : self.leg_queue.shape[1]] = self.leg_queue
            self.leg_queue = grown
            self._state_arrays = None
        self.leg_queue[i, :size] = legs._queue
        self.leg_queue_size[i] = size
        self.leg_queue_index[i] = legs._index
        self.leg_fraction[i] = legs._fraction
        self.leg_early[i] = legs._early
        self.leg_late[i] = legs._late
        self.leg_position[i] = legs.position

    def _load_noise(self, i: int, board: VirtualRider) -> None:
        stream = board.noise
        level = stream.level
        self.noisy[i] = level is not None
        self._periods_of_noise = 0
        self.noise_index[i] = 0
        self.noise_end[i] = 0
        if level is None:
            return
        left = stream._block[stream._index :]
        if len(left) > self.noise_blocks.shape[1] - NOISE_BLOCK:
            raise BatchStateError(f"board {i}'s noise stream holds more rows than a batch keeps")
        if left:
            self.noise_blocks[i, : len(left)] = left
            self.noise_end[i] = len(left)

    def _load_pending(self, i: int, board: VirtualRider) -> None:
        entries = list(board.wire._delayed_writes)
        if len(entries) % 3:
            raise BatchStateError(f"board {i} has writes pending that are not whole set-point triples")
        triples = [entries[k : k + 3] for k in range(0, len(entries), 3)]
        for triple in triples:
            if (
                tuple(addr for _, addr, _ in triple) != _SETPOINT_ADDRESSES
                or len({t for t, _, _ in triple}) != 1
            ):
                raise BatchStateError(f"board {i} has writes pending other than set-point triples")
            if any(len(payload) != 1 for _, _, payload in triple):
                raise BatchStateError(f"board {i} has a pending write of more than one byte")
        self._reserve_pending(len(triples) + 1)
        self.pending_head[i] = 0
        self.pending_count[i] = len(triples)
        for k, triple in enumerate(triples):
            self.pending_due[i, k] = triple[0][0]
            self.pending_bytes[i, k] = [payload[0] for _, _, payload in triple]
            self.pending_valid[i, k] = True

    def _reserve_pending(self, slots: int) -> None:
        """Make the rings of pending writes hold at least ``slots`` triples (order kept)."""
        size = self.pending_due.shape[1]
        if slots <= size:
            return
        grown = max(slots, 2 * size)
        order = (self.pending_head[:, None] + np.arange(size)) % size
        rows = self._rows[:, None]
        due, data, valid = (
            np.zeros((self.n, grown)),
            np.zeros((self.n, grown, 3), np.uint8),
            np.zeros((self.n, grown, 3), bool),
        )
        due[:, :size] = self.pending_due[rows, order]
        data[:, :size] = self.pending_bytes[rows, order]
        valid[:, :size] = self.pending_valid[rows, order]
        self.pending_due, self.pending_bytes, self.pending_valid = due, data, valid
        self.pending_head[:] = 0
        self._state_arrays = None

    def store(self, i: int) -> None:
        """Give board ``i`` the batch's state of it: it can then be read, or ticked by itself."""
        board = self.boards[i]
        physics = board.physics
        model, data = physics.model, physics.data
        if self._stepped[i]:
            # The last tick again, from its start: the MjData then holds what mj_step leaves, derived
            # fields one substep behind (what a renderer draws) included, as the board's own would.
            mujoco.mj_setState(model, data, np.ascontiguousarray(self._tick_start[i]), _INTEGRATION)
            mujoco.mj_step(model, data, SUBSTEPS)
            self._stepped[i] = False
        board.time = float(self.time[i])
        board._ticks = int(self.ticks[i])
        board._next_frame_tick = float(board._ticks + TICKS_PER_FEEDBACK)
        board.mode = Mode.BALANCING if self.balancing[i] else Mode.FALLEN
        board.feedback_enabled = bool(self.feedback_enabled[i])
        board.speed_setpoint = float(self.speed_setpoint[i])
        board.yaw_rate_setpoint = float(self.yaw_rate_setpoint[i])
        board.height_setpoint = float(self.height_setpoint[i])
        board._speed_command = float(self.speed_command[i])
        board._yaw_rate_command = float(self.yaw_rate_command[i])
        board._torque = float(self.torque[i])
        controller = board.controller
        controller.position_ref = float(self.position_ref[i])
        controller.speed_ref = float(self.speed_ref[i])
        controller.heading_ref = float(self.heading_ref[i])
        controller.yaw_rate_ref = float(self.yaw_rate_ref[i])
        controller.yaw_integral = float(self.yaw_integral[i])
        controller.k = tuple(self.gains[i].tolist())
        board.leg_difference = float(self.leg_difference[i])
        board.battery.charge = float(self.charge[i])
        memory = board.wire.memory
        for address, byte in zip(_SETPOINT_ADDRESSES, self.setpoint_bytes[i].tolist()):
            memory[address] = bytes((byte,))
        legs = board.legs
        size = int(self.leg_queue_size[i])
        legs._queue = [tuple(pair) for pair in self.leg_queue[i, :size].tolist()]
        legs._index = int(self.leg_queue_index[i])
        legs._early = self.leg_early[i].tolist()
        legs._late = self.leg_late[i].tolist()
        legs.position = self.leg_position[i].tolist()
        physics.set_leg_targets(*legs.position)
        board._sensors = self.sample[i].tolist()
        if self.noisy[i]:
            board._noise = self.noise[i].tolist()
            board.noise._block = self.noise_blocks[i, self.noise_index[i] : self.noise_end[i]].tolist()
            board.noise._index = 0
        delayed = board.wire._delayed_writes
        delayed.clear()
        size = self.pending_due.shape[1]
        for k in range(int(self.pending_count[i])):
            slot = (int(self.pending_head[i]) + k) % size
            for address, byte, valid in zip(
                _SETPOINT_ADDRESSES,
                self.pending_bytes[i, slot].tolist(),
                self.pending_valid[i, slot].tolist(),
            ):
                if valid:
                    delayed.append((float(self.pending_due[i, slot]), address, bytes((byte,))))
        counters = board.counters
        counters.frames_received += int(self._frames_received[i])
        counters.writes_applied += int(self._writes_applied[i])
        counters.feedback_sent += int(self._feedback_sent[i])
        self._frames_received[i] = self._writes_applied[i] = self._feedback_sent[i] = 0

    def store_chassis(self, i: int) -> None:
        """Give board ``i``'s physics the batch's positions, velocities and time (what
        ``RiderPhysics.chassis_state`` and an env's truth read), and nothing else."""
        data = self.boards[i].physics.data
        data.qpos[:] = self._qpos[i]
        data.qvel[:] = self._qvel[i]
        data.time = self.time[i]

    # ------------------------------------------------------------------ bytes in

    def receive_setpoints(self, frames: np.ndarray) -> None:
        """Each board's three set-point write frames of this step, ``(n, 3, frame size)`` bytes
        (speed, yaw rate, height: :data:`SETPOINT_REGISTERS`), as they arrive now. Each is checked
        as the board's parser checks a frame (a write TYPE the board obeys, its register, the
        checksum); a valid one takes effect after the board's latency, an invalid one is ignored."""
        if (self.pending_count >= self.pending_due.shape[1]).any():
            self._reserve_pending(int(self.pending_count.max()) + 1)
        receive_setpoints(
            frames, self._write_types, self._setpoint_addresses, self.time, self.firmware, self.pending_due,
            self.pending_bytes, self.pending_valid, self.pending_head, self.pending_count, self._frames_received,
        )  # fmt: skip

    def push(self, i: int, impulse_x: float, impulse_y: float) -> None:
        """Push board ``i``'s chassis by a horizontal impulse (N s), as ``RiderPhysics.push``."""
        change_x, change_y = self.boards[i].physics.velocity_change(impulse_x, impulse_y)
        self._qvel[i, 0] += change_x
        self._qvel[i, 1] += change_y

    # ------------------------------------------------------------------ the firmware loop

    def run_feedback_period(self) -> tuple[np.ndarray, np.ndarray]:
        """Tick every board through one feedback period (5 ticks, 20 ms): the feedback frames
        ``(n, frame size)`` the boards sent at its end, and which boards sent one."""
        if self._models_changed:
            self._physics.set_models(self._models)
            self._models_changed = False
        self._refill_noise()
        for tick in range(TICKS_PER_FEEDBACK):
            last = tick == TICKS_PER_FEEDBACK - 1
            self._firmware(after_physics=tick > 0, firmware=True, slow=tick == 0, feedback=last)
            if last:
                np.copyto(self._tick_start, self._state)  # for store(): the last tick's starting state
            self._physics.step(nstep=SUBSTEPS)
        self._stepped[:] = True
        self._firmware(after_physics=True, firmware=False, slow=False, feedback=False)
        sent = self.feedback_enabled.copy()
        self._feedback_sent += sent
        return self.layout.frames(self.values), sent

    def _refill_noise(self) -> None:
        """Give every board whose noise runs out within this period its NoiseStream's next block,
        after the rows it has left (the rows come in the order the stream would give them)."""
        if self._periods_of_noise > 0:  # a period takes a row per tick at most
            self._periods_of_noise -= 1
            return
        running_out = self.noisy & (self.noise_end - self.noise_index < TICKS_PER_FEEDBACK)
        for i in np.flatnonzero(running_out).tolist():
            left = self.noise_blocks[i, self.noise_index[i] : self.noise_end[i]].copy()
            self.noise_blocks[i, : len(left)] = left
            self.noise_blocks[i, len(left) : len(left) + NOISE_BLOCK] = self.boards[i].noise.draw_block()
            self.noise_index[i] = 0
            self.noise_end[i] = len(left) + NOISE_BLOCK
        rows_left = (self.noise_end - self.noise_index)[self.noisy]
        self._periods_of_noise = int(rows_left.min()) // TICKS_PER_FEEDBACK - 1 if len(rows_left) else 0

    def _firmware(self, after_physics: bool, firmware: bool, slow: bool, feedback: bool) -> None:
        """:func:`firmware_tick` on every board: the end of the last tick (``after_physics``), then
        this tick's firmware up to the physics (``firmware``; ``slow``: the period's first tick, with
        the slow loop; ``feedback``: its last, whose feedback values land in ``self.values``)."""
        diverged = self._diverged
        if self._state_arrays is None:  # built once, again after a ring grows
            self._state_arrays = (
                self.tick_time, self._period, self.time, self.ticks, self._time, self._sensordata, self.sample,
                diverged, self.firmware, self.gains, self.gains_low, self.gains_slope, self.balancing,
                self.heading_hold, self.roll_balance, self.sensors, self.noise_blocks, self.noise_index,
                self.noisy, self.noise, self._ctrl, self._actuators, self.leg_queue, self.leg_queue_size,
                self.leg_queue_index, self.leg_early, self.leg_late, self.leg_position, self.pending_due,
                self.pending_bytes, self.pending_valid, self.pending_head, self.pending_count, self._tables,
                self.setpoint_bytes, self._writes_applied, self.values,
            )  # fmt: skip
        firmware_tick(after_physics, firmware, slow, feedback, *self._state_arrays)
        if diverged[0] >= 0:
            i = int(diverged[0])
            diverged[0] = -1
            raise divergence(f"of board {i}", float(self.time[i]))

    # ------------------------------------------------------------------ feedback and truth

    def chassis_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Every board's ``qpos`` and ``qvel`` (live views of the batch's state)."""
        return self._qpos, self._qvel
