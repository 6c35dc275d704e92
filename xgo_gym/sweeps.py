"""Sweeps on Ray Tune: many training runs, each judged by the evaluation suite (``train/sweep.py``).

The sweep file's format is :mod:`xgo_gym.sweep_file`'s.

Each trial trains one run folder per seed (``train/train.py``'s layout, with the trial's task file
``task.toml``) inside its Tune trial folder, reports the evaluation callback's mean reward as it
goes (ASHA stops the weakest trials early on it), then evaluates every seed's policy on the
objective's family and reports the objective: the mean over seeds of the metric. Optuna
(``ray.tune.search.optuna``) proposes the configurations from the objectives of finished trials.

Ray runs in the process unless an address is given (``address=`` or ``RAY_ADDRESS``), in which
case the sweep joins that cluster. Needs the ``sweep`` extra.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

import yaml

from xgo_gym.sweep_file import SweepError, SweepSpec, base_task_data, load_sweep

__all__ = ["SweepError", "SweepSpec", "check_address", "load_sweep", "run_sweep", "start_ray"]

#: The name under which trials report the evaluation callback's mean reward (ASHA's metric).
EVAL_REWARD = "eval_mean_reward"
#: ... and the objective (Optuna's metric), reported once per trial when every seed is evaluated.
OBJECTIVE = "objective"
#: ASHA's clock: environment steps trained by the trial so far, over all its seeds.
STEPS = "timesteps_total"
#: Set in a trial's last report, the one that carries its objective.
FINAL = "evaluated"


def tune_space(spec: SweepSpec) -> dict[str, dict[str, Any]]:
    """The search space in Ray Tune's terms. A choice is drawn as an index into its list, so that
    Optuna (which takes only scalars as categories) can also choose among ranges."""
    from ray import tune

    def domain(kind: str, args: list) -> Any:
        if kind == "choice":
            return tune.choice(list(range(len(args))))
        return {"uniform": tune.uniform, "loguniform": tune.loguniform, "randint": tune.randint}[kind](*args)

    return {
        section: {key: domain(*next(iter(s.items()))) for key, s in entries.items()}
        for section, entries in spec.space.items()
    }


def resolve(spec: SweepSpec, sampled: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The values a trial's sampled configuration stands for (choice indices replaced)."""
    resolved: dict[str, dict[str, Any]] = {}
    for section, entries in sampled.items():
        for key, value in entries.items():
            ((kind, args),) = spec.space[section][key].items()
            resolved.setdefault(section, {})[key] = args[int(value)] if kind == "choice" else value
    return resolved


def trial_task(spec: SweepSpec, values: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The task file of a trial: the env's task with the sampled reward and randomization values."""
    import gymnasium as gym

    data = base_task_data(gym.spec(spec.env_id).kwargs["task"])
    for key, value in values.get("rewards", {}).items():
        term, _, param = key.partition(".")
        data["rewards"][term][param or "weight"] = value
    for key, value in values.get("randomization", {}).items():
        data.setdefault("randomization", {})[key] = value
    return data


def write_task(data: dict[str, Any], path: Path) -> Path:
    """Write task data as a task file, checked by the task parser first."""
    import tomli_w

    from xgo_gym.envs.tasks import parse_task

    parse_task(copy.deepcopy(data), str(path))
    path.write_text(tomli_w.dumps(data))
    return path


# ---------------------------------------------------------------- the trial


def run_trial(config: dict[str, Any], spec: SweepSpec) -> None:
    """One trial (a Tune function trainable): train each seed, report, evaluate, report the objective.

    The trial's folder (its task file and one run folder per seed) is reported as a Tune
    checkpoint with every result, so that it reaches the sweep's storage from any node. A restored
    sweep runs an unfinished trial again from its last checkpoint: seeds already trained are not
    retrained, and a seed interrupted mid-training resumes from its run folder's last checkpoint.
    """
    import ray
    from ray import tune
    from stable_baselines3.common.callbacks import BaseCallback

    from xgo_gym.training import train

    folder = Path(tune.get_context().get_trial_dir()) / "trial"
    folder.mkdir(parents=True, exist_ok=True)
    restored = tune.get_checkpoint()
    if restored is not None:
        restored.to_directory(str(folder))
    values = resolve(spec, config)
    hyperparams = {**spec.base_hyperparams, **values.get("hyperparams", {})}
    task_path = write_task(trial_task(spec, values), folder / "task.toml")
    (folder / "values.json").write_text(json.dumps(values, indent=1))
    started = time.perf_counter()
    where = {"node_id": ray.get_runtime_context().get_node_id(), "hostname": socket.gethostname()}

    def report(metrics: dict[str, Any]) -> None:
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(str(folder)))

    class Report(BaseCallback):
        """After each evaluation: the evaluation callback's mean reward, for ASHA."""

        def __init__(self, offset: int) -> None:
            super().__init__()
            self.offset = offset

        def _on_step(self) -> bool:
            # Tune wants the searcher's metric in every result: NaN until the trial is evaluated.
            report(
                {
                    EVAL_REWARD: float(self.parent.last_mean_reward),
                    STEPS: self.offset + self.num_timesteps,
                    OBJECTIVE: math.nan,
                    FINAL: False,
                    **where,
                }
            )
            return True

    scores, last_reward = [], math.nan
    for k, seed in enumerate(spec.seeds):
        run_dir = folder / f"seed_{seed}"
        if not (run_dir / "final_model.zip").exists():
            train(
                _seed_settings(spec, seed, run_dir, task_path),
                hyperparams,
                callbacks=[Report(k * spec.total_timesteps)],
            )
        scores.append(_evaluate_seed(spec, run_dir))
        last_reward = _last_eval_reward(run_dir, last_reward)
    report(
        {
            OBJECTIVE: float(sum(scores) / len(scores)),
            FINAL: True,
            "objective_per_seed": scores,
            EVAL_REWARD: last_reward,
            STEPS: len(spec.seeds) * spec.total_timesteps,
            **where,
            "trial_seconds": time.perf_counter() - started,
        }
    )


def _seed_settings(spec: SweepSpec, seed: int, run_dir: Path, task_path: Path):
    """A seed's training run: resumed if it reached a checkpoint, else started afresh."""
    from xgo_gym.training import TrainSettings

    resumable = any((run_dir / "checkpoints").glob("model_*_steps.zip"))
    if not resumable and run_dir.exists():
        shutil.rmtree(run_dir)  # a start that never reached its first checkpoint
    return TrainSettings(
        env_id=spec.env_id,
        algo=spec.algo,
        seed=seed,
        total_timesteps=spec.total_timesteps,
        runs_dir=str(run_dir.parent),
        run_name=run_dir.name,
        resume=str(run_dir) if resumable else None,
        eval_freq=spec.eval_freq,
        eval_episodes=spec.eval_episodes,
        checkpoint_freq=spec.eval_freq,
        torch_threads=1,
        # One core per trial: Ray runs the trials side by side, so no worker processes within one.
        vec_env="dummy",
        progress_bar=False,
        task=str(task_path),
    )


def _evaluate_seed(spec: SweepSpec, run_dir: Path) -> float:
    """The objective's metric for one seed's policy (its report written into the run folder)."""
    from xgo_gym.evaluation.reports import write_outputs
    from xgo_gym.evaluation.suite import FIRST_SEED, evaluate
    from xgo_gym.runs import load_run_policy, read_run_config, run_env_kwargs

    results = evaluate(
        spec.env_id,
        {run_dir.name: load_run_policy(run_dir)},
        spec.episodes,
        spec.steps,
        FIRST_SEED,
        [spec.family],
        run_env_kwargs(read_run_config(run_dir)),
        workers=1,  # Ray runs the trials side by side
    )
    write_outputs(results, run_dir / "eval")
    return float(results["summary"][spec.family][run_dir.name][spec.metric]["mean"])


def _last_eval_reward(run_dir: Path, default: float) -> float:
    import numpy as np

    evaluations = run_dir / "evaluations.npz"
    return float(np.load(evaluations)["results"][-1].mean()) if evaluations.exists() else default


# ---------------------------------------------------------------- the driver


def check_address(address: str, timeout: float = 3.0) -> None:
    """A one-line :class:`SweepError` unless a Ray cluster's GCS answers at ``HOST:PORT``."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise SweepError(
            f"--address must be HOST:PORT (the head's `ray start --head --port`), got {address!r}"
        )
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise SweepError(
            f"cannot reach a Ray cluster at {address} ({exc.strerror or exc}): start one with "
            "`ray start --head --port PORT` there, or leave out --address to run here"
        ) from None


def start_ray(address: str | None) -> str:
    """Join the cluster at ``address`` (or ``RAY_ADDRESS``), else start Ray in this process.
    Returns what it did, for the log."""
    import ray

    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        check_address(address)
        ray.init(address=address, log_to_driver=False, configure_logging=False)
        return f"joined the Ray cluster at {address}"
    # "local": a new runtime in this process, even if `ray start` left a cluster running here.
    ray.init(address="local", include_dashboard=False, log_to_driver=False, configure_logging=False)
    return f"started Ray in this process ({int(ray.cluster_resources().get('CPU', 0))} CPUs)"


def _final_objective_optuna(metric: str, mode: str, seed: int):
    """Optuna, searching on each trial's final objective: the intermediate reports (the evaluation
    callback's reward, for ASHA) carry no objective yet and are not shown to it."""
    from ray.tune.search.optuna import OptunaSearch

    class FinalObjectiveOptuna(OptunaSearch):
        def on_trial_result(self, trial_id: str, result: dict) -> None:
            if result.get(FINAL):
                super().on_trial_result(trial_id, result)

        def on_trial_complete(self, trial_id: str, result: dict | None = None, error: bool = False) -> None:
            # A trial ASHA stopped ended on an intermediate report: Optuna records it as pruned.
            super().on_trial_complete(trial_id, result if result and result.get(FINAL) else None, error)

    return FinalObjectiveOptuna(metric=metric, mode=mode, seed=seed)


def run_sweep(spec: SweepSpec, out: Path, address: str | None = None, resume: bool = False) -> list[dict]:
    """Run (or, with ``resume``, restore and finish) the sweep into ``out``; returns the trial rows."""
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler

    out = Path(out).resolve()
    experiment = out / "tune"
    if resume and not tune.Tuner.can_restore(str(experiment)):
        raise SweepError(f"{out} holds no sweep to resume (no {experiment})")
    if not resume and experiment.exists():
        raise SweepError(f"{out} holds a sweep already: --resume it, or choose another --out")
    # Every evaluation checkpoints its trial (a resume loses at most one evaluation interval), and
    # keeping one checkpoint makes Tune snapshot the experiment each time: what is wanted here, so
    # its warning that snapshots come often is not shown.
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    print(start_ray(address))
    trainable = tune.with_resources(tune.with_parameters(run_trial, spec=spec), {"cpu": 1})
    try:
        if resume:
            tuner = tune.Tuner.restore(str(experiment), trainable, resume_errored=True)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space=tune_space(spec),
                tune_config=tune.TuneConfig(
                    search_alg=_final_objective_optuna(OBJECTIVE, spec.mode, seed=spec.seeds[0]),
                    scheduler=ASHAScheduler(
                        time_attr=STEPS,
                        metric=EVAL_REWARD,
                        mode="max",
                        # ASHA ends a trial that reaches max_t: one step beyond training, so that
                        # the trial still gets to evaluate its policies and report the objective.
                        max_t=len(spec.seeds) * spec.total_timesteps + 1,
                        grace_period=max(1, spec.grace_period),
                        reduction_factor=spec.reduction_factor,
                    ),
                    num_samples=spec.trials,
                    max_concurrent_trials=spec.max_concurrent,
                ),
                run_config=tune.RunConfig(
                    name="tune",
                    storage_path=str(out),
                    verbose=1,
                    # The trial folder travels as the trial's checkpoint; the last one is kept.
                    checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
                    sync_config=tune.SyncConfig(sync_artifacts=False),
                ),
            )
        grid = tuner.fit()
    finally:
        ray.shutdown()
    # Ctrl-C (or a lost driver) leaves trials neither terminated nor errored, or never started.
    interrupted = len(grid) < spec.trials or grid.num_terminated + grid.num_errors < len(grid)
    return trial_rows(grid, spec, interrupted)


#: The status of a trial the sweep did not get to finish (``--resume`` finishes it).
UNFINISHED = "unfinished"


def trial_rows(grid, spec: SweepSpec, interrupted: bool = False) -> list[dict]:
    """One row per trial: status, values, objective, last evaluation reward, steps, node."""
    rows = []
    for result in grid:
        metrics = result.metrics or {}
        config = result.config or {}
        values = resolve(spec, config) if config else {}
        finished = bool(metrics.get(FINAL))
        rows.append(
            {
                "trial": metrics.get("trial_id") or (Path(result.path).name if result.path else "?"),
                "trial_dir": result.path,
                "status": "error"
                if result.error
                else "done"
                if finished
                else UNFINISHED
                if interrupted
                else "stopped by ASHA",
                "values": values,
                OBJECTIVE: metrics.get(OBJECTIVE, math.nan),
                "objective_per_seed": metrics.get("objective_per_seed", []),
                EVAL_REWARD: metrics.get(EVAL_REWARD, math.nan),
                STEPS: metrics.get(STEPS, 0),
                "node_id": metrics.get("node_id", ""),
                "hostname": metrics.get("hostname", ""),
                "trial_seconds": metrics.get("trial_seconds", math.nan),
                "trial_folder": result.checkpoint.path if result.checkpoint else None,
            }
        )
    return sorted(rows, key=lambda r: r["trial"])


def best_row(rows: list[dict], spec: SweepSpec) -> dict | None:
    """The finished trial with the best objective."""
    done = [r for r in rows if r["status"] == "done" and math.isfinite(r[OBJECTIVE])]
    if not done:
        return None
    return (min if spec.mode == "min" else max)(done, key=lambda r: r[OBJECTIVE])


# ---------------------------------------------------------------- outputs


def _format_values(values: dict[str, dict[str, Any]]) -> str:
    return ", ".join(
        f"{key}={value:.4g}" if isinstance(value, float) else f"{key}={value}"
        for entries in values.values()
        for key, value in entries.items()
    )


def trials_table(rows: list[dict], spec: SweepSpec) -> str:
    """The trials as a markdown table, best objective first."""
    order = sorted(
        rows,
        key=lambda r: (not math.isfinite(r[OBJECTIVE]), r[OBJECTIVE] * (1 if spec.mode == "min" else -1)),
    )
    lines = [
        f"| trial | status | values | {spec.metric} on {spec.family} (mean over seeds) | per seed | "
        "last eval reward | steps | node | time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in order:
        per_seed = ", ".join(f"{v:.4g}" for v in r["objective_per_seed"])
        objective = f"{r[OBJECTIVE]:.4g}" if math.isfinite(r[OBJECTIVE]) else "-"
        seconds = f"{r['trial_seconds']:.0f} s" if math.isfinite(r["trial_seconds"]) else "-"
        lines.append(
            f"| {r['trial']} | {r['status']} | {_format_values(r['values'])} | {objective} | {per_seed} | "
            f"{r[EVAL_REWARD]:.1f} | {r[STEPS]} | {r['node_id'][:8]} | {seconds} |"
        )
    return "\n".join(lines)


def write_best(best: dict, spec: SweepSpec, out: Path) -> list[Path]:
    """The best configuration as files ``train/train.py`` takes: a hyperparameter file in
    rl-zoo3's layout (``--hyperparams``) and, if rewards or randomization varied, a task file
    (``--task``)."""
    values = best["values"]
    entry = {**spec.base_hyperparams, **values.get("hyperparams", {})}
    entry["n_timesteps"] = int(entry.get("n_timesteps", spec.total_timesteps))
    hyperparams = out / "best_hyperparams.yml"
    hyperparams.write_text(
        f"# The best configuration of the sweep {spec.path.name} (trial {best['trial']}: {spec.metric} on "
        f"{spec.family} = {best[OBJECTIVE]:.4g}).\n"
        f"# python train/train.py --env-id {spec.env_id} --algo {spec.algo} --hyperparams {hyperparams.name}"
        + (" --task best_task.toml" if values.get("rewards") or values.get("randomization") else "")
        + "\n"
        + yaml.safe_dump({spec.env_id: entry}, sort_keys=False)
    )
    written = [hyperparams]
    if values.get("rewards") or values.get("randomization"):
        written.append(write_task(trial_task(spec, values), out / "best_task.toml"))
    return written


def plot_objective(rows: list[dict], spec: SweepSpec, path: Path) -> Path:
    """Objective against trials in the order they were started, with the best so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    done = [(i, r[OBJECTIVE]) for i, r in enumerate(rows, 1) if math.isfinite(r[OBJECTIVE])]
    stopped = [i for i, r in enumerate(rows, 1) if not math.isfinite(r[OBJECTIVE])]
    if done:
        xs, ys = zip(*done)
        ax.plot(xs, ys, "o", label="finished trial")
        best, trace = None, []
        for y in ys:
            best = y if best is None else (min(best, y) if spec.mode == "min" else max(best, y))
            trace.append(best)
        ax.step(xs, trace, where="post", label="best so far")
    for i in stopped:
        ax.axvline(i, color="0.85", lw=4, zorder=0)
    if stopped:
        ax.plot([], [], color="0.85", lw=4, label="stopped by ASHA / error")
    ax.set_xlabel("trial (in the order it was started)")
    ax.set_ylabel(f"{spec.metric} on {spec.family}")
    ax.set_title(spec.path.name, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
