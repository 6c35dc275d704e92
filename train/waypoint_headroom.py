# How much room the waypoint task leaves a learned policy: the tuned pursuit against a search made for each course.
"""Measure how much faster than the tuned pursuit each course of a waypoint task can be driven by a
controller that knows it: the pursuit plus an open-loop correction chosen by CMA-ES for that very
course (:mod:`xgo_gym.evaluation.headroom`).

    python train/waypoint_headroom.py [--episodes 20] [--family nominal] [--workers 2] \\
        [--report docs/results/waypoint_headroom.md] [--plot docs/results/waypoint_headroom.png]

The courses are the evaluation suite's (seeds 1000..). Prints each course's times, the mean
speed-up, and what the suite's criterion (non-overlapping 95 % intervals of the time to goal)
asks of a policy over these episodes; ``--plot`` draws both controllers' paths on the first
courses.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import gymnasium as gym

from xgo_gym.errors import ParameterError
from xgo_gym.evaluation.headroom import Search, corrected_pursuit, headroom_report, optimize_course
from xgo_gym.evaluation.pursuit import PursuitGains
from xgo_gym.evaluation.reports import plot_courses
from xgo_gym.evaluation.suite import (
    FAMILIES,
    FIRST_SEED,
    episode_steps,
    family_env,
    is_waypoint_task,
    pursuit_policy,
    run_episode,
)
from xgo_gym.measurements import add_report_argument, recorded_output


def _course(job: tuple) -> dict:
    env_id, family, seed, search = job
    env = family_env(env_id, family, episode_steps(env_id))
    gains = PursuitGains(**env.unwrapped.task.waypoints.pursuit)
    found = optimize_course(env, gains, seed, search)
    knot = search.knot_seconds
    episodes = {
        "pursuit": run_episode(env, pursuit_policy(env, gains), seed, family),
        "optimized": run_episode(env, corrected_pursuit(env, gains, found.correction, knot), seed, family),
    }
    env.close()
    return {"found": found, "episodes": episodes}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="XGO/RiderWaypoints-v1")
    parser.add_argument("--family", default="nominal", choices=sorted(FAMILIES), help="the suite's family")
    parser.add_argument("--episodes", type=int, default=20, help="courses (suite seeds 1000..)")
    defaults = Search()
    parser.add_argument(
        "--generations", type=int, default=defaults.generations, help="CMA-ES generations per course"
    )
    parser.add_argument("--population", type=int, default=defaults.population, help="rollouts per generation")
    parser.add_argument(
        "--sigma", type=float, default=defaults.sigma, help="CMA-ES initial step (action units)"
    )
    parser.add_argument(
        "--knot-seconds",
        type=float,
        default=defaults.knot_seconds,
        help="time between the correction's knots",
    )
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--plot", type=Path, default=None, help="draw the first courses' paths to this PNG")
    add_report_argument(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.workers < 1:
        parser.error(f"--episodes and --workers must be at least 1, got {args.episodes} and {args.workers}")
    try:
        search = Search(args.knot_seconds, args.generations, args.population, args.sigma)
    except ParameterError as exc:
        parser.error(str(exc))
    try:
        waypoint_task = is_waypoint_task(args.env_id)
    except gym.error.Error as exc:
        parser.error(str(exc))
    if not waypoint_task:
        parser.error(f"{args.env_id} is not a waypoint task (its task file has no [waypoints] table)")
    seeds = range(FIRST_SEED, FIRST_SEED + args.episodes)
    started = time.perf_counter()
    from tqdm import tqdm

    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [(args.env_id, args.family, seed, search) for seed in seeds]
        courses = list(tqdm(pool.map(_course, jobs), total=len(jobs), desc="courses", unit="course"))
    elapsed = time.perf_counter() - started

    with recorded_output(args.report, "Room left on the waypoint task", markdown=True):
        print(headroom_report(courses, args.env_id, args.family, search, elapsed))
    if args.plot is not None:
        _plot(args, courses)
    return courses


def _plot(args, courses: list[dict]) -> None:
    results = {
        "env_id": args.env_id,
        "episodes_detail": {
            args.family: {n: [c["episodes"][n] for c in courses] for n in ("pursuit", "optimized")}
        },
    }
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    plot_courses(results, args.plot.parent, per_family=min(3, len(courses)), filename=args.plot.name)
    print(f"paths: {args.plot}")


if __name__ == "__main__":
    main()
