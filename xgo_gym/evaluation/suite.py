"""The evaluation suite: seeded, versioned scenario families, reference controllers, physical metrics.

Every policy meets the same episodes: episode ``i`` of a family uses seed ``seed + i`` for all of
them, so the comparison is paired. Metrics, per episode:

* ``fell``: the episode ended in a fall (fall rate with a Wilson 95 % interval);
* ``tilt_rms_deg``: RMS of the body tilt, sqrt(mean(pitch^2 + roll^2)), degrees;
* ``drift_m``: distance from the starting point at the end, by odometer, m;
* ``speed_rmse``: forward-speed tracking error against the command, m/s;
* ``yaw_rate_rmse``: yaw-rate tracking error, rad/s;
* ``settle_time_s``: after each push, time until |pitch| < 2 deg for 0.25 s (pushes family).

A waypoint task (``XGO/RiderWaypoints-v1``) is judged by its course, on its own families
(:func:`families_of`: ``nominal``, ``waypoints`` -- the training distribution's slopes, payload,
latency and pushes at once -- and ``rough`` ground), over the task's full episode:

* ``success``: the last waypoint was reached (success rate with a Wilson 95 % interval);
* ``time_to_goal_s``: time to reach it, successful episodes only;
* ``path_length_ratio``: distance rolled over the course's length, successful episodes only;
* ``max_tilt_deg``: the largest tilt of the episode, degrees.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from xgo_gym.envs import WAYPOINTS_ENTRY_POINT
from xgo_gym.evaluation.controllers import TrackingController, neutral_action
from xgo_gym.evaluation.pursuit import PursuitGains, pursuit_action
from xgo_gym.evaluation.statistics import summarize

#: Scenario families, versioned: change a family, bump the version.
SUITE_VERSION = "v2"
FAMILIES: dict[str, dict] = {
    "nominal": {},
    "pushes": {"push_probability": 0.02, "push_impulse": [0.15, 0.35]},
    "payload": {"payload_mass": [0.10, 0.15]},
    "slopes": {"slope_deg": [-6.0, 6.0]},
    "latency": {"latency": [0.03, 0.05]},
    "waypoints": {
        "slope_deg": [-4.0, 4.0],
        "payload_mass": [0.0, 0.10],
        "latency": [0.0, 0.04],
        "push_probability": 0.005,
        "push_impulse": [0.05, 0.15],
    },
    "rough": {},
    # The hard corner of the balance task's training ranges at once, where a fixed-gain controller
    # should be weakest: slow, weak, late drive and firmware, heavy payload, pushes and slopes.
    # Not in the default families: asked for by name (evaluate.py --families extreme).
    "extreme": {
        "payload_mass": [0.12, 0.15],
        "motor_strength_scale": [0.8, 0.85],
        "gain_scale": [0.8, 0.85],
        "latency": [0.035, 0.04],
        "drive_dead_time": [0.006, 0.007],
        "drive_lag": [0.010, 0.0115],
        "imu_delay": [0.005, 0.006],
        "dead_zone": [35.0, 45.0],
        "wheel_friction": [0.010, 0.012],
        "slope_deg": [-6.0, 6.0],
        "push_probability": 0.01,
        "push_impulse": [0.05, 0.25],
    },
}
#: Families on another scene than the task's.
FAMILY_SCENES = {"rough": "rough"}
#: The families a command task is evaluated on (a waypoint task: :data:`WAYPOINT_FAMILIES`).
COMMAND_FAMILIES = ("nominal", "pushes", "payload", "slopes", "latency")
WAYPOINT_FAMILIES = ("nominal", "waypoints", "rough")
METRICS = (
    "fell",
    "tilt_rms_deg",
    "drift_m",
    "speed_rmse",
    "yaw_rate_rmse",
    "settle_time_s",
    "success",
    "time_to_goal_s",
    "path_length_ratio",
    "max_tilt_deg",
)
LOWER_IS_BETTER = set(METRICS) - {"success"}
#: What a command task and a waypoint task are measured by.
COMMAND_METRICS = METRICS[:6]
WAYPOINT_METRICS = (
    "success",
    "time_to_goal_s",
    "path_length_ratio",
    "fell",
    "max_tilt_deg",
    "tilt_rms_deg",
    "settle_time_s",
)
PERIOD = 0.02
#: An evaluation episode's length (10 s) and the seed of its first episode, unless told otherwise.
EPISODE_STEPS = 500
FIRST_SEED = 1000

Policy = Callable[[np.ndarray], np.ndarray]
#: The scripted rows of an evaluation, by name: "do nothing", and the task's tuned reference
#: controller (``None``: built for each env by :func:`reference_policy`).
SCRIPTED_POLICIES: dict[str, Policy | None] = {"neutral": neutral_action, "reference": None}


def is_waypoint_task(env_id: str) -> bool:
    """Whether ``env_id`` is a waypoint task (its task file has a ``[waypoints]`` table)."""
    return gym.spec(env_id).entry_point == WAYPOINTS_ENTRY_POINT


def families_of(env_id: str) -> tuple[str, ...]:
    """The families ``env_id`` is evaluated on unless told otherwise."""
    return WAYPOINT_FAMILIES if is_waypoint_task(env_id) else COMMAND_FAMILIES


def metrics_of(env_id: str) -> tuple[str, ...]:
    """The metrics ``env_id``'s evaluation summarizes."""
    return WAYPOINT_METRICS if is_waypoint_task(env_id) else COMMAND_METRICS


def episode_steps(env_id: str) -> int:
    """An evaluation episode's length for ``env_id``: :data:`EPISODE_STEPS`, or a waypoint task's
    whole episode (the time to reach the goal is what is measured)."""
    spec = gym.spec(env_id)
    return spec.max_episode_steps if is_waypoint_task(env_id) else EPISODE_STEPS


def reference_policy(env: gym.Env) -> Policy:
    """The task's tuned classical controller, the reference a learned policy is judged against: the
    tracking controller with the task's ``[reference]`` gains (a PID position hold on balance,
    feed-forward and PI on velocity: :mod:`.controllers`), or pure pursuit with a waypoint task's
    tuned gains (:mod:`.pursuit`). Stateful: :func:`run_episode` resets it at each episode."""
    unwrapped = env.unwrapped
    if unwrapped.task.waypoints is not None:
        return pursuit_policy(env, PursuitGains(**unwrapped.task.waypoints.pursuit))
    return TrackingController(env)


def pass_through_policy(env: gym.Env) -> Policy:
    """The command passed straight through as set-points (neutral on the balance task): what a
    hardware evaluation without a policy sends, since it needs nothing but the command."""
    unwrapped = env.unwrapped
    if unwrapped.task.waypoints is not None:
        return reference_policy(env)
    return TrackingController.pass_through(env)


def pursuit_policy(env: gym.Env, gains: PursuitGains) -> Policy:
    """Pure pursuit (:func:`~.pursuit.pursuit_action`) of the waypoints ``env`` observes."""
    unwrapped = env.unwrapped
    waypoints = unwrapped.observation_structure["waypoints"]
    spec = unwrapped.task.action

    def act(obs: np.ndarray) -> np.ndarray:
        return pursuit_action(obs[waypoints].reshape(2, 2), gains, spec.max_speed, spec.max_yaw_rate)

    return act


@dataclass
class Episode:
    """One episode's time series and metrics."""

    family: str
    seed: int
    metrics: dict[str, float]
    series: dict[str, list[float]]
    end_reason: str = "time limit"
    episode_return: float = math.nan
    """The sum of the task's rewards over the episode (what a learner maximizes)."""
    course: list[list[float]] | None = None
    """A waypoint task's course (odometry frame, m); its ``series`` then has ``x`` and ``y``."""
    period: float = PERIOD
    """The step period of the env it ran on, s (the stock stream's 1/47 s, the documented 20 ms)."""


def run_episode(
    env: gym.Env, policy: Policy, seed: int, family: str, before_step=None, on_step=None, on_reset=None
) -> Episode:
    """Roll one episode; compute its physical metrics.

    ``on_reset(obs)`` runs after the reset, ``before_step()`` before each step and
    ``on_step(obs, action, reward, info)`` after it (the hardware loop kicks its watchdog and
    records there).
    """
    obs, reset_info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(obs)
    if hasattr(policy, "reset"):  # a stateful controller starts its episode
        policy.reset()
    series = {
        k: [] for k in ("pitch", "roll", "odometer", "speed", "command_speed", "yaw_rate", "command_yaw_rate")
    }
    course = reset_info.get("course")
    if course is not None:
        series["x"], series["y"] = [], []
    pushes: list[int] = []
    fell = False
    step = 0
    total = 0.0
    while True:
        if before_step is not None:
            before_step()
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if on_step is not None:
            on_step(obs, info["applied_action"], reward, info)
        series["pitch"].append(float(info["pitch"]))
        series["roll"].append(float(info["roll"]))
        series["odometer"].append(float(info["odometer"]))
        series["speed"].append(float(info["speed"]))
        series["command_speed"].append(float(info["command"][0]))
        series["yaw_rate"].append(float(info["yaw_rate"]))
        series["command_yaw_rate"].append(float(info["command"][1]))
        if course is not None:
            series["x"].append(float(info["odometry_pose"][0]))
            series["y"].append(float(info["odometry_pose"][1]))
        if "push_impulse" in info:
            pushes.append(step)
        step += 1
        if terminated or truncated:
            fell = bool(terminated)
            break
    pitch, roll = np.array(series["pitch"]), np.array(series["roll"])
    metrics = {
        "fell": float(fell and info.get("end_reason") in ("fallen", "tilt limit")),
        "tilt_rms_deg": math.degrees(math.sqrt(float(np.mean(pitch**2 + roll**2)))),
        "drift_m": abs(series["odometer"][-1]),
        "speed_rmse": float(np.sqrt(np.mean((np.array(series["speed"]) - series["command_speed"]) ** 2))),
        "yaw_rate_rmse": float(
            np.sqrt(np.mean((np.array(series["yaw_rate"]) - series["command_yaw_rate"]) ** 2))
        ),
        "settle_time_s": settle_time(pitch, pushes, period=env.unwrapped.dt),
        **_course_metrics(info, step * env.unwrapped.dt, pitch, roll, course is not None),
    }
    return Episode(
        family,
        seed,
        metrics,
        series,
        info.get("end_reason", "time limit"),
        total,
        None if course is None else np.asarray(course).tolist(),
        env.unwrapped.dt,
    )


def _course_metrics(info: dict, seconds: float, pitch: np.ndarray, roll: np.ndarray, on_course: bool) -> dict:
    """The waypoint metrics of an episode (NaN for a command task)."""
    if not on_course:
        return {m: math.nan for m in ("success", "time_to_goal_s", "path_length_ratio", "max_tilt_deg")}
    success = bool(info["goal_reached"])
    return {
        "success": float(success),
        "time_to_goal_s": seconds if success else math.nan,
        "path_length_ratio": info["path_length"] / info["course_length"] if success else math.nan,
        "max_tilt_deg": math.degrees(float(np.max(np.maximum(np.abs(pitch), np.abs(roll))))),
    }


def settle_time(
    pitch: np.ndarray,
    pushes: list[int],
    threshold: float = math.radians(2.0),
    hold: int = 12,
    period: float = PERIOD,
) -> float:
    """Mean time from each push until |pitch| stays under ``threshold`` for ``hold`` steps of
    ``period`` s; NaN without pushes."""
    times = []
    calm = np.abs(pitch) < threshold
    for start in pushes:
        for i in range(start, len(pitch) - hold + 1):
            if calm[i : i + hold].all():
                times.append((i - start) * period)
                break
        else:
            times.append((len(pitch) - start) * period)  # never settled before the end
    return float(np.mean(times)) if times else float("nan")


def family_env(env_id: str, family: str, steps: int, env_kwargs: dict | None = None, **rendering) -> gym.Env:
    """The environment of one scenario family: nominal physics plus the family's randomization,
    episodes of ``steps`` (``rendering``: ``render_mode``, ``width``, ``height``)."""
    options = dict(env_kwargs or {})
    if family in FAMILY_SCENES:
        options["scene"] = FAMILY_SCENES[family]
    return gym.make(
        env_id,
        randomize=False,
        randomization=FAMILIES[family],
        max_episode_steps=steps,
        **rendering,
        **options,
    )


def telemetry_logger(env: gym.Env, telemetry, image_every: int = 10):
    """An ``on_step`` for :func:`run_episode` that logs each step to ``telemetry``: the feedback,
    the set-points sent, staleness and the link's counters; in simulation also the chassis pose and,
    every ``image_every`` steps of an env that renders, the camera image."""
    unwrapped = env.unwrapped
    renders = env.render_mode == "rgb_array"
    steps = [0]

    def on_step(obs, action, reward, info) -> None:
        t = info.get("sim_time", unwrapped.rider.latest_feedback_time)
        t = float(t) if t is not None else steps[0] * PERIOD
        telemetry.log_step(
            t, unwrapped.rider.latest_feedback, info["setpoints"], info["stale"], info.get("link")
        )
        if "sim_time" in info:  # simulation (a real robot has no pose and no camera)
            physics = unwrapped.physics
            telemetry.log_pose(t, physics.position(), physics.quaternion())
            if renders and steps[0] % image_every == 0:
                telemetry.log_image(t, env.render())
        steps[0] += 1

    return on_step


def evaluate(
    env_id: str,
    policies: dict[str, Policy | None],
    episodes: int = 20,
    steps: int | None = None,
    seed: int = FIRST_SEED,
    families=None,
    env_kwargs: dict | None = None,
    telemetry=None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run every policy on every family; returns summaries and episodes.

    ``steps`` defaults to :func:`episode_steps`, ``families`` to :func:`families_of`.
    ``env_kwargs`` are the policies' environment options (observation set, robot profile).
    ``telemetry`` (a :class:`~xgo_gym.telemetry.Telemetry`) records every episode under
    ``<family>/<policy>/seed_<seed>/``, with the robot's pose and the camera image.
    ``workers`` processes evaluate the (family, policy) pairs side by side (default: one per
    core; 1 evaluates here, and so does any run with telemetry or a policy that does not pickle).
    Every episode is seeded by its own number, so the results are the same either way.
    ``progress`` is called with a line as each (family, policy) pair is done.
    """
    steps = steps or episode_steps(env_id)
    families = tuple(families or families_of(env_id))
    results: dict = {
        "suite": SUITE_VERSION,
        "env_id": env_id,
        "episodes": episodes,
        "steps": steps,
        "seed": seed,
    }
    pairs = [(family, name) for family in families for name in policies]
    done = 0

    def finished(family: str, name: str) -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(f"evaluated {family} / {name} ({done} of {len(pairs)} pairs, {episodes} episodes each)")

    workers = min(len(pairs), os.cpu_count() or 1) if workers is None else workers
    shipped = _shippable(policies) if telemetry is None and workers > 1 and len(pairs) > 1 else None
    if shipped is not None:
        runs = _evaluate_in_processes(
            env_id, shipped, pairs, episodes, steps, seed, env_kwargs, workers, finished
        )
    else:
        runs = _evaluate_here(
            env_id, policies, families, episodes, steps, seed, env_kwargs, telemetry, finished
        )
    results["summary"] = {}
    results["episodes_detail"] = {}
    for family, name in pairs:
        results["summary"].setdefault(family, {})[name] = {
            metric: summarize([r.metrics[metric] for r in runs[family, name]], metric)
            for metric in metrics_of(env_id)
        }
        results["episodes_detail"].setdefault(family, {})[name] = runs[family, name]
    return results


def _evaluate_here(
    env_id, policies, families, episodes, steps, seed, env_kwargs, telemetry, finished
) -> dict:
    """(family, policy name) -> episodes, one family's env at a time, in this process."""
    runs = {}
    for family in families:
        rendering = {"render_mode": "rgb_array", "width": 160, "height": 120} if telemetry is not None else {}
        env = family_env(env_id, family, steps, env_kwargs, **rendering)
        for name, policy in policies.items():
            runs[family, name] = _pair_episodes(env, family, name, policy, episodes, seed, telemetry)
            finished(family, name)
        env.close()
    return runs


def _pair_episodes(env, family, name, policy, episodes, seed, telemetry=None) -> list[Episode]:
    """One policy's episodes on one family's ``env`` (``policy`` ``None``: the task's reference)."""
    act = policy or reference_policy(env)
    runs = []
    for i in range(episodes):
        on_step = None
        if telemetry is not None:
            telemetry.start_episode(f"{family}/{name}/seed_{seed + i}")
            on_step = telemetry_logger(env, telemetry)
        runs.append(run_episode(env, act, seed + i, family, on_step=on_step))
    return runs


def _shippable(policies: dict[str, Policy | None]) -> dict[str, bytes] | None:
    """The policies as cloudpickle bytes for worker processes, or ``None`` if one will not go."""
    import cloudpickle

    try:
        return {name: cloudpickle.dumps(policy) for name, policy in policies.items()}
    except Exception:  # a policy holding a lock, a live port, ...: evaluated here instead
        return None


@functools.lru_cache(maxsize=8)
def _unpickled(policy_bytes: bytes) -> Policy | None:
    """A shipped policy, unpickled once per worker process (a run's policy loads its model then)."""
    import pickle

    try:  # one torch thread per worker: the workers run side by side
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    return pickle.loads(policy_bytes)


def _evaluate_pair(env_id, family, name, policy_bytes, episodes, steps, seed, env_kwargs) -> list[Episode]:
    """One (family, policy) pair's episodes, in a worker process."""
    env = family_env(env_id, family, steps, env_kwargs)
    try:
        return _pair_episodes(env, family, name, _unpickled(policy_bytes), episodes, seed)
    finally:
        env.close()


def _evaluate_in_processes(
    env_id, shipped, pairs, episodes, steps, seed, env_kwargs, workers, finished
) -> dict:
    """(family, policy name) -> episodes, the pairs spread over ``workers`` processes."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from xgo_gym.envs.workers import process_context

    with ProcessPoolExecutor(max_workers=workers, mp_context=process_context()) as pool:
        futures = {
            (family, name): pool.submit(
                _evaluate_pair, env_id, family, name, shipped[name], episodes, steps, seed, env_kwargs
            )
            for family, name in pairs
        }
        pair_of = {future: pair for pair, future in futures.items()}
        for future in as_completed(pair_of):
            finished(*pair_of[future])
        return {pair: future.result() for pair, future in futures.items()}
