"""Benchmark: environment steps per second against the physics bound and Gymnasium's Hopper-v5.

For each registered id, alternating trials of (a) env steps with a fixed action and (b) the same
model's raw physics for the same simulated time (``substeps x mj_step`` from the env's own state),
then Hopper-v5 with a fixed action as a familiar reference. All figures come from one run.

    python train/bench_env.py [--steps 250] [--trials 9] [--report docs/measurements/bench_env.md]
"""

from __future__ import annotations

import argparse

from xgo_gym.benchmarks import add_report_argument, env_throughput, recorded_output, throughput_table


def main() -> None:
    """Measure and print (and write the figures to ``--report``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=250, help="steps per trial")
    parser.add_argument("--trials", type=int, default=9)
    add_report_argument(parser)
    args = parser.parse_args()
    if args.steps < 1 or args.trials < 1:
        parser.error("--steps and --trials must be at least 1")
    with recorded_output(args.report, "Environment throughput", markdown=True):
        body = (
            f"{args.trials} trials of {args.steps} steps, medians; one env step is 20 ms simulated.\n\n"
            + throughput_table(env_throughput(args.steps, args.trials))
            + "\n\n'of bound': physics-only cost / env cost (aim >= 0.7); "
            "'vs Hopper-v5': Hopper cost / env cost (aim >= 1).\n"
        )
        print(body)


if __name__ == "__main__":
    main()
