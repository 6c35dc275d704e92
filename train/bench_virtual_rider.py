"""Benchmark: what the virtual Rider's emulation costs on top of its physics.

Runs the emulated board (firmware loop, balance controller, feedback stream) for a while, then
replays the very same trajectory with raw ``mj_step`` calls (same model, same initial state, the
controls the emulation applied), so that both figures come from one run on one machine and share
every contact. Trials alternate between the two to spread the machine's noise evenly.

    python train/bench_virtual_rider.py [--seconds 2] [--trials 7] [--scene flat] [--firmware stock]

Prints the real-time factor, the cost of one simulated 20 ms period with and without the
emulation, and the emulation's overhead on top of physics (the aim is at most 30 %).
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np

from xgo_gym.link.sim_link import SimLink
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.rider import Rider
from xgo_gym.sim import DEFAULT_FIRMWARE, FIRMWARES
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.sim.virtual_rider import TICKS_PER_FEEDBACK, VirtualRider

PERIOD = 0.02


def run_emulation(rider: VirtualRider, ticks: int) -> float:
    """Tick the board with the feedback stream on; returns the seconds taken."""
    started = time.perf_counter()
    for i in range(ticks):
        rider.tick()
        if i % TICKS_PER_FEEDBACK == 0:
            rider.take_output()
    return time.perf_counter() - started


def record_controls(rider: VirtualRider, ticks: int) -> tuple[np.ndarray, list[int]]:
    """The controls the board applies over ``ticks`` (an untimed run), and each tick's physics
    steps (the stock firmware's ticks vary)."""
    controls = np.empty((ticks, rider.physics.model.nu))
    steps = []
    step = rider.tick_time / SUBSTEPS
    for i in range(ticks):
        start = rider.time
        rider.tick()
        controls[i] = rider.physics.data.ctrl
        steps.append(round((rider.time - start) / step))
    return controls, steps


def run_physics(model: mujoco.MjModel, data: mujoco.MjData, controls: np.ndarray, steps: list[int]) -> float:
    """The same ticks, physics only: ``mj_step`` with the recorded controls."""
    ctrl = data.ctrl
    rows = [row for row in controls]
    started = time.perf_counter()
    for row, n in zip(rows, steps):
        ctrl[:] = row
        mujoco.mj_step(model, data, n)
    return time.perf_counter() - started


def run_through_client(seconds: float, scene: str, firmware: str = DEFAULT_FIRMWARE) -> float:
    """The whole host path: client, encoder, parser, SimLink and board; seconds per 20 ms step."""
    board = VirtualRider(scene, firmware=firmware)
    rider = Rider(SimLink(board))
    rider.set_feedback(True)
    steps = round(seconds / PERIOD)
    started = time.perf_counter()
    for i in range(steps):
        rider.set_speed(0.2 if (i // 100) % 2 else 0.0)
        rider.set_yaw_rate(0.0)
        rider.set_height(0.09)
        rider.next_feedback()
    return (time.perf_counter() - started) / steps


def main() -> None:
    """Measure and print."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per trial")
    parser.add_argument("--trials", type=int, default=7, help="alternating trials of each")
    parser.add_argument("--scene", default="flat", choices=("flat", "slope", "rough"))
    parser.add_argument(
        "--firmware", default=DEFAULT_FIRMWARE, choices=FIRMWARES, help="the board's firmware"
    )
    add_report_argument(parser)
    args = parser.parse_args()
    with recorded_output(args.report, "Emulation overhead (virtual Rider)"):
        board = VirtualRider(args.scene, firmware=args.firmware)
        board.feedback_enabled = True
        model = board.physics.model
        replay = mujoco.MjData(model)
        ticks = round(args.seconds / board.tick_period)
        emulated, physics = [], []
        for _ in range(args.trials):
            board.reset()
            board.feedback_enabled = True
            mujoco.mj_copyData(replay, model, board.physics.data)
            emulated.append(run_emulation(board, ticks))
            # The replay follows a run from the same start: same model, same kind of trajectory.
            board.reset()
            controls, tick_steps = record_controls(board, ticks)
            physics.append(run_physics(model, replay, controls, tick_steps))
        # Simulated time (the stock firmware's ticks vary: its last recorded run's length).
        periods = sum(tick_steps) * (board.tick_time / SUBSTEPS) / PERIOD
        emulation_cost = statistics.median(emulated) / periods
        physics_cost = statistics.median(physics) / periods
        client_cost = run_through_client(args.seconds, args.scene, args.firmware)

        print(
            f"scene {args.scene}, {args.firmware} firmware, {args.trials} trials of {args.seconds:g} s simulated, medians:"
        )
        steps = TICKS_PER_FEEDBACK * SUBSTEPS
        print(f"  physics only ({steps} x mj_step)      {physics_cost * 1e6:8.1f} us per 20 ms")
        print(f"  emulated board + physics        {emulation_cost * 1e6:8.1f} us per 20 ms")
        print(f"  client + protocol + board       {client_cost * 1e6:8.1f} us per 20 ms step")
        overhead = 100 * (emulation_cost / physics_cost - 1)
        print(f"  emulation overhead on physics   {overhead:8.1f} %  (aim: <= 30 %)")
        print(f"  real-time factor (board)        {PERIOD / emulation_cost:8.0f} x")
        print(f"  real-time factor (client path)  {PERIOD / client_cost:8.0f} x")


if __name__ == "__main__":
    main()
