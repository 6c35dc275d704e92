"""Benchmark: environment steps per second against the physics bound and Gymnasium's Hopper-v5.

For each registered id, alternating trials of (a) env steps with a fixed action and (b) the same
model's raw physics for the same simulated time (``substeps x mj_step`` from the env's own state),
then Hopper-v5 with a fixed action as a familiar reference. All figures come from one run.

    python train/bench_env.py [--steps 250] [--trials 9]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import mujoco
import numpy as np

import xgo_gym
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.sim.virtual_rider import TICKS_PER_FEEDBACK

PHYSICS_STEPS_PER_ENV_STEP = SUBSTEPS * TICKS_PER_FEEDBACK


def time_env(env: gym.Env, action: np.ndarray, steps: int) -> float:
    """Seconds per step over ``steps`` steps (resets excluded)."""
    spent = 0.0
    done_steps = 0
    while done_steps < steps:
        started = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        spent += time.perf_counter() - started
        done_steps += 1
        if terminated or truncated:
            env.reset()
    return spent / steps


def time_physics(model: mujoco.MjModel, source: mujoco.MjData, scratch: mujoco.MjData, steps: int) -> float:
    """Seconds per env step of raw physics, from a copy of the env's current state."""
    mujoco.mj_copyData(scratch, model, source)
    started = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, scratch, PHYSICS_STEPS_PER_ENV_STEP)
    return (time.perf_counter() - started) / steps


def main() -> None:
    """Measure and print."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=250, help="steps per trial")
    parser.add_argument("--trials", type=int, default=9)
    args = parser.parse_args()

    results = {}
    for env_id in xgo_gym.ENV_IDS:
        env = gym.make(env_id)
        env.reset(seed=0)
        physics = env.unwrapped.physics
        scratch = mujoco.MjData(physics.model)
        action = np.zeros(3, dtype=np.float32)
        env_costs, physics_costs = [], []
        for _ in range(args.trials):
            physics_costs.append(time_physics(physics.model, physics.data, scratch, args.steps))
            env_costs.append(time_env(env, action, args.steps))
        results[env_id] = (statistics.median(env_costs), statistics.median(physics_costs))
        env.close()

    hopper = gym.make("Hopper-v5")
    hopper.reset(seed=0)
    hopper_action = np.zeros(hopper.action_space.shape, dtype=np.float32)
    hopper_cost = statistics.median(time_env(hopper, hopper_action, args.steps) for _ in range(args.trials))

    print(f"{args.trials} trials of {args.steps} steps, medians (one env step = 20 ms simulated)")
    print(
        f"{'env':24s} {'us/step':>8s} {'steps/s':>8s} {'physics us':>10s} {'of bound':>8s} {'vs Hopper':>9s}"
    )
    for env_id, (cost, bound) in results.items():
        print(
            f"{env_id:24s} {cost * 1e6:8.1f} {1 / cost:8.0f} {bound * 1e6:10.1f} "
            f"{bound / cost:8.2f} {hopper_cost / cost:9.2f}"
        )
    print(f"{'Hopper-v5':24s} {hopper_cost * 1e6:8.1f} {1 / hopper_cost:8.0f}")
    print(
        "'of bound': physics-only cost / env cost (aim >= 0.7); 'vs Hopper': Hopper cost / env cost (aim > 1)"
    )


if __name__ == "__main__":
    main()
