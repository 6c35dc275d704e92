"""Benchmark: environment steps per second against the physics bound and Gymnasium's Hopper-v5,
vector envs one by one, batched and in two processes, PPO's training speed on the rider and on Hopper-v5, memory.

For each registered id, alternating trials of (a) env steps with a fixed action and (b) the same
model's raw physics for the same simulated time (``substeps x mj_step`` from the env's own state),
then Hopper-v5 with a fixed action as a familiar reference, against its own physics in the same
way. Then the balance task's vector env (``xgo_gym.vec_env.WorkerVecEnv``) with N envs in this
process, stepped one by one and as a batch (with one physics thread and with a thread per core),
and batched in this process and one worker, on the rich simulation stream and as shipped;
the ways the batch could step the physics of 16 robots (a loop over ``MjData``,
``mujoco.rollout`` and ``mujoco.batch``, each with one thread and with every core);
PPO with the balance task's hyperparameters on the rider and on Hopper-v5, in alternating runs; the
memory an env costs. All figures come from one run.

    python train/bench_env.py [--steps 250] [--trials 9] [--ppo-timesteps 16384] [--ppo-trials 3] [--sizes 1 4 16 64] [--report docs/results/bench_env.md]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from xgo_gym.benchmarks import (
    env_throughput,
    independent_scaling,
    memory_per_env,
    physics_batching,
    physics_batching_table,
    ppo_frames_per_second,
    throughput_table,
    vec_env_table,
    vec_env_throughput,
)
from xgo_gym.envs.workers import MIN_BATCH
from xgo_gym.measurements import add_report_argument, cpu_times, recorded_output, stolen_fraction
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.training import load_hyperparams

HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams" / "ppo.yml"
ENV_ID = "XGO/RiderBalance-v1"
#: Numbers of envs in the vector env rows, unless --sizes says otherwise.
SIZES = (1, 4, 16, 64)
#: Robots in the physics-batching rows.
BATCH_SIZE = 16


def main() -> None:
    """Measure and print (and write the figures to ``--report``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--steps", type=int, default=250, help="env steps per trial (per env-step of a vector env)"
    )
    parser.add_argument("--trials", type=int, default=9)
    parser.add_argument("--ppo-timesteps", type=int, default=16_384, help="frames of each PPO speed run")
    parser.add_argument("--ppo-trials", type=int, default=3, help="PPO speed runs on each env")
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=SIZES,
        metavar="N",
        help="numbers of envs in the vector env rows",
    )
    add_report_argument(parser)
    args = parser.parse_args()
    if min(args.steps, args.trials, args.ppo_timesteps, args.ppo_trials, *args.sizes) < 1:
        parser.error("--steps, --trials, --ppo-timesteps, --ppo-trials and --sizes must be at least 1")
    started = cpu_times()
    with recorded_output(args.report, "Environment throughput", markdown=True):
        rows = env_throughput(args.steps, args.trials)
        print(
            f"{args.trials} trials of {args.steps} steps, medians; one env step is 20 ms simulated.\n\n"
            + throughput_table(rows)
            + "\n\n'of bound': physics-only cost / env cost (aim >= 0.7; Hopper-v5's against its own "
            "physics, its frame_skip of MuJoCo steps); "
            "'vs Hopper-v5': Hopper cost / env cost (aim >= 1).\n"
        )
        physics_us = next(row["physics_us"] for row in rows if row["env_id"] == ENV_ID)
        vec_steps = 4 * args.steps  # per trial: the vector rows measure N envs at once
        longer_trials = max(3, args.trials // 3)  # fewer, as each is longer
        vec_rows = vec_env_throughput(ENV_ID, args.sizes, vec_steps, longer_trials, physics_us)
        print(
            f"{ENV_ID} as an SB3 vector env (WorkerVecEnv, {vec_steps} env-steps per trial, medians), "
            f"against the same physics bound ({physics_us:.1f} µs):\n\n"
            + vec_env_table(vec_rows)
            + "\n\n'one by one': each env steps by itself (batched=False); 'batched': the envs step as a "
            "batch (xgo_gym.envs.batched), with one physics thread or a thread per core; 'two processes': "
            "batched in this process and one worker process, a thread each (the default layout). A "
            f"process's share of fewer than {MIN_BATCH} envs steps one by one whatever the layout. "
            "'× bound': cost / physics bound (aim <= 1.15 batched at 16 envs); two processes over one "
            "batched process (aim >= 1.8).\n"
        )
        shipped = vec_env_throughput(ENV_ID, args.sizes, vec_steps, longer_trials, physics_us, env_kwargs={})
        print(
            f"The same, on {ENV_ID} as shipped: the stock robot's bare stream, 47 frames a second, its "
            "status and odometry read from registers every step (each row's envs marked 'shipped'):\n\n"
            + vec_env_table(shipped, label=", shipped")
            + "\n"
        )
        batch_ticks = 5 * args.steps
        batching = physics_batching(ENV_ID, BATCH_SIZE, batch_ticks, longer_trials)
        print(
            f"Stepping the physics of {BATCH_SIZE} robots for a batched simulator, one firmware tick "
            f"({SUBSTEPS} mj_steps) at a time, {batch_ticks} ticks per trial, medians:\n\n"
            + physics_batching_table(batching)
            + "\n"
        )
        ceiling = independent_scaling(ENV_ID, 8, args.steps)
        print(
            f"This machine's ceiling for two processes: two independent processes of 8 envs each, stepping at "
            f"the same time with no messages between them, give {ceiling:.2f}x one such process.\n"
        )
        hyperparams = load_hyperparams(HYPERPARAMS, ENV_ID)
        runs = {ENV_ID: [], "Hopper-v5": []}
        for _ in range(args.ppo_trials):  # alternating, so that a slow spell of the machine hits both
            for env_id, fps in runs.items():
                fps.append(ppo_frames_per_second(env_id, args.ppo_timesteps, hyperparams))
        rider_fps, hopper_fps = (statistics.median(fps) for fps in runs.values())
        ratios = [r / h for r, h in zip(*runs.values())]  # each pair ran back to back
        each = ", ".join(f"{ratio:.2f}" for ratio in ratios)
        print(
            f"PPO with {ENV_ID}'s hyperparameters ({hyperparams['n_envs']} envs, WorkerVecEnv, one torch "
            f"thread), {args.ppo_trials} alternating runs of {args.ppo_timesteps} frames each, medians:\n\n"
            "| env | frames/s |\n|---|---|\n"
            f"| {ENV_ID} | {rider_fps:.0f} |\n| Hopper-v5 | {hopper_fps:.0f} |\n\n"
            f"rider / Hopper-v5: {statistics.median(ratios):.2f}, the median of the runs' ratios "
            f"(aim >= 1; run by run: {each}).\n"
        )
        print(
            f"Memory: {memory_per_env(ENV_ID):.1f} MiB of resident memory per {ENV_ID} env, "
            f"{memory_per_env(ENV_ID, batched=True):.1f} MiB per env of a batch (16 made, reset and stepped)."
        )
        stolen = stolen_fraction(started)
        if stolen is not None:
            print(
                f"\nThe host of this virtual machine took {stolen:.1%} of its CPU time during the run "
                "(steal, /proc/stat): the more it took, the noisier the figures above."
            )


if __name__ == "__main__":
    main()
