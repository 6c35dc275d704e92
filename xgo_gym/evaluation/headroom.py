"""How much faster than the waypoint task's tuned pursuit a controller could drive a course it
knows in advance: the room a learned policy has to beat the baseline.

The *corrected pursuit* is the tuned pursuit (:mod:`.pursuit`) plus an open-loop correction of its
speed, yaw rate and height actions, linear between knots every ``knot_seconds``. CMA-ES
(:mod:`cmaes`) chooses the knots of one course (one seed of a family: its course, robot, noise and
pushes, every rollout the same) to minimize the time to the last waypoint. The time of a rollout
is smooth in the knots: the step at which the robot comes within the reach radius of the last
waypoint, plus the fraction of that step it took to cross the radius; a rollout that does not get
there scores the time limit plus a penalty per waypoint missed.

The optimized time is *achieved*, so it shows room that exists. It is not a bound on what any
controller could do: a search finds a good correction, not the best one. But it knows the course,
the robot and every noise draw, where a policy sees the next two waypoints and must drive every
course with one set of weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from xgo_gym.errors import ParameterError
from xgo_gym.evaluation.pursuit import PursuitGains
from xgo_gym.evaluation.statistics import summarize
from xgo_gym.evaluation.suite import FIRST_SEED, Policy, pursuit_policy

#: The actions corrected: speed, yaw rate, height.
ACTIONS = 3
#: Each failed waypoint's penalty in a rollout's score, s.
MISSED_WAYPOINT_PENALTY = 5.0


@dataclass
class CourseHeadroom:
    """One course's pursuit time and the corrected pursuit's best, s (smooth times, see the module)."""

    seed: int
    pursuit_s: float
    optimized_s: float
    pursuit_reached: bool
    optimized_reached: bool
    """Whether each got to the goal (a time is a failed rollout's score otherwise)."""
    rollouts: int
    correction: np.ndarray
    """The best correction, shape ``(knots, 3)``: added to the pursuit's speed and yaw-rate actions,
    and the height action itself (the pursuit holds it at 0)."""

    @property
    def ratio(self) -> float:
        """Optimized over pursuit time; NaN unless both got to the goal."""
        both = self.pursuit_reached and self.optimized_reached
        return self.optimized_s / self.pursuit_s if both else math.nan


def corrected_pursuit(
    env: gym.Env, gains: PursuitGains, correction: np.ndarray, knot_seconds: float
) -> Policy:
    """The pursuit plus ``correction`` (``(knots, 3)``, linear between knots, the last held) for one
    episode of ``env``, from its reset: the policy counts its own steps, so make one per episode."""
    pursue = pursuit_policy(env, gains)
    period = env.unwrapped.dt
    last_knot = len(correction) - 1
    steps = 0

    def act(obs: np.ndarray) -> np.ndarray:
        nonlocal steps
        position = min(steps * period / knot_seconds, last_knot)
        steps += 1
        knot = min(int(position), max(last_knot - 1, 0))
        weight = position - knot
        offset = correction[knot] * (1.0 - weight) + correction[min(knot + 1, last_knot)] * weight
        return np.clip(pursue(obs).astype(np.float64) + offset, -1.0, 1.0).astype(np.float32)

    return act


def corrected_rollout(
    env: gym.Env, gains: PursuitGains, seed: int, correction: np.ndarray, knot_seconds: float
) -> tuple[float, bool]:
    """Episode ``seed`` of ``env`` (a waypoint task) driven by :func:`corrected_pursuit`: its smooth
    time to the goal (the module docstring), and whether it got there."""
    act = corrected_pursuit(env, gains, correction, knot_seconds)
    obs, _ = env.reset(seed=seed)
    unwrapped = env.unwrapped
    radius, count, period = unwrapped.task.waypoints.reach_radius, len(unwrapped.course), unwrapped.dt
    before = math.inf  # the distance to the last waypoint a step ago, once it is the current one
    step = 0
    while True:
        obs, _, terminated, truncated, info = env.step(act(obs))
        step += 1
        distance = info["distance_to_waypoint"]
        if info["goal_reached"]:
            crossed = (before - radius) / (before - distance) if math.isfinite(before) else 1.0
            return (step - 1 + min(1.0, max(0.0, crossed))) * period, True
        if terminated or truncated:
            missed = count - info["waypoint_index"]
            limit = env.spec.max_episode_steps * period
            return limit + MISSED_WAYPOINT_PENALTY * missed + distance, False
        before = distance if info["waypoint_index"] == count - 1 else math.inf


@dataclass(frozen=True)
class Search:
    """The search made for each course (the defaults: ``train/waypoint_headroom.py``'s)."""

    knot_seconds: float = 0.3
    """Time between the correction's knots, s."""
    generations: int = 60
    population: int = 20
    """Rollouts per generation."""
    sigma: float = 0.25
    """CMA-ES's initial step, in action units (each action spans [-1, 1])."""

    def __post_init__(self) -> None:
        if not (self.knot_seconds > 0 and self.generations >= 1 and self.population >= 2 and self.sigma > 0):
            raise ParameterError(
                "a search needs knot_seconds > 0, generations >= 1, population >= 2 and sigma > 0, got "
                f"{self.knot_seconds}, {self.generations}, {self.population}, {self.sigma}"
            )


def optimize_course(
    env: gym.Env, gains: PursuitGains, seed: int, search: Search = Search()
) -> CourseHeadroom:
    """CMA-ES over the correction of episode ``seed`` (the module docstring): knots over 1.5 times
    the pursuit's own time, started at no correction."""
    from cmaes import CMA

    knot = search.knot_seconds
    pursuit_s, reached = corrected_rollout(env, gains, seed, np.zeros((2, ACTIONS)), knot)
    horizon = 1.5 * (pursuit_s if reached else env.spec.max_episode_steps * env.unwrapped.dt)
    knots = int(math.ceil(horizon / knot)) + 1
    best_s, best, best_reached = pursuit_s, np.zeros((knots, ACTIONS)), reached
    cma = CMA(
        mean=np.zeros(knots * ACTIONS),
        sigma=search.sigma,
        bounds=np.tile([-1.0, 1.0], (knots * ACTIONS, 1)),
        seed=seed,
        population_size=search.population,
    )
    for _ in range(search.generations):
        told = []
        for _ in range(cma.population_size):
            x = cma.ask()
            time_s, got_there = corrected_rollout(env, gains, seed, x.reshape(knots, ACTIONS), knot)
            told.append((x, time_s))
            if time_s < best_s:
                best_s, best, best_reached = time_s, x.reshape(knots, ACTIONS).copy(), got_there
        cma.tell(told)
    rollouts = 1 + search.generations * search.population
    return CourseHeadroom(seed, pursuit_s, best_s, reached, best_reached, rollouts, best)


def headroom_report(courses: list[dict], env_id: str, family: str, search: Search, elapsed: float) -> str:
    """The markdown report of ``train/waypoint_headroom.py``: per course the pursuit's time and the
    searched one's, then the mean gain over the courses both finished (a course the pursuit did not
    finish is named apart, never averaged), and the gain an interval of the suite's width needs.

    ``courses``: per course, ``{"found": CourseHeadroom, "episodes": {"pursuit": Episode,
    "optimized": Episode}}`` (the suite's episodes of both controllers on that course's seed).
    """
    found = [c["found"] for c in courses]
    lines: list[str] = []
    line = lines.append
    line(
        f"{len(courses)} courses of {env_id}, family `{family}` (seeds {FIRST_SEED}..), in "
        f"{elapsed:.0f} s. On each, CMA-ES ({search.generations} generations of {search.population} rollouts, "
        f"initial step {search.sigma:g}) chose an open-loop correction of the tuned pursuit's speed, yaw rate "
        f"and height, knots every {search.knot_seconds:g} s, for the shortest time to the last waypoint.\n"
    )
    line(
        "| seed | pursuit (s) | optimized for the course (s) | ratio | suite's time to goal: pursuit / optimized (s) |"
    )
    line("|---|---|---|---|---|")
    for course, result in zip(found, courses):
        times = [result["episodes"][n].metrics["time_to_goal_s"] for n in ("pursuit", "optimized")]
        line(
            f"| {course.seed} | {_time(course.pursuit_s, course.pursuit_reached)} | "
            f"{_time(course.optimized_s, course.optimized_reached)} | {course.ratio:.3f} | "
            f"{times[0]:.2f} / {times[1]:.2f} |"
        )
    ratios = np.array([c.ratio for c in found if not np.isnan(c.ratio)])
    pursuit, optimized = (
        summarize([r["episodes"][name].metrics["time_to_goal_s"] for r in courses], "time_to_goal_s")
        for name in ("pursuit", "optimized")
    )
    half = (pursuit["high"] - pursuit["low"]) / 2
    if len(ratios):
        line(
            f"\nOptimized for its course, the pursuit is {100 * (1 - ratios.mean()):.1f} % faster on average "
            f"(from {100 * (1 - ratios.max()):.1f} to {100 * (1 - ratios.min()):.1f} %) over the {len(ratios)} "
            "courses both finished."
        )
    for course in found:
        if not course.pursuit_reached:
            line(
                f"The pursuit did not finish course {course.seed}; optimized for that course, it finished in "
                f"{course.optimized_s:.3f} s."
                if course.optimized_reached
                else f"The pursuit did not finish course {course.seed}, nor did any correction found for it."
            )
    line(
        f"Time to goal by the suite's count of steps, over the courses each finished: pursuit {pursuit['mean']:.2f} "
        f"[{pursuit['low']:.2f}, {pursuit['high']:.2f}] s, optimized {optimized['mean']:.2f} "
        f"[{optimized['low']:.2f}, {optimized['high']:.2f}] s."
    )
    line(
        f"With {pursuit['n']} episodes the pursuit's 95 % interval is ±{half:.2f} s: an interval of the "
        f"same width that does not overlap it needs a mean {2 * half:.2f} s "
        f"({100 * 2 * half / pursuit['mean']:.1f} %) below the pursuit's."
    )
    return "\n".join(lines)


def _time(seconds: float, reached: bool) -> str:
    return f"{seconds:.3f}" if reached else "did not finish"
