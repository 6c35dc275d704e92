"""N virtual Riders stepped together: the emulated firmware over N boards' states, the physics in
one ``mujoco.batch`` call per tick.

:class:`BoardBatch` runs what :meth:`VirtualRider.tick <xgo_gym.sim.virtual_rider.VirtualRider.tick>`
runs -- due writes, the 50 Hz slow loop, the 250 Hz balance loop, the physics, the feedback frame --
for N boards at once, with no Python per robot in the tick: the boards' states are the rows of one
array of :data:`~xgo_gym.sim.firmware.BOARD_STATE`, and one compiled call per tick
(:func:`~xgo_gym.sim.firmware.firmware_tick`, the very function a single board ticks with) runs
every board's firmware. It takes bytes and gives bytes, as one board does: the host's set-point
writes arrive as frames, are checked as the board's parser checks them and applied through the
board's own set-point tables (:meth:`VirtualRider.setpoint_tables`), with its latency; feedback
leaves as frames of the profile's layout (:class:`~xgo_gym.protocol.frame_arrays.LayoutArrays`).

The :class:`VirtualRider` objects stay what every other piece of code talks to. A board is reset,
randomized, probed and read as before; :meth:`BoardBatch.load` then copies its state (its
:meth:`~VirtualRider.snapshot`) into the batch's row, and :meth:`BoardBatch.store` gives it back
(:meth:`~VirtualRider.restore`), so that the board can be read or ticked by itself again (a
renderer, a tool reading its registers, a step that leaves the batch's common path). The batch
covers what an environment's episode does with a board: set-points of speed, yaw rate and height,
balancing or fallen. A board in any other state (standing up, a motion sequence, periodic posture,
a stream rate other than one frame per five ticks) is refused at ``load`` with a
:class:`BatchStateError`, for the caller to tick that board by itself.

The physics is ``mujoco.batch``'s, bit-identical to ``mj_step`` on one ``MjData`` at any thread
count: a batch is bitwise the boards it stands for (``tests/test_batched.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco import batch as mujoco_batch

from xgo_gym.errors import XgoError
from xgo_gym.protocol.frame_arrays import LayoutArrays
from xgo_gym.protocol.registers import BY_NAME
from xgo_gym.sim.firmware import (
    MODES,
    PENDING_SLOTS,
    PERIOD_STEPS,
    TICKS_PER_FEEDBACK,
    Mode,
    firmware_step,
    firmware_tick,
    new_boards,
    receive_setpoints,
    refill_noise,
    refill_plans,
)
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.sim.virtual_rider import VirtualRider, divergence

__all__ = ["SETPOINT_REGISTERS", "BatchStateError", "BoardBatch"]

#: The registers a batch takes writes of, in the order the host sends them each step.
SETPOINT_REGISTERS = ("speed", "yaw_rate", "height")
_SETPOINT_ADDRESSES = tuple(BY_NAME[name].address for name in SETPOINT_REGISTERS)
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
_BALANCING = MODES.index(Mode.BALANCING)


class BatchStateError(XgoError):
    """A board is in a state the batch does not step (it is stepped by itself instead)."""


class BoardBatch:
    """The firmware loops and physics of N virtual boards, stepped together.

    Args:
        boards: the boards, each reset (any scene, randomization and profile the batch can step:
            one frame per :data:`~xgo_gym.sim.firmware.TICKS_PER_FEEDBACK` ticks, the same
            stream layout and model structure for all).
        threads: threads of the physics (``mujoco.batch``): 1 where other processes share the cores.
    """

    def __init__(self, boards: Sequence[VirtualRider], threads: int = 1) -> None:
        self.boards = list(boards)
        if not self.boards:
            raise XgoError("a batch needs at least one board")
        first = self.boards[0]
        for board in self.boards:
            if board.layout is None or board.ticks_per_frame != TICKS_PER_FEEDBACK:
                raise BatchStateError(
                    "a batch steps boards that stream one frame per feedback period (50 Hz); "
                    f"this board's profile streams {'nothing' if board.layout is None else board.layout.rate_hz}"
                )
            if board.layout != first.layout or board.tick_time != first.tick_time:
                raise BatchStateError("the boards of a batch share one stream layout and tick")
        n = self.n = len(self.boards)
        self.layout = LayoutArrays(first.layout)
        self.tick_time = first.tick_time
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
        self._sensors = np.zeros((n, physics.model.nsensordata))
        """Each board's sensor readings now: the next tick's sample. Not part of the physics state
        a batch takes in (``mjSTATE_INTEGRATION``), so kept here, from the board's own MjData at
        load and from the batch's after each step."""
        self.state = new_boards(n)
        """The boards' firmware states, a row each (:data:`~xgo_gym.sim.firmware.BOARD_STATE`)."""
        self._tick_start = np.zeros_like(self._state)
        self._stock = np.array([board.firmware_kind == "stock" for board in self.boards])
        """Which boards run the stock firmware (their ticks vary: the batch then steps one physics
        step at a time)."""
        self._starting_last = np.zeros(n, dtype=bool)
        self._stepped = np.zeros(n, dtype=bool)
        """Which boards the batch has ticked since their load (their MjData is then behind)."""
        self._models_changed = True
        for i in range(n):
            self.load(i)

    @property
    def time(self) -> np.ndarray:
        """Every board's simulated time, s."""
        return self.state["time"]

    @property
    def balancing(self) -> np.ndarray:
        """Which boards balance (the others have fallen: motors off)."""
        return self.state["mode"] == _BALANCING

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
        if not board.at_feedback_period_start():
            raise BatchStateError(f"board {i} is between two feedback frames")
        pending = self._pending_triples(i, board.wire.pending_writes())
        physics = board.physics
        mujoco.mj_getState(physics.model, physics.data, self._state[i], _INTEGRATION)
        self._sensors[i] = physics.data.sensordata
        self._stepped[i] = False
        self._models[i] = physics.model
        self._models_changed = True  # mujoco.batch reads a model's edits only when it is set again
        self.state[i] = board.snapshot()
        row = self.state[i]
        memory = board.wire.memory
        row["setpoint_bytes"] = [memory[address][0] for address in _SETPOINT_ADDRESSES]
        row["pending_head"] = 0
        row["pending_count"] = len(pending)
        for k, (due, payload) in enumerate(pending):
            row["pending_due"][k] = due
            row["pending_bytes"][k] = payload
            row["pending_valid"][k] = 1
        row["frames_received"] = row["writes_applied"] = row["feedback_sent"] = 0

    @staticmethod
    def _pending_triples(i: int, entries: list[tuple[float, int, bytes]]) -> list[tuple[float, list[int]]]:
        """A board's pending writes as the batch keeps them: set-point triples of one byte each."""
        if len(entries) % 3:
            raise BatchStateError(f"board {i} has writes pending that are not whole set-point triples")
        triples = [entries[k : k + 3] for k in range(0, len(entries), 3)]
        if len(triples) >= PENDING_SLOTS:
            raise BatchStateError(f"board {i} has more than {PENDING_SLOTS - 1} set-point writes pending")
        for triple in triples:
            if (
                tuple(addr for _, addr, _ in triple) != _SETPOINT_ADDRESSES
                or len({t for t, _, _ in triple}) != 1
            ):
                raise BatchStateError(f"board {i} has writes pending other than set-point triples")
            if any(len(payload) != 1 for _, _, payload in triple):
                raise BatchStateError(f"board {i} has a pending write of more than one byte")
        return [(triple[0][0], [payload[0] for _, _, payload in triple]) for triple in triples]

    def store(self, i: int) -> None:
        """Give board ``i`` the batch's state of it: it can then be read, or ticked by itself."""
        board = self.boards[i]
        physics = board.physics
        model, data = physics.model, physics.data
        if self._stepped[i]:
            # The last tick again, from its start: the MjData then holds what mj_step leaves, derived
            # fields one substep behind (what a renderer draws) included, as the board's own would.
            mujoco.mj_setState(model, data, np.ascontiguousarray(self._tick_start[i]), _INTEGRATION)
            mujoco.mj_step(model, data, int(self.state["tick_steps"][i]) if self._stock[i] else SUBSTEPS)
            self._stepped[i] = False
        row = self.state[i]
        memory = board.wire.memory
        for address, byte in zip(_SETPOINT_ADDRESSES, row["setpoint_bytes"].tolist()):
            memory[address] = bytes((byte,))
        pending = []
        for k in range(int(row["pending_count"])):
            slot = (int(row["pending_head"]) + k) % PENDING_SLOTS
            for address, byte, valid in zip(
                _SETPOINT_ADDRESSES, row["pending_bytes"][slot].tolist(), row["pending_valid"][slot].tolist()
            ):
                if valid:
                    pending.append((float(row["pending_due"][slot]), address, bytes((byte,))))
        board.wire.replace_pending_writes(pending)
        counters = board.counters
        counters.frames_received += int(row["frames_received"])
        counters.writes_applied += int(row["writes_applied"])
        counters.feedback_sent += int(row["feedback_sent"])
        row["frames_received"] = row["writes_applied"] = row["feedback_sent"] = 0
        row["pending_count"] = 0  # the board's register file holds them now
        board.restore(row)
        physics.set_leg_targets(*row["leg_position"].tolist())

    def store_chassis(self, i: int) -> None:
        """Give board ``i``'s physics the batch's positions, velocities and time (what
        ``RiderPhysics.chassis_state`` and an env's truth read), and nothing else."""
        data = self.boards[i].physics.data
        data.qpos[:] = self._qpos[i]
        data.qvel[:] = self._qvel[i]
        data.time = self.state["time"][i]

    # ------------------------------------------------------------------ bytes in

    def receive_setpoints(self, frames: np.ndarray) -> None:
        """Each board's three set-point write frames of this step, ``(n, 3, frame size)`` bytes
        (speed, yaw rate, height: :data:`SETPOINT_REGISTERS`), as they arrive now. Each is checked
        as the board's parser checks a frame (a write TYPE the board obeys, its register, the
        checksum); a valid one takes effect after the board's latency, an invalid one is ignored."""
        if not receive_setpoints(frames, self._write_types, self._setpoint_addresses, self.state):
            raise BatchStateError(f"a board of the batch has {PENDING_SLOTS} set-point writes pending")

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
        if self._stock.any():
            return self._run_steps()
        state, times, ticks = self.state, self.state["time"], self.state["ticks"]
        for tick in range(TICKS_PER_FEEDBACK):
            last = tick == TICKS_PER_FEEDBACK - 1
            firmware_tick(
                state,
                self._sensors,
                self._ctrl,
                self._actuators,
                self._tables,
                self.tick_time,
                tick == 0,
                last,
            )
            if last:
                np.copyto(self._tick_start, self._state)  # for store(): the last tick's starting state
            self._physics.step(nstep=SUBSTEPS)
            stalled = np.flatnonzero(self._time <= times)
            if len(stalled):  # MuJoCo reset a simulation whose accelerations blew up
                i = int(stalled[0])
                raise divergence(f"of board {i}", float(times[i]))
            times[:] = self._time
            ticks += 1
            self._sensors[:] = self._sensordata
        self._stepped[:] = True
        state["next_frame_tick"] += TICKS_PER_FEEDBACK
        sent = state["feedback_enabled"].copy()
        state["feedback_sent"] += sent
        return self.layout.frames(state["values"]), sent

    def _run_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`run_feedback_period` one physics step at a time, each board's tick starting when
        its last one's steps are done (:func:`~xgo_gym.sim.firmware.firmware_step`)."""
        state, times = self.state, self.state["time"]
        for i in np.flatnonzero(self._stock & (state["plan_index"] >= state["plan_end"])).tolist():
            refill_plans(state[i], self.boards[i].next_plans())
        starting_last = self._starting_last
        for _ in range(PERIOD_STEPS):
            firmware_step(
                state, self._sensors, self._ctrl, self._actuators, self._tables, self.tick_time, starting_last
            )
            if starting_last.any():  # for store(): the last tick's starting state
                self._tick_start[starting_last] = self._state[starting_last]
            self._physics.step(nstep=1)
            stalled = np.flatnonzero(self._time <= times)
            if len(stalled):  # MuJoCo reset a simulation whose accelerations blew up
                i = int(stalled[0])
                raise divergence(f"of board {i}", float(times[i]))
            times[:] = self._time
            self._sensors[:] = self._sensordata
        self._stepped[:] = True
        state["next_frame_tick"][~self._stock] += TICKS_PER_FEEDBACK
        state["next_frame_time"][self._stock] += self.boards[0].frame_interval
        sent = state["feedback_enabled"].copy()
        state["feedback_sent"] += sent
        return self.layout.frames(state["values"]), sent

    def _refill_noise(self) -> None:
        """Give every board whose noise runs out within this period its NoiseStream's next block,
        after the rows it has left (the rows come in the order the stream would give them)."""
        state = self.state
        running_out = state["noisy"] & (state["noise_end"] - state["noise_index"] < TICKS_PER_FEEDBACK)
        for i in np.flatnonzero(running_out).tolist():
            refill_noise(state[i], self.boards[i].noise.draw_block())

    # ------------------------------------------------------------------ feedback and truth

    def chassis_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Every board's ``qpos`` and ``qvel`` (live views of the batch's state)."""
        return self._qpos, self._qvel
