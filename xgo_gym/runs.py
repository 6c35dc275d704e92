"""Run folders written by ``train/train.py``: their configuration, model and normalization.

SB3 model zips hold pickles: load only runs you made. For the robot, use ``train/export.py``'s
plain-JSON policy (:mod:`xgo_gym.deploy`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from xgo_gym.errors import RunFolderError
from xgo_gym.evaluation.suite import Policy

#: Where each run folder keeps its observation normalization, as plain JSON.
NORMALIZATION_FILE = "normalization.json"


def algorithms() -> dict:
    """The algorithms a run may use, by name (imports stable-baselines3)."""
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}


def save_normalization(venv, path: Path) -> None:
    """A ``VecNormalize``'s observation statistics as plain JSON: mean, variance, count, clip, epsilon."""
    rms = venv.obs_rms
    data = {
        "obs_mean": rms.mean.tolist(),
        "obs_var": rms.var.tolist(),
        "count": float(rms.count),
        "clip_obs": float(venv.clip_obs),
        "epsilon": float(venv.epsilon),
    }
    Path(path).write_text(json.dumps(data, indent=1))


def load_normalization(path: Path, venv) -> None:
    """Restore statistics written by :func:`save_normalization` into a ``VecNormalize``."""
    data = read_normalization(path)
    venv.obs_rms.mean = np.array(data["obs_mean"])
    venv.obs_rms.var = np.array(data["obs_var"])
    venv.obs_rms.count = data["count"]


def read_normalization(path: Path) -> dict:
    """The plain data of a normalization file; a missing or damaged one is a :class:`RunFolderError`."""
    try:
        data = json.loads(Path(path).read_text())
        for key in ("obs_mean", "obs_var", "clip_obs", "epsilon"):
            data[key]  # noqa: B018 - every key must be there
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RunFolderError(f"{path} is not a readable normalization file: {exc}") from None
    return data


def read_run_config(run_dir: Path) -> dict:
    """A run folder's config.json; a missing, truncated or foreign file is a :class:`RunFolderError`."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise RunFolderError(f"{run_dir} is not a run folder (no config.json)")
    try:
        config = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path} is not valid JSON ({exc}): the run folder is damaged") from None
    if (
        not isinstance(config, dict)
        or not isinstance(config.get("args"), dict)
        or "env_id" not in config["args"]
    ):
        raise RunFolderError(f"{path} is not an xgo_gym run configuration (no args.env_id)")
    return config


def load_run(run_dir: Path) -> tuple:
    """A run's (model, config, normalization, model path): the best model if the evaluation
    callback kept one, else the final one. SB3 zips hold pickles: load only runs you made."""
    run_dir = Path(run_dir)
    config = read_run_config(run_dir)
    known = algorithms()
    algo = config["args"].get("algo")
    if algo not in known:
        raise RunFolderError(f"{run_dir}/config.json names algorithm {algo!r}; known: {', '.join(known)}")
    algorithm = known[algo]
    # The best model with the normalization it was evaluated with; without that file (a run made
    # before it was written) the final model, whose normalization is the run's own.
    best = run_dir / "best"
    if (best / "best_model.zip").exists() and (best / NORMALIZATION_FILE).exists():
        model_path, norm_path = best / "best_model.zip", best / NORMALIZATION_FILE
    else:
        model_path, norm_path = run_dir / "final_model.zip", run_dir / NORMALIZATION_FILE
    try:
        model = algorithm.load(model_path, device="cpu")
    except Exception as exc:  # a corrupt or foreign file: say which, not a pickle traceback
        raise RunFolderError(f"cannot load the model {model_path}: {exc}") from None
    norm = read_normalization(norm_path)
    return model, config, norm, model_path


def run_env_kwargs(config: dict) -> dict:
    """The environment options a run was trained with: its observation set, robot profile, feedback
    and calibration (a simulated robot's)."""
    kwargs = {}
    if config.get("observation_set"):
        kwargs["observation_set"] = config["observation_set"]
    if config.get("robot_profile"):
        kwargs["robot_profile"] = config["robot_profile"]
    if config.get("args", {}).get("feedback"):
        kwargs["feedback"] = config["args"]["feedback"]
    if config.get("calibration"):
        kwargs["calibration"] = config["calibration"]
    if config.get("args", {}).get("task"):
        kwargs["task"] = config["args"]["task"]
    return kwargs


class RunPolicy:
    """A trained run's policy: its model and its plain-JSON observation normalization, acting
    deterministically. It pickles as its run folder, and loads the folder again where it is
    unpickled (an evaluation's worker process), instead of carrying the model's pickle along.

    Args:
        run_dir: the run folder (its best model, or its final one: :func:`load_run`).
    """

    def __init__(self, run_dir: Path | str) -> None:
        self.run_dir = Path(run_dir)
        self._load()

    def _load(self) -> None:
        self._model, _, norm, _ = load_run(self.run_dir)
        self._mean = np.array(norm["obs_mean"])
        self._std = np.sqrt(np.array(norm["obs_var"]) + norm["epsilon"])
        self._clip = norm["clip_obs"]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        normalized = np.clip((obs - self._mean) / self._std, -self._clip, self._clip).astype(np.float32)
        action, _ = self._model.predict(normalized, deterministic=True)
        return action

    def __getstate__(self) -> dict:
        return {"run_dir": str(self.run_dir)}

    def __setstate__(self, state: dict) -> None:
        self.run_dir = Path(state["run_dir"])
        self._load()


def load_run_policy(run_dir: Path) -> Policy:
    """A trained run's policy (:class:`RunPolicy`)."""
    return RunPolicy(run_dir)
