# Tune a command task's reference controller (the classical controller learned policies are judged against).
"""Tune the reference controller's gains on a command task's training distribution, with Optuna.

    python train/tune_controllers.py [--env-id XGO/RiderBalance-v1] [--trials 64] [--episodes 16]
        [--workers 2] [--report docs/results/tune_balance.md]

The controller is :class:`~xgo_gym.evaluation.controllers.TrackingController`, the gains tuned
are the task's (:data:`TUNED`: a position hold for balance, feed-forward and PI for velocity).
Objective (:data:`OBJECTIVE`): what the task's deployment verdict asks a policy to beat the
reference on, over ``--episodes`` episodes of each family where it asks it (balance: the drift at
the end of the suite's pushes and slopes families, m; velocity: the speed error's RMS over the
training distribution, plus the yaw rate's, each in units of its tracking reward's sigma), mean,
plus one for every fall. The episodes' seeds are
0.., apart from the suite's 1000.. and the training evaluation's 10001..: the suite's own
episodes stay held out. Optuna's TPE sampler
(seeded) proposes the gains, ``--workers`` trials at a time.

Then, on held-out episodes, it compares the best gains with the task file's current
``[reference]``, with neutral set-points and (balance) with a plain PD hold of 1 /s and 0.3 on the
speed: the return on seeds 2000.., and the suite's drift under pushes (velocity: the speed error
on flat ground) on its own seeds. Prints
the gains to put in the task file's ``[reference]``.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from concurrent.futures import ProcessPoolExecutor

import gymnasium as gym
import numpy as np

from xgo_gym.envs.tasks import TRACKING_GAIN_BOUNDS, TrackingGains
from xgo_gym.evaluation.controllers import TrackingController, neutral_action
from xgo_gym.evaluation.statistics import paired_difference
from xgo_gym.evaluation.suite import EPISODE_STEPS, FIRST_SEED, family_env, run_episode
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.sim import FIRMWARES

#: The gains tuned on each task (the others keep their defaults: feed-forward of the command).
TUNED: dict[str, tuple[str, ...]] = {
    "XGO/RiderBalance-v1": ("position_kp", "speed_kp", "speed_ki"),
    "XGO/RiderVelocity-v1": ("feedforward", "speed_kp", "speed_ki", "position_kp", "yaw_feedforward"),
}
#: What each task's gains minimize: suite metrics, on the families they are measured on (None:
#: the training distribution), plus one per fall (:func:`objective`). A metric a tracking reward
#: scores (:data:`TOLERANCE_OF`) counts in units of that reward's sigma, so that speed and yaw rate
#: weigh as the task weighs them: counting the speed alone, the velocity task's tuning dropped the
#: yaw feed-forward (the stock robot streams no gyroscope, so feed-forward is all its yaw has).
OBJECTIVE: dict[str, tuple[tuple[str, ...], tuple[str | None, ...]]] = {
    "XGO/RiderBalance-v1": (("drift_m",), ("pushes", "slopes")),
    "XGO/RiderVelocity-v1": (("speed_rmse", "yaw_rate_rmse"), (None,)),
}
#: The reward term whose sigma is a metric's unit in the objective.
TOLERANCE_OF = {"speed_rmse": "track_speed", "yaw_rate_rmse": "track_yaw_rate"}
#: The plain PD position hold a newcomer writes in ten lines (kp 1 /s, kd 0.3 on the speed estimate).
PD_HOLD = TrackingGains(position_kp=1.0, speed_kp=0.3)
#: The held-out episodes: their seeds, apart from training (0..) and the suite (1000..).
HELD_OUT_SEED = 2000


def returns(
    env_id: str, gains: TrackingGains | None, seeds, env=None, env_kwargs: dict | None = None
) -> list[float]:
    """Episode returns of the controller with ``gains`` (``None``: neutral set-points) on ``env``
    (default: the task's training distribution, made with ``env_kwargs``), one per seed."""
    env = env or gym.make(env_id, **(env_kwargs or {}))
    act = neutral_action if gains is None else TrackingController(env, gains)
    return [run_episode(env, act, seed, "training").episode_return for seed in seeds]


@functools.cache  # every trial asks; reading the task file's sigmas through an env once a process is enough
def metric_scales(env_id: str) -> dict[str, float]:
    """Each :data:`OBJECTIVE` metric's unit: the sigma of the task's reward that scores it, else 1."""
    rewards = {term.name: term for term in gym.make(env_id).unwrapped.task.rewards}
    metrics, _ = OBJECTIVE[env_id]
    return {
        m: rewards[TOLERANCE_OF[m]].params["sigma"] if TOLERANCE_OF.get(m) in rewards else 1.0
        for m in metrics
    }


def objective(env_id: str, gains: TrackingGains, seeds, env_kwargs: dict | None = None) -> float:
    """The task's :data:`OBJECTIVE` metrics of the controller (each in its :func:`metric_scales`
    unit), summed and averaged over the episodes ``seeds`` of each of its families, plus the
    fraction of them that fell (lower is better)."""
    metrics, families = OBJECTIVE[env_id]
    scales = metric_scales(env_id)
    values = []
    for family in families:
        env = (
            gym.make(env_id, **(env_kwargs or {}))
            if family is None
            else family_env(env_id, family, EPISODE_STEPS, env_kwargs)
        )
        act = TrackingController(env, gains)
        for seed in seeds:
            episode = run_episode(env, act, seed, family or "training")
            values.append(sum(episode.metrics[m] / scales[m] for m in metrics) + episode.metrics["fell"])
        env.close()
    return float(np.mean(values))


def _trial(job: tuple[str, dict[str, float], range, dict]) -> float:
    env_id, gains, seeds, env_kwargs = job
    return objective(env_id, TrackingGains(**gains), seeds, env_kwargs)


#: The suite's family and metric each task's held-out comparison reports besides the return.
SUITE_CHECK = {
    "XGO/RiderBalance-v1": ("pushes", "drift_m"),
    "XGO/RiderVelocity-v1": ("nominal", "speed_rmse"),
}


def suite_metric(
    env_id: str, gains: TrackingGains | None, episodes: int, env_kwargs: dict | None = None
) -> list[float]:
    """The task's :data:`SUITE_CHECK` metric of the controller on the suite's episodes of that family."""
    family, metric = SUITE_CHECK[env_id]
    env = family_env(env_id, family, EPISODE_STEPS, env_kwargs)
    act = neutral_action if gains is None else TrackingController(env, gains)
    return [run_episode(env, act, FIRST_SEED + i, family).metrics[metric] for i in range(episodes)]


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="XGO/RiderBalance-v1", choices=sorted(TUNED))
    parser.add_argument("--trials", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=16, help="episodes per family and trial")
    parser.add_argument("--held-out", type=int, default=20, help="held-out episodes of the final comparison")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--seed", type=int, default=0, help="the sampler's seed")
    parser.add_argument(
        "--firmware",
        default=None,
        choices=FIRMWARES,
        help="the virtual Rider's firmware (default: the env's)",
    )
    add_report_argument(parser)
    args = parser.parse_args(argv)
    for name in ("trials", "episodes", "held_out", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    import optuna
    from tqdm import tqdm

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    tuned = TUNED[args.env_id]
    env_kwargs = {} if args.firmware is None else {"firmware": args.firmware}
    current = gym.make(args.env_id).unwrapped.task.reference
    sampler = optuna.samplers.TPESampler(seed=args.seed, n_startup_trials=min(12, args.trials))
    study = optuna.create_study(direction="minimize", sampler=sampler)
    # The task file's gains are the first trial: tuning starts from what is there.
    study.enqueue_trial({name: getattr(current, name) for name in tuned})
    seeds = range(args.episodes)
    started = time.perf_counter()
    with (
        ProcessPoolExecutor(args.workers) as pool,
        tqdm(total=args.trials, desc="trials", unit="trial") as bar,
    ):
        while len(study.trials) < args.trials:
            batch = [study.ask() for _ in range(min(args.workers, args.trials - len(study.trials)))]
            points = [
                {name: trial.suggest_float(name, *TRACKING_GAIN_BOUNDS[name]) for name in tuned}
                for trial in batch
            ]
            jobs = [(args.env_id, p, seeds, env_kwargs) for p in points]
            for trial, value in zip(batch, pool.map(_trial, jobs)):
                study.tell(trial, value)
                bar.update()
    tuning_s = time.perf_counter() - started
    best = TrackingGains(**{**current.as_dict(), **study.best_params})
    held_out = range(HELD_OUT_SEED, HELD_OUT_SEED + args.held_out)
    rows = {"tuned": best, "task file": current, "neutral": None}
    if args.env_id == "XGO/RiderBalance-v1":
        rows["PD hold (1 /s, 0.3)"] = PD_HOLD
    with ProcessPoolExecutor(args.workers) as pool:
        held = dict(
            zip(
                rows,
                pool.map(
                    returns,
                    [args.env_id] * len(rows),
                    rows.values(),
                    [held_out] * len(rows),
                    [None] * len(rows),
                    [env_kwargs] * len(rows),
                ),  # fmt: skip
            )
        )
        checked = dict(
            zip(
                rows,
                pool.map(
                    suite_metric,
                    [args.env_id] * len(rows),
                    rows.values(),
                    [args.held_out] * len(rows),
                    [env_kwargs] * len(rows),
                ),  # fmt: skip
            )
        )
    ranked = sorted(study.trials, key=lambda t: t.value)
    metrics, families = OBJECTIVE[args.env_id]
    scales = metric_scales(args.env_id)
    counted = " plus ".join(m if scales[m] == 1.0 else f"{m} / {scales[m]:g}" for m in metrics)
    with recorded_output(args.report, f"Tuning the reference controller of {args.env_id}", markdown=True):
        print(
            f"{args.trials} Optuna trials (TPE, seed {args.seed}) x {args.episodes} episodes of {args.env_id} "
            + (f"on the {args.firmware} firmware " if args.firmware else "")
            + f"(seeds 0..{args.episodes - 1}) in {tuning_s:.0f} s. Objective: the mean {counted} on "
            + " and ".join(f or "the training distribution" for f in families)
            + " plus the fraction of falls (lower is better). Tuned: "
            + ", ".join(tuned)
            + ".\n"
        )
        print("| rank | " + " | ".join(tuned) + " | objective |")
        print("|---|" + "---|" * (len(tuned) + 1))
        for rank, trial in enumerate(ranked[:8], 1):
            cells = " | ".join(f"{trial.params[n]:.3g}" for n in tuned)
            print(f"| {rank} | {cells} | {trial.value:.4f} |")
        family, metric = SUITE_CHECK[args.env_id]
        print(
            f"\nHeld out: the return on {args.held_out} training-distribution episodes (seeds {held_out.start}.."
            f"{held_out.stop - 1}), mean [95 % interval], and the suite's {metric} on its {family} family "
            f"({args.held_out} episodes of {EPISODE_STEPS} steps, seeds {FIRST_SEED}..); the last column pairs "
            "each row with the tuned gains episode by episode (row minus tuned).\n"
        )
        print(f"| controller | gains | return | {family} {metric} | {metric} minus tuned's |")
        print("|---|---|---|---|---|")
        for name, gains in rows.items():
            r = np.array(held[name])
            half = 1.96 * r.std(ddof=1) / np.sqrt(len(r)) if len(r) > 1 else float("nan")
            d = paired_difference(checked[name], checked["tuned"])
            dm = np.mean(checked[name])
            text = (
                "neutral set-points"
                if gains is None
                else ", ".join(f"{n} {getattr(gains, n):.3g}" for n in tuned)
            )
            paired = "—" if name == "tuned" else f"{d['mean']:+.4f} [{d['low']:+.4f}, {d['high']:+.4f}]"
            print(
                f"| {name} | {text} | {r.mean():.1f} [{r.mean() - half:.1f}, {r.mean() + half:.1f}] | {dm:.4f} | {paired} |"
            )
        print("\nFor the task file's [reference]:\n\n```toml\n[reference]")
        print("\n".join(f"{n} = {getattr(best, n):.3g}" for n in tuned))
        print("```")
    return best.as_dict()


if __name__ == "__main__":
    main()
