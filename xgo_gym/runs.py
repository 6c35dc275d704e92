"""Run folders written by ``train/train.py``: their configuration, model and normalization.

SB3 model zips hold pickles: load only runs you made. For the robot, :func:`export_run` makes the
plain-JSON policy that :mod:`xgo_gym.deploy` runs (``train/export.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from xgo_gym.deploy import ExportedPolicy
from xgo_gym.errors import RunFolderError
from xgo_gym.evaluation.suite import Policy

#: Where each run folder keeps its observation normalization, as plain JSON.
NORMALIZATION_FILE = "normalization.json"


def algorithms() -> dict:
    """The algorithms a run may use, by name (imports stable-baselines3)."""
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}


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


#: How far an exported policy's action may be from SB3's own deterministic ``predict``.
EXPORT_TOLERANCE = 1e-4


def _linear_layers(module) -> list:
    """The Linear layers of a Sequential, in order."""
    import torch

    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def _activation_name(module) -> str:
    """``tanh`` or ``relu``: the activation between a Sequential's layers."""
    import torch

    kinds = {type(m) for m in module.modules()} & {torch.nn.Tanh, torch.nn.ReLU}
    if len(kinds) != 1:
        raise RunFolderError(f"cannot export a network with activations {kinds or 'none'}")
    return "tanh" if kinds == {torch.nn.Tanh} else "relu"


def export_run(run_dir: Path):
    """A run's policy as an :class:`~xgo_gym.deploy.ExportedPolicy`, with the SB3 model and the
    normalization it came from (our own SB3 zip: load only runs you made)."""
    model, config, norm, model_path = load_run(run_dir)
    algo = config["args"]["algo"]
    if algo == "ppo":
        hidden, head, squash = model.policy.mlp_extractor.policy_net, model.policy.action_net, False
    else:
        hidden, head, squash = model.policy.actor.latent_pi, model.policy.actor.mu, True
    layers = [
        (layer.weight.detach().double().numpy(), layer.bias.detach().double().numpy())
        for layer in _linear_layers(hidden) + [head]
    ]
    space = model.action_space
    policy = ExportedPolicy(
        layers,
        _activation_name(hidden),
        squash,
        np.array(norm["obs_mean"]),
        np.array(norm["obs_var"]),
        norm["epsilon"],
        norm["clip_obs"],
        space.low.astype(np.float64),
        space.high.astype(np.float64),
        {
            "env_id": config["args"]["env_id"],
            "algo": algo,
            "model": model_path.name,
            "run": run_dir.name,
            "observation_set": config.get("observation_set", "stream"),
            "robot_profile": config.get("robot_profile"),
            "env_kwargs": run_env_kwargs(config),
        },
    )
    return policy, model, norm


def export_difference(policy, model, norm: dict, env_id: str, steps: int = 300) -> float:
    """Max |exported - SB3| over observations met while running the exported policy."""
    env = gym.make(env_id, **policy.metadata.get("env_kwargs", {}))
    obs, _ = env.reset(seed=123)
    mean, std = np.array(norm["obs_mean"]), np.sqrt(np.array(norm["obs_var"]) + norm["epsilon"])
    worst = 0.0
    for _ in range(steps):
        normalized = np.clip((obs - mean) / std, -norm["clip_obs"], norm["clip_obs"]).astype(np.float32)
        expected, _ = model.predict(normalized, deterministic=True)
        action = policy(obs)
        worst = max(worst, float(np.max(np.abs(action - expected))))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return worst
