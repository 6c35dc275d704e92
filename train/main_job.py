# The project's main job (`make train`): train the default task in simulation, then evaluate the
# policy against the task's scripted baseline on the scenario suite and print the table.
"""Train the default task, evaluate against the baseline, print the comparison.

    python train/main_job.py [--env-id XGO/RiderBalance-v0] [--total-timesteps N] [--episodes 20]

Exits with status 1 if the trained policy beats the baseline on no metric of any family with
non-overlapping 95 % intervals: a policy file alone is not a result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import evaluate  # noqa: E402 - the sibling scripts

import train  # noqa: E402


def main() -> int:
    """Train, evaluate, print; 0 if the policy beats the baseline somewhere, else 1."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="XGO/RiderBalance-v0")
    parser.add_argument("--algo", default="ppo", choices=sorted(train.ALGORITHMS))
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--total-timesteps", type=int, default=None, help="default: the hyperparameter file's"
    )
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per family")
    parser.add_argument("--runs-dir", default="runs")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args()

    train_argv = [
        "--env-id",
        args.env_id,
        "--algo",
        args.algo,
        "--seed",
        str(args.seed),
        "--runs-dir",
        args.runs_dir,
    ]
    if args.total_timesteps:
        train_argv += ["--total-timesteps", str(args.total_timesteps)]
    if args.no_progress_bar:
        train_argv.append("--no-progress-bar")
    run_dir = train.main(train_argv)
    results = evaluate.main(["--run", str(run_dir), "--episodes", str(args.episodes)])
    return 0 if evaluate.wins(results, run_dir.name, "baseline") else 1


if __name__ == "__main__":
    sys.exit(main())
