"""N virtual Riders run together: the emulated firmware over N boards' states, the physics in one
``mujoco.batch`` call per physics step.

:class:`BoardBatch` runs what :meth:`VirtualRider.run_until <xgo_gym.sim.virtual_rider.VirtualRider.run_until>`
runs -- a board ticked until it sends its next frame or a deadline passes: due writes, the slow
loop, the balance loop, the physics, the stream's clock -- for any of its N boards at once, with no
Python per robot in the loop: the boards' states are the rows of one array of
:data:`~xgo_gym.sim.firmware.BOARD_STATE`, and one compiled call per physics step
(:func:`~xgo_gym.sim.firmware.firmware_steps`, over the very tick a single board runs) runs every
running board's firmware. Boards stand at their own times: each runs from where its last run
left it, its ticks as long as its own firmware makes them. It takes bytes and gives bytes, as one
board does: the host's set-point writes arrive as frames, are checked as the board's parser checks
them and applied through the board's own set-point tables (:meth:`VirtualRider.setpoint_tables`),
with its latency; reads of the registers the firmware's state answers are answered by the board
itself from the batch's state; feedback leaves as frames of the profile's layout
(:class:`~xgo_gym.protocol.frame_arrays.LayoutArrays`).

The :class:`VirtualRider` objects stay what every other piece of code talks to. A board is reset,
randomized, probed and read as before; :meth:`BoardBatch.load` then copies its state (its
:meth:`~VirtualRider.snapshot`) into the batch's row, and :meth:`BoardBatch.store` gives it back
(:meth:`~VirtualRider.restore`), so that the board can be read or ticked by itself again (a
renderer, a tool reading its registers, bytes the batch does not take). The batch covers what an
environment's episode does with a board: set-points of speed, yaw rate and height, state reads,
balancing or fallen. A board in any other state (standing up, waiting upright, a motion sequence,
periodic posture) is refused at ``load`` with a :class:`BatchStateError`, for the caller to run
that board by itself.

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
from xgo_gym.protocol.frames import FrameType, encode_frame, encode_write
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.registers import BY_ADDRESS, BY_NAME
from xgo_gym.sim.firmware import (
    MODES,
    PENDING_SLOTS,
    TICKS_PER_FEEDBACK,
    Mode,
    end_ticks,
    firmware_steps,
    new_boards,
    receive_setpoints,
    refill_noise,
    refill_plans,
)
from xgo_gym.sim.physics import SUBSTEPS, chassis_state
from xgo_gym.sim.virtual_rider import STATE_REGISTERS, VirtualRider, divergence

__all__ = ["SETPOINT_REGISTERS", "BatchStateError", "BoardBatch"]

#: The registers a batch takes writes of, in the order the host sends them each step.
SETPOINT_REGISTERS = ("speed", "yaw_rate", "height")
_SETPOINT_ADDRESSES = tuple(BY_NAME[name].address for name in SETPOINT_REGISTERS)
_SETPOINT_FRAME = len(encode_write(0, b"\x00"))
"""The size of a set-point write frame (one payload byte)."""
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
            if board.layout is None:
                raise BatchStateError("a batch steps boards whose profile streams its feedback")
            if board.layout != first.layout or board.tick_time != first.tick_time:
                raise BatchStateError("the boards of a batch share one stream layout and tick")
        n = self.n = len(self.boards)
        self.layout = LayoutArrays(first.layout)
        self.tick_time = first.tick_time
        self.frame_interval, self.ticks_per_frame = first.frame_interval, first.ticks_per_frame
        self._write_types = np.array(sorted(first.wire.write_types))
        self._write_type_set = frozenset(first.wire.write_types)
        self._setpoint_addresses = np.array(_SETPOINT_ADDRESSES)
        self._setpoint_frames = frozenset(
            encode_write(address, bytes((byte,)), write_type)
            for address in _SETPOINT_ADDRESSES
            for byte in range(256)
            for write_type in self._write_type_set
        )
        """Every valid frame of one set-point write: what a client sends, one at a time."""
        self._state_reads = frozenset(
            encode_frame(FrameType.READ, register.address, bytes((count,)))
            for register in BY_ADDRESS.values()
            if register.name in STATE_REGISTERS
            for count in range(register.size + 1)
        )
        """Every valid frame of one read request the batch's state answers (see :meth:`receive`)."""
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
        """Which boards run the stock firmware (their ticks vary in length)."""
        self._written: list[tuple[int, bytes]] = []
        """Set-point triples :meth:`receive` took, for the next :meth:`run_until`."""
        self._parser = FrameParser()
        self._running = np.zeros(n, dtype=bool)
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
        pending = self._pending_setpoints(i, board.wire.pending_writes())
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
        for slot, (due, register, byte) in enumerate(pending):
            row["pending_due"][slot] = due
            row["pending_bytes"][slot] = byte
            row["pending_valid"][slot] = [k == register for k in range(len(SETPOINT_REGISTERS))]
        row["frames_received"] = row["writes_applied"] = row["feedback_sent"] = 0
        row["steps_left"] = 0  # a board by itself stands between two ticks

    @staticmethod
    def _pending_setpoints(i: int, entries: list[tuple[float, int, bytes]]) -> list[tuple[float, int, int]]:
        """A board's pending writes as the batch keeps them, a slot each: (due time, which
        set-point register, its byte)."""
        if len(entries) >= PENDING_SLOTS:
            raise BatchStateError(f"board {i} has more than {PENDING_SLOTS - 1} writes pending")
        pending = []
        for due, address, payload in entries:
            if address not in _SETPOINT_ADDRESSES or len(payload) != 1:
                raise BatchStateError(f"board {i} has writes pending other than one-byte set-points")
            pending.append((due, _SETPOINT_ADDRESSES.index(address), payload[0]))
        return pending

    def store(self, i: int) -> None:
        """Give board ``i`` the batch's state of it: it can then be read, or ticked by itself."""
        self._take_written()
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
        board.restore(row)  # its controls are the last tick's, replayed above

    def chassis_state(self, i: int) -> tuple[float, float, float, float, float, float]:
        """Board ``i``'s ``RiderPhysics.chassis_state``, from the batch's state of it (what an env's
        truth reads every step)."""
        return chassis_state(self._qpos[i], self._qvel[i])

    # ------------------------------------------------------------------ bytes in

    def receive_setpoints(self, frames: np.ndarray, rows: np.ndarray) -> None:
        """Set-point write frames ``(m, frame size)`` bytes (speed, yaw rate or height:
        :data:`SETPOINT_REGISTERS`) for the boards ``rows`` ``(m,)``, as they arrive now, at each
        board's time, in order. Each is checked as the board's parser checks a frame (a write TYPE
        the board obeys, its register, the checksum); a valid one takes effect after the board's
        latency, an invalid one is ignored."""
        rows = np.asarray(rows, dtype=np.int64)
        if not receive_setpoints(frames, rows, self._write_types, self._setpoint_addresses, self.state):
            raise BatchStateError(f"a board of the batch has {PENDING_SLOTS} set-point writes pending")

    def receive(self, i: int, data: bytes) -> bytes:
        """Bytes from the host to board ``i``, now, and its replies: set-point writes are taken as
        :meth:`receive_setpoints` takes them, at the next :meth:`run_until`; read requests of
        registers its firmware's state answers (:data:`~xgo_gym.sim.virtual_rider.STATE_REGISTERS`)
        are answered by the board from the batch's state of it. Anything else is a
        :class:`BatchStateError`, nothing taken: the board must take the bytes by itself (after
        :meth:`store`)."""
        # What a client sends, one frame at a time, is known at a glance; anything else is parsed.
        if data in self._state_reads:
            return self.boards[i].answer_reads(data, self.state[i : i + 1])
        if data in self._setpoint_frames or self._are_setpoint_writes(data):
            self._written.append((i, data))
            return b""
        parser = self._parser
        frames = parser.feed(data)
        whole = not parser.pending
        parser.reset()
        for frame in frames:
            register = BY_ADDRESS.get(frame.addr)
            if not (
                whole
                and frame.type == FrameType.READ
                and register is not None
                and register.name in STATE_REGISTERS
                and len(frame.payload) == 1
                and frame.payload[0] <= register.size
            ):
                raise BatchStateError(f"board {i} is sent bytes other than set-points and state reads")
        return self.boards[i].answer_reads(data, self.state[i : i + 1])

    def _are_setpoint_writes(self, data: bytes) -> bool:
        """Whether ``data`` is whole set-point write frames (the client sends one at a time)."""
        size, types = _SETPOINT_FRAME, self._write_type_set
        return len(data) % size == 0 and all(
            data[k + 2] == size and data[k + 3] in types and data[k + 4] in _SETPOINT_ADDRESSES
            for k in range(0, len(data), size)
        )

    def _take_written(self) -> None:
        """The set-point writes :meth:`receive` took, to the boards' rings of pending writes."""
        if not self._written:
            return
        size = _SETPOINT_FRAME
        rows = [i for i, data in self._written for _ in range(len(data) // size)]
        frames = np.frombuffer(b"".join(data for _, data in self._written), dtype=np.uint8)
        self._written.clear()
        self.receive_setpoints(frames.reshape(len(rows), size), np.array(rows))

    def push(self, i: int, impulse_x: float, impulse_y: float) -> None:
        """Push board ``i``'s chassis by a horizontal impulse (N s), as ``RiderPhysics.push``."""
        change_x, change_y = self.boards[i].physics.velocity_change(impulse_x, impulse_y)
        self._qvel[i, 0] += change_x
        self._qvel[i, 1] += change_y

    # ------------------------------------------------------------------ the firmware loop

    def run_until(self, rows: np.ndarray, deadlines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run each board of ``rows`` until it sends a feedback frame or its time has reached its
        deadline (``deadlines[i]`` for board ``i``), as a link waiting on one board runs it
        (:meth:`VirtualRider.run_until <xgo_gym.sim.virtual_rider.VirtualRider.run_until>`); the
        other boards stand. Returns which boards sent a frame, and those frames ``(sent, frame
        size)``, in board order."""
        if self._models_changed:
            self._physics.set_models(self._models)
            self._models_changed = False
        self._take_written()
        state, times = self.state, self.state["time"]
        running = self._running
        running[:] = False
        running[rows] = True
        running &= times < deadlines
        self._stepped |= running
        sent = np.zeros(self.n, dtype=bool)
        deadlines = np.ascontiguousarray(deadlines, dtype=np.float64)
        left = int(running.sum())
        while left > 0:
            while (i := firmware_steps(
                state, self._sensors, self._ctrl, self._actuators, self._tables, self.tick_time, running,
                self._state, self._tick_start,
            )) >= 0:  # fmt: skip
                self._refill(i)
            self._physics.step(running, nstep=1)
            left = end_ticks(
                state, running, self._time, self._sensors, self._sensordata, deadlines, self.frame_interval,
                self.ticks_per_frame, sent,
            )  # fmt: skip
            if left < 0:
                i = -1 - left
                raise divergence(f"of board {i}", float(times[i]))
        return sent, self.layout.frames(state["values"][sent])

    def _refill(self, i: int) -> None:
        """Board ``i``'s next noise rows and tick plans, from its own generators, as the board
        draws them before a period (``VirtualRider._before_period``)."""
        row, board = self.state[i], self.boards[i]
        if row["noisy"] and row["noise_end"] - row["noise_index"] < TICKS_PER_FEEDBACK:
            refill_noise(row, board.noise.draw_block())
        if row["stock"] and row["plan_index"] >= row["plan_end"]:
            refill_plans(row, board.next_plans())

    # ------------------------------------------------------------------ feedback and truth

    def chassis_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Every board's ``qpos`` and ``qvel`` (live views of the batch's state)."""
        return self._qpos, self._qvel
