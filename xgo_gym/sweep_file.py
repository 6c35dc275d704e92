"""Sweep files: what a sweep varies and what decides (:mod:`xgo_gym.sweeps` runs them).

A sweep file (YAML) declares what varies and what decides::

    env_id: XGO/RiderBalance-v1
    algo: ppo
    total_timesteps: 100000          # per seed
    seeds: [1, 2]                    # every configuration is trained once per seed
    trials: 8                        # configurations
    objective: {family: pushes, metric: drift_m, episodes: 10}     # mode: min unless told
    search_space:
      hyperparams:   {learning_rate: {loguniform: [1.0e-4, 1.0e-3]}, n_epochs: {choice: [5, 10]}}
      rewards:       {drift: {uniform: [2.0, 20.0]}, upright.sigma: {uniform: [0.1, 0.3]}}
      randomization: {push_impulse: {choice: [[0.05, 0.25], [0.1, 0.35]]}}

Search spaces: ``uniform``, ``loguniform`` ([low, high]), ``randint`` ([low, high), integers),
``choice`` (a list of values). ``hyperparams`` keys are the algorithm's constructor arguments
and ``n_envs``;
``rewards`` keys are the task's reward terms (their weight) or ``term.parameter``;
``randomization`` keys are the task files' ``[randomization]`` keys.
"""

from __future__ import annotations

import copy
import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib
import yaml

from xgo_gym.errors import XgoError

__all__ = ["SWEEP_KEYS", "SweepError", "SweepSpec", "base_task_data", "load_sweep"]

#: The keys a sweep file may hold, and their defaults (``None``: required).
SWEEP_KEYS: dict[str, Any] = {
    "env_id": "XGO/RiderBalance-v1",
    "algo": "ppo",
    "hyperparams": None,
    "total_timesteps": None,
    "seeds": [1],
    "trials": None,
    "max_concurrent": None,
    "eval_freq": 20_000,
    "eval_episodes": 5,
    "objective": None,
    "search_space": {},
    "asha": {},
}
OBJECTIVE_KEYS = ("family", "metric", "mode", "episodes", "steps")
SPACE_SECTIONS = ("hyperparams", "rewards", "randomization")
SPACE_KINDS = ("uniform", "loguniform", "randint", "choice")
ASHA_KEYS = ("grace_period", "reduction_factor")


class SweepError(XgoError):
    """A sweep file that cannot run (unknown key, metric, family, search space), or a cluster that
    cannot be reached."""


@dataclass
class SweepSpec:
    """A validated sweep file. ``space`` holds the search space as plain data."""

    path: Path
    env_id: str
    algo: str
    base_hyperparams: dict[str, Any]
    """The hyperparameter entry the sampled values are laid over (read once, by the driver)."""
    total_timesteps: int
    seeds: list[int]
    trials: int
    max_concurrent: int | None
    eval_freq: int
    eval_episodes: int
    family: str
    metric: str
    mode: str
    episodes: int
    steps: int
    space: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    grace_period: int = 0
    reduction_factor: int = 2


def _fail(path: Path, where: str, message: str) -> SweepError:
    return SweepError(f"{path}: {where} {message}")


def _int(path: Path, where: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise _fail(path, where, f"must be an integer of at least {low}, got {value!r}")
    return value


def load_sweep(path: str | Path, default_hyperparams_dir: Path | None = None) -> SweepSpec:
    """Read and check a sweep file: every key, metric, family and search space is known."""
    path = Path(path)
    values = _read(path)
    env_id, algo, base_hyperparams, seeds = _check_training(path, values, default_hyperparams_dir)
    objective = values["objective"]
    family, metric, mode = _check_objective(path, objective)
    asha = values["asha"] or {}
    unknown = set(asha) - set(ASHA_KEYS)
    if unknown:
        raise _fail(path, "asha", f"has unknown keys {sorted(unknown)}; known: {', '.join(ASHA_KEYS)}")
    total = _int(path, "total_timesteps", values["total_timesteps"])
    return SweepSpec(
        path=path,
        env_id=env_id,
        algo=algo,
        base_hyperparams=base_hyperparams,
        total_timesteps=total,
        seeds=seeds,
        trials=_int(path, "trials", values["trials"]),
        max_concurrent=None
        if values["max_concurrent"] is None
        else _int(path, "max_concurrent", values["max_concurrent"]),
        eval_freq=_int(path, "eval_freq", values["eval_freq"]),
        eval_episodes=_int(path, "eval_episodes", values["eval_episodes"]),
        family=family,
        metric=metric,
        mode=mode,
        episodes=_int(path, "objective.episodes", objective.get("episodes", 10)),
        steps=_int(path, "objective.steps", objective.get("steps", 500)),
        space=_check_search_space(path, values["search_space"], env_id, algo),
        grace_period=_int(path, "asha.grace_period", asha.get("grace_period", max(1, total // 4)), low=0),
        reduction_factor=_int(path, "asha.reduction_factor", asha.get("reduction_factor", 2), low=2),
    )


def _read(path: Path) -> dict[str, Any]:
    """The file's keys over :data:`SWEEP_KEYS`' defaults, the required ones present."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise SweepError(f"cannot read the sweep file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise SweepError(f"{path} is not a sweep file (a YAML mapping of {', '.join(SWEEP_KEYS)})")
    unknown = set(data) - set(SWEEP_KEYS)
    if unknown:
        raise _fail(path, ", ".join(sorted(unknown)), f"is not a sweep key; known: {', '.join(SWEEP_KEYS)}")
    values = {**copy.deepcopy(SWEEP_KEYS), **data}
    for key in ("total_timesteps", "trials", "objective"):
        if values[key] is None:
            raise _fail(path, key, "is missing")
    return values


def _check_training(
    path: Path, values: dict[str, Any], default_hyperparams_dir: Path | None
) -> tuple[str, str, dict[str, Any], list[int]]:
    """The environment, the algorithm, its hyperparameter entry (read here once, not in every
    trial on whichever node runs it) and the seeds."""
    from xgo_gym.envs import ENV_IDS
    from xgo_gym.runs import algorithms
    from xgo_gym.training import load_hyperparams

    env_id, algo = values["env_id"], values["algo"]
    if env_id not in ENV_IDS:
        raise _fail(path, "env_id", f"{env_id!r} is not an environment; known: {', '.join(ENV_IDS)}")
    known_algos = algorithms()
    if algo not in known_algos:
        raise _fail(path, "algo", f"{algo!r} is not an algorithm; known: {', '.join(known_algos)}")
    hyperparams_file = (
        (path.parent / values["hyperparams"]).resolve()
        if values["hyperparams"]
        else (default_hyperparams_dir or Path("train/hyperparams")) / f"{algo}.yml"
    )
    try:
        base_hyperparams = load_hyperparams(hyperparams_file, env_id)
    except XgoError as exc:
        raise _fail(path, "hyperparams", f"unusable: {exc}") from None
    seeds = values["seeds"]
    if not isinstance(seeds, list) or not seeds:
        raise _fail(path, "seeds", f"must be a non-empty list of integers, got {seeds!r}")
    return env_id, algo, base_hyperparams, [_int(path, "seeds", s, low=0) for s in seeds]


def _check_objective(path: Path, objective: Any) -> tuple[str, str, str]:
    """The objective's family, metric and mode (min unless the metric is better higher)."""
    from xgo_gym.evaluation.suite import FAMILIES, LOWER_IS_BETTER, METRICS

    if not isinstance(objective, dict):
        raise _fail(path, "objective", "must be a mapping with family and metric")
    unknown = set(objective) - set(OBJECTIVE_KEYS)
    if unknown:
        raise _fail(
            path, "objective", f"has unknown keys {sorted(unknown)}; known: {', '.join(OBJECTIVE_KEYS)}"
        )
    family, metric = objective.get("family"), objective.get("metric")
    if family not in FAMILIES:
        raise _fail(
            path, "objective.family", f"{family!r} is not a scenario family; known: {', '.join(FAMILIES)}"
        )
    if metric not in METRICS:
        raise _fail(
            path, "objective.metric", f"{metric!r} is not a suite metric; known: {', '.join(METRICS)}"
        )
    mode = objective.get("mode", "min" if metric in LOWER_IS_BETTER else "max")
    if mode not in ("min", "max"):
        raise _fail(path, "objective.mode", f"must be min or max, got {mode!r}")
    return family, metric, mode


def _check_search_space(
    path: Path, space: Any, env_id: str, algo: str
) -> dict[str, dict[str, dict[str, Any]]]:
    """Every section's keys known (the algorithm's arguments, the task's reward terms, the
    randomization's keys) and every search space well formed."""
    import gymnasium as gym

    from xgo_gym.runs import algorithms

    space = space or {}
    if not isinstance(space, dict):
        raise _fail(path, "search_space", "must be a mapping of sections")
    unknown = set(space) - set(SPACE_SECTIONS)
    if unknown:
        raise _fail(
            path,
            "search_space",
            f"has unknown sections {sorted(unknown)}; known: {', '.join(SPACE_SECTIONS)}",
        )
    task_data = base_task_data(gym.spec(env_id).kwargs["task"])
    constructor = inspect.signature(algorithms()[algo].__init__).parameters
    allowed = {
        "hyperparams": (set(constructor) - {"self", "env", "policy"}) | {"n_envs"},
        "rewards": _reward_keys(task_data),
        "randomization": _randomization_keys(),
    }
    checked: dict[str, dict[str, dict[str, Any]]] = {}
    for section, entries in space.items():
        if not isinstance(entries, dict):
            raise _fail(path, f"search_space.{section}", "must be a mapping of keys to search spaces")
        for key, spec in entries.items():
            where = f"search_space.{section}.{key}"
            if key not in allowed[section]:
                raise _fail(
                    path,
                    where,
                    f"is not a key this sweep can vary; known: {', '.join(sorted(allowed[section]))}",
                )
            checked.setdefault(section, {})[key] = _check_space(path, where, spec)
    return checked


def _check_space(path: Path, where: str, spec: Any) -> dict[str, Any]:
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in SPACE_KINDS:
        kinds = ", ".join(SPACE_KINDS)
        raise _fail(
            path,
            where,
            f"must be one search space ({kinds}) with its arguments, e.g. {{uniform: [0.1, 0.2]}}; got {spec!r}",
        )
    ((kind, args),) = spec.items()
    if kind == "choice":
        if not isinstance(args, list) or not args:
            raise _fail(path, where, f"choice takes a non-empty list, got {args!r}")
        return spec
    if (
        not isinstance(args, list)
        or len(args) != 2
        or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
        or not args[0] < args[1]
        or (kind == "loguniform" and args[0] <= 0)
        or (kind == "randint" and not all(isinstance(a, int) for a in args))
    ):
        raise _fail(
            path,
            where,
            f"{kind} takes [low, high] with low < high{' > 0' if kind == 'loguniform' else ''}, got {args!r}",
        )
    return spec


def base_task_data(task: str) -> dict[str, Any]:
    """A catalogue task file's plain data (what a trial's ``task.toml`` starts from)."""
    from xgo_gym.envs.tasks import task_dir

    return tomllib.loads((task_dir() / f"{task}.toml").read_text())


def _reward_keys(task_data: dict[str, Any]) -> set[str]:
    keys = set()
    for name, term in task_data["rewards"].items():
        if isinstance(term, dict):
            keys.add(name)
            keys.update(f"{name}.{param}" for param in term if param != "weight")
    return keys


def _randomization_keys() -> set[str]:
    from xgo_gym.envs.tasks import RANDOMIZATION_BOUNDS

    return {*RANDOMIZATION_BOUNDS, "push_probability"}
