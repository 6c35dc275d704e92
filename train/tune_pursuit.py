# Choose the waypoint task's scripted baseline: a grid search over the pure-pursuit gains.
"""Grid-search the pure-pursuit baseline's gains on the waypoint task's training distribution.

    python train/tune_pursuit.py [--episodes 20] [--workers 2] [--report docs/results/tune_pursuit.md]

Every grid point (:data:`GRID`: cruise speed, lookahead, slowdown, spin; see
:mod:`xgo_gym.evaluation.pursuit`) drives the same episodes of the task as training draws them
(randomized robot, slopes, pushes; seeds 0.., apart from the evaluation suite's 1000..). Score:
mean time to the last waypoint, an episode that does not get there counting the whole time limit,
so a fall costs more than any slow success. Prints the best points and the gains to put in the
task file's ``[waypoints.pursuit]``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from concurrent.futures import ProcessPoolExecutor

import gymnasium as gym
import numpy as np

from xgo_gym.evaluation.pursuit import PursuitGains
from xgo_gym.evaluation.suite import PERIOD, pursuit_policy, run_episode
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.sim import FIRMWARES

#: The gains tried: every combination.
GRID: dict[str, tuple[float, ...]] = {
    "cruise": (0.7, 0.85, 1.0),
    "lookahead": (0.3, 0.45, 0.6, 0.8),
    "slowdown": (0.0, 0.5, 1.0, 2.0),
    "spin": (1.0, 2.0, 4.0, 8.0),
}


def score(env_id: str, gains: PursuitGains, seeds: range, env_kwargs: dict | None = None) -> dict[str, float]:
    """Success rate, falls and time score of ``gains`` over the episodes ``seeds`` (of the env made
    with ``env_kwargs``)."""
    env = gym.make(env_id, **(env_kwargs or {}))
    limit = env.spec.max_episode_steps * PERIOD
    act = pursuit_policy(env, gains)
    episodes = [run_episode(env, act, seed, "training") for seed in seeds]
    env.close()
    success = np.array([e.metrics["success"] for e in episodes])
    times = np.array([e.metrics["time_to_goal_s"] if s else limit for e, s in zip(episodes, success)])
    return {
        "score_s": float(times.mean()),
        "success": float(success.mean()),
        "fell": float(np.mean([e.metrics["fell"] for e in episodes])),
        "time_to_goal_s": float(times[success > 0].mean()) if success.any() else float("nan"),
    }


def _score(job: tuple[str, dict[str, float], range, dict]) -> dict[str, float]:
    env_id, gains, seeds, env_kwargs = job
    return score(env_id, PursuitGains(**gains), seeds, env_kwargs)


def main(argv: list[str] | None = None) -> list[tuple[dict[str, float], dict[str, float]]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="XGO/RiderWaypoints-v1")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per grid point")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--top", type=int, default=10, help="how many of the best points to print")
    parser.add_argument(
        "--firmware",
        default=None,
        choices=FIRMWARES,
        help="the virtual Rider's firmware (default: the env's)",
    )
    parser.add_argument(
        "--grid",
        default=None,
        help="override the grid, e.g. 'cruise=0.6,0.8;lookahead=0.3' (gains left out keep the default values)",
    )
    add_report_argument(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    grid = dict(GRID)
    for part in filter(None, (args.grid or "").split(";")):
        name, _, values = part.partition("=")
        if name not in GRID:
            parser.error(f"--grid: unknown gain {name!r}; known: {', '.join(GRID)}")
        grid[name] = tuple(float(v) for v in values.split(","))
    points = [dict(zip(grid, values)) for values in itertools.product(*grid.values())]
    for point in points:
        PursuitGains.from_mapping(point, "--grid")  # a bad value fails before any episode
    seeds = range(args.episodes)
    started = time.perf_counter()
    from tqdm import tqdm

    with ProcessPoolExecutor(args.workers) as pool:
        env_kwargs = {} if args.firmware is None else {"firmware": args.firmware}
        jobs = [(args.env_id, p, seeds, env_kwargs) for p in points]
        scores = list(tqdm(pool.map(_score, jobs), total=len(jobs), desc="grid points", unit="point"))
    ranked = sorted(zip(points, scores), key=lambda pair: pair[1]["score_s"])
    with recorded_output(args.report, "Tuning the pure-pursuit baseline", markdown=True):
        print(
            f"{len(points)} grid points x {args.episodes} episodes of {args.env_id}"
            + (f" on the {args.firmware} firmware" if args.firmware else "")
            + " (training distribution, "
            f"seeds 0..{args.episodes - 1}) in {time.perf_counter() - started:.0f} s. Score: mean time to the "
            "last waypoint, a failed episode counting the time limit.\n"
        )
        print("| rank | " + " | ".join(grid) + " | score (s) | success | fell | time to goal (s) |")
        print("|---|" + "---|" * (len(grid) + 4))
        for rank, (point, result) in enumerate(ranked[: args.top], 1):
            cells = [f"{point[n]:g}" for n in grid]
            print(
                f"| {rank} | "
                + " | ".join(cells)
                + f" | {result['score_s']:.3f} | {result['success']:.2f} | "
                f"{result['fell']:.2f} | {result['time_to_goal_s']:.3f} |"
            )
        best = ranked[0][0]
        print("\nFor the task file's [waypoints.pursuit]:\n\n```toml")
        print("\n".join(f"{n} = {v:g}" for n, v in best.items()))
        print("```")
    return ranked


if __name__ == "__main__":
    main()
