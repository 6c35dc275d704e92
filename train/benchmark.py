# The benchmark table: learning algorithms against each task's tuned reference controller.
"""Train every algorithm on every task for several seeds, and score them against the tasks'
reference controllers, with rliable's aggregates and stratified-bootstrap intervals.

    python train/benchmark.py [--algos ppo sac td3] [--env-ids ...] [--seeds 5] [--timesteps 15000]
        [--episodes 10] [--workers 2] [--runs-dir runs/benchmark] [--plots docs/results]
        [--report docs/results/benchmark.md]

Each run trains with its algorithm's hyperparameter file (``train/hyperparams/<algo>.yml``, the
budget set to ``--timesteps``; its envs in one process, SB3's ``DummyVecEnv``), then plays ``--episodes`` episodes of the task's training
distribution (seeds 3000.., apart from training, tuning, validation and the suite), as do the
neutral set-points and the task's reference controller (``[reference]``, or a waypoint task's
pursuit: :func:`~xgo_gym.evaluation.suite.reference_policy`) on the same episodes. A run's score
is its mean episode return, normalized so that neutral is 0 and the reference 1. Aggregates over
tasks and seeds (:mod:`xgo_gym.evaluation.aggregates`): the interquartile mean, the mean, the
optimality gap (the shortfall below the reference) and the probability of improving on the
reference. Learning curves (training episodes' return, normalized alike) are drawn against env
steps and against wall-clock time. Runs already in ``--runs-dir`` with a final model are
evaluated again, not retrained, so an interrupted benchmark continues.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import gymnasium as gym
import numpy as np

from xgo_gym.evaluation.aggregates import (
    interquartile_mean,
    normalized_score,
    optimality_gap,
    probability_of_improvement,
    stratified_bootstrap,
)
from xgo_gym.evaluation.suite import SCRIPTED_POLICIES, reference_policy, run_episode
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.runs import algorithms, load_run_policy
from xgo_gym.training import TrainSettings, load_hyperparams, train

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
ENV_IDS = ("XGO/RiderBalance-v1", "XGO/RiderVelocity-v1", "XGO/RiderWaypoints-v1")
#: The evaluation episodes' first seed: apart from training (0.., +10000), tuning (0.., 2000..) and the suite (1000..).
EVALUATION_SEED = 3000


def episode_returns(env_id: str, name: str, run_dir: str | None, episodes: int) -> list[float]:
    """The returns of a run's policy (or of the scripted ``name``) on the evaluation episodes."""
    env = gym.make(env_id)
    if run_dir is not None:
        policy = load_run_policy(Path(run_dir))
    else:
        policy = SCRIPTED_POLICIES[name] or reference_policy(env)
    seeds = range(EVALUATION_SEED, EVALUATION_SEED + episodes)
    out = [run_episode(env, policy, seed, "evaluation").episode_return for seed in seeds]
    env.close()
    return out


def train_and_evaluate(job: tuple) -> dict:
    """One run: trained (unless its folder has a final model), then evaluated."""
    env_id, algo, seed, timesteps, episodes, runs_dir = job
    name = f"{env_id.split('/')[-1]}__{algo}__{seed}"
    run_dir = Path(runs_dir) / name
    timing = run_dir / "benchmark_train_s.json"  # the training's wall time, for a rerun that reuses the run
    started = time.perf_counter()
    if not (run_dir / "final_model.zip").exists():
        settings = TrainSettings(
            env_id=env_id,
            algo=algo,
            seed=seed,
            total_timesteps=timesteps,
            runs_dir=runs_dir,
            run_name=name,
            eval_freq=10**12,  # the benchmark evaluates at the end, on its own episodes
            checkpoint_freq=10**12,
            progress_bar=False,
            vec_env="dummy",  # one process and core per run: --workers runs share the machine
        )
        hyperparams = load_hyperparams(HYPERPARAMS_DIR / f"{algo}.yml", env_id)
        train(settings, hyperparams)
        timing.write_text(json.dumps(time.perf_counter() - started))
    trained = json.loads(timing.read_text()) if timing.exists() else float("nan")
    returns = episode_returns(env_id, name, str(run_dir), episodes)
    return {
        "env_id": env_id,
        "algo": algo,
        "seed": seed,
        "run_dir": str(run_dir),
        "train_s": trained,
        "returns": returns,
        "curve": learning_curve(run_dir),
    }


def learning_curve(run_dir: Path) -> list[tuple[float, float, float]]:
    """(env steps, wall-clock s, mean training-episode return) at each of the run's log lines."""
    progress = run_dir / "tb" / "progress.csv"
    if not progress.exists():
        return []
    rows = [r for r in csv.DictReader(progress.open()) if r.get("rollout/ep_rew_mean")]
    return [
        (float(r["time/total_timesteps"]), float(r["time/time_elapsed"]), float(r["rollout/ep_rew_mean"]))
        for r in rows
    ]


def _scripted(job: tuple) -> tuple[str, str, list[float]]:
    env_id, name, episodes = job
    return env_id, name, episode_returns(env_id, name, None, episodes)


def score_table(runs: list[dict], scripted: dict, env_ids, algos, seeds) -> dict[str, np.ndarray]:
    """Each algorithm's normalized scores, ``(seeds, tasks)``."""
    by_key = {(r["env_id"], r["algo"], r["seed"]): float(np.mean(r["returns"])) for r in runs}
    table = {}
    for algo in algos:
        table[algo] = np.array(
            [
                [
                    normalized_score(
                        by_key[(e, algo, s)],
                        np.mean(scripted[e]["neutral"]),
                        np.mean(scripted[e]["reference"]),
                    )
                    for e in env_ids
                ]
                for s in seeds
            ]
        )
    return table


def plot_curves(runs, scripted, env_ids, algos, out: Path) -> list[Path]:
    """Normalized training return against env steps and against wall-clock time, one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for axis, label in ((0, "environment steps"), (1, "wall-clock time (s)")):
        fig, panels = plt.subplots(1, len(env_ids), figsize=(4.2 * len(env_ids), 3.4), squeeze=False)
        for panel, env_id in zip(panels[0], env_ids):
            neutral, reference = np.mean(scripted[env_id]["neutral"]), np.mean(scripted[env_id]["reference"])
            for algo in algos:
                curves = [
                    r["curve"] for r in runs if r["env_id"] == env_id and r["algo"] == algo and r["curve"]
                ]
                for k, curve in enumerate(curves):
                    c = np.array(curve)
                    scores = [normalized_score(v, neutral, reference) for v in c[:, 2]]
                    panel.plot(c[:, axis], scores, color=f"C{algos.index(algo)}", alpha=0.6, lw=1,
                               label=algo if k == 0 else None)  # fmt: skip
            panel.axhline(1.0, color="k", ls="--", lw=1, label="reference")
            panel.axhline(0.0, color="grey", ls=":", lw=1, label="neutral")
            panel.set_title(env_id, fontsize=9)
            panel.set_xlabel(label)
            panel.set_ylabel("normalized training return")
            panel.set_ylim(-1.5, 1.5)
            panel.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"benchmark_curves_{'steps' if axis == 0 else 'time'}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_aggregates(aggregates: dict, out: Path) -> Path:
    """rliable's interval-estimate plot: each aggregate's point and 95 % interval per algorithm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(next(iter(aggregates.values())))
    fig, panels = plt.subplots(1, len(names), figsize=(3.3 * len(names), 2.2 + 0.3 * len(aggregates)))
    for panel, name in zip(panels, names):
        for row, values in enumerate(aggregates.values()):
            point, low, high = values[name]
            panel.barh(row, high - low, left=low, height=0.6, color=f"C{row}", alpha=0.7)
            panel.plot([point, point], [row - 0.3, row + 0.3], color="k")
        panel.set_yticks(range(len(aggregates)), list(aggregates))
        panel.set_title(name, fontsize=9)
    fig.tight_layout()
    path = out / "benchmark_aggregates.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=["ppo", "sac", "td3"], choices=sorted(algorithms()))
    parser.add_argument("--env-ids", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--seeds", type=int, default=5, help="seeds 1..N per algorithm and task")
    parser.add_argument("--timesteps", type=int, default=15_000, help="the training budget of every run")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per run")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--runs-dir", default="runs/benchmark")
    parser.add_argument(
        "--plots", default=None, help="folder of the plots (default: the report's, else the runs')"
    )
    parser.add_argument("--bootstrap", type=int, default=2000, help="bootstrap repetitions")
    add_report_argument(parser)
    args = parser.parse_args(argv)
    for name in ("seeds", "timesteps", "episodes", "workers", "bootstrap"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    for env_id in args.env_ids:
        if env_id not in gym.registry:
            parser.error(f"--env-ids: unknown id {env_id!r}; known: {', '.join(ENV_IDS)}")
    seeds = list(range(1, args.seeds + 1))
    plots = Path(args.plots or (Path(args.report).parent if args.report else args.runs_dir))
    plots.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    started = time.perf_counter()
    jobs = [
        (e, a, s, args.timesteps, args.episodes, args.runs_dir)
        for e, a, s in itertools.product(args.env_ids, args.algos, seeds)
    ]
    scripted_jobs = [(e, name, args.episodes) for e in args.env_ids for name in SCRIPTED_POLICIES]
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(tqdm(pool.map(train_and_evaluate, jobs), total=len(jobs), desc="runs", unit="run"))
        scripted: dict[str, dict[str, list[float]]] = {e: {} for e in args.env_ids}
        for env_id, name, returns in pool.map(_scripted, scripted_jobs):
            scripted[env_id][name] = returns
    elapsed = time.perf_counter() - started
    try:
        scores = score_table(runs, scripted, args.env_ids, args.algos, seeds)
    except ValueError as exc:  # a task whose reference does no better than neutral: no scale
        raise SystemExit(f"cannot score the runs: {exc}") from None
    reference = np.ones((1, len(args.env_ids)))

    def boot(statistic, *arrays):
        return stratified_bootstrap(statistic, *arrays, repetitions=args.bootstrap, seed=0)

    aggregates = {
        algo: {
            "IQM": boot(interquartile_mean, s),
            "mean": boot(np.mean, s),
            "optimality gap": boot(optimality_gap, s),
            "P(better than reference)": boot(lambda x: probability_of_improvement(x, reference), s),
        }
        for algo, s in scores.items()
    }
    curve_paths = plot_curves(runs, scripted, args.env_ids, args.algos, plots)
    aggregate_path = plot_aggregates(aggregates, plots)
    (Path(args.runs_dir) / "benchmark.json").write_text(
        json.dumps({"runs": runs, "scripted": scripted, "scores": {a: s.tolist() for a, s in scores.items()}})
    )
    with recorded_output(
        args.report, "Benchmark: learning algorithms against the tuned reference controllers", markdown=True
    ):
        print(
            f"{len(args.algos)} algorithms x {len(args.env_ids)} tasks x {len(seeds)} seeds, {args.timesteps} env "
            f"steps each (`--timesteps`), {args.episodes} evaluation "
            f"episodes of the training distribution (seeds {EVALUATION_SEED}..) per run; {elapsed:.0f} s in all, "
            f"{args.workers} runs at a time.\n"
        )
        print(
            "Score: a run's mean episode return, normalized so that neutral set-points are 0 and the task's"
        )
        print("tuned reference controller 1 (above 1: better than the reference).\n")
        print(
            "| task | neutral return | reference return | "
            + " | ".join(f"{a} score (seeds)" for a in args.algos)
            + " |"
        )
        print("|---|---|---|" + "---|" * len(args.algos))
        for t, env_id in enumerate(args.env_ids):
            cells = [
                f"{np.mean(scores[a][:, t]):.2f} [{np.min(scores[a][:, t]):.2f}, {np.max(scores[a][:, t]):.2f}]"
                for a in args.algos
            ]
            print(
                f"| {env_id} | {np.mean(scripted[env_id]['neutral']):.1f} | "
                f"{np.mean(scripted[env_id]['reference']):.1f} | " + " | ".join(cells) + " |"
            )
        print("\n(per algorithm: the mean score over seeds [the lowest, the highest])\n")
        print("Aggregates over tasks and seeds, with 95 % stratified-bootstrap intervals "
              f"({args.bootstrap} repetitions):\n")  # fmt: skip
        names = list(next(iter(aggregates.values())))
        print("| algorithm | " + " | ".join(names) + " |")
        print("|---|" + "---|" * len(names))
        for algo, values in aggregates.items():
            cells = [f"{p:.2f} [{lo:.2f}, {hi:.2f}]" for p, lo, hi in values.values()]
            print(f"| {algo} | " + " | ".join(cells) + " |")
        train_s = {a: np.mean([r["train_s"] for r in runs if r["algo"] == a]) for a in args.algos}
        print(
            "\nMean training time per run: " + ", ".join(f"{a} {s:.0f} s" for a, s in train_s.items()) + ".\n"
        )
        for path in (aggregate_path, *curve_paths):
            print(f"![{path.stem}]({path.name})")
    return {"scores": scores, "aggregates": aggregates}


if __name__ == "__main__":
    main()
