"""Training a policy into a run folder with stable-baselines3 (what ``train/train.py`` runs).

``train(settings, hyperparams)`` makes or resumes one run folder (layout in ``train/train.py``'s
docstring) and returns it; ``train/main_job.py``, ``train/benchmark.py`` and sweeps call it too, so
every run, however started, is the same kind of folder. Needs the ``train`` extra.
"""

from __future__ import annotations

import json
import platform
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from xgo_gym.data import checkout_git
from xgo_gym.errors import RunFolderError, XgoError
from xgo_gym.runs import (
    NORMALIZATION_FILE,
    algorithms,
    load_normalization,
    read_run_config,
    save_normalization,
)
from xgo_gym.vec_env import WorkerVecEnv
from xgo_gym.version import __version__

#: Keys of a hyperparameter entry that configure the run rather than the algorithm (rl-zoo3's names).
RUN_KEYS = ("n_timesteps", "policy", "n_envs", "normalize", "noise_type", "noise_std")
#: Vector env classes by the name ``--vec-env`` takes (rl-zoo3's option of the same name).
VEC_ENVS = {"workers": WorkerVecEnv, "dummy": DummyVecEnv, "subproc": SubprocVecEnv}


@dataclass
class TrainSettings:
    """One training run's settings (``train/train.py``'s options, documented in its ``--help``)."""

    env_id: str = "XGO/RiderBalance-v1"
    algo: str = "ppo"
    seed: int = 1
    total_timesteps: int | None = None
    runs_dir: str = "runs"
    run_name: str | None = None
    resume: str | None = None
    hyperparams: str | None = None
    vec_env: str = "workers"
    eval_freq: int = 50_000
    eval_episodes: int = 5
    checkpoint_freq: int = 100_000
    torch_threads: int = 1
    progress_bar: bool = True
    observation_set: str | None = None
    robot_profile: str | None = None
    feedback: str = "stream"
    calibration: str | None = None
    task: str | None = None

    def env_kwargs(self) -> dict[str, Any]:
        """The environment options the run trains with (also what its evaluation must use)."""
        kwargs: dict[str, Any] = {"feedback": self.feedback}
        if self.task:
            kwargs["task"] = self.task
        if self.observation_set:
            kwargs["observation_set"] = self.observation_set
        if self.robot_profile:
            kwargs["robot_profile"] = self.robot_profile
        if self.calibration:
            kwargs["calibration"] = self.calibration
        return kwargs


def load_hyperparams(path: str | Path, env_id: str) -> dict[str, Any]:
    """The hyperparameter entry of ``env_id`` in a YAML file in rl-zoo3's layout (keyed by env id)."""
    path = Path(path)
    try:
        table = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise RunFolderError(f"cannot read the hyperparameter file {path}: {exc}") from None
    if not isinstance(table, dict) or env_id not in table:
        known = ", ".join(table) if isinstance(table, dict) else "nothing"
        raise RunFolderError(f"{path} has no entry for {env_id}; it has: {known}")
    return dict(table[env_id])


def make_env(env_id: str, n_envs: int, seed: int, vec_env: str = "workers", **env_kwargs: Any) -> VecEnv:
    """Vectorized envs: ``workers`` (:class:`~xgo_gym.vec_env.WorkerVecEnv`: envs that batch as one
    batch in this process, others shared with a worker process per spare core), or SB3's ``dummy``
    and ``subproc``; ``module:id`` lets worker processes import xgo_gym themselves."""
    if vec_env not in VEC_ENVS:
        raise RunFolderError(f"unknown vec_env {vec_env!r}; known: {', '.join(VEC_ENVS)}")
    return make_vec_env(
        f"xgo_gym:{env_id}", n_envs=n_envs, seed=seed, vec_env_cls=VEC_ENVS[vec_env], env_kwargs=env_kwargs
    )


class SaveNormalization(BaseCallback):
    """Writes ``normalization_<steps>_steps.json`` next to each checkpoint."""

    def __init__(self, every: int, folder: Path) -> None:
        super().__init__()
        self.every, self.folder = every, folder

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            save_normalization(
                self.model.get_vec_normalize_env(),
                self.folder / f"normalization_{self.num_timesteps}_steps.json",
            )
        return True


class SaveBestNormalization(BaseCallback):
    """The evaluation callback's ``callback_on_new_best``: writes the normalization the new best
    model was evaluated with beside it (``best/normalization.json``), so that the two are loaded
    together -- the final statistics can differ enough to spoil the best model."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path

    def _on_step(self) -> bool:
        save_normalization(self.model.get_vec_normalize_env(), self.path)
        return True


class ProgressLines(BaseCallback):
    """Progress for a run that is not on a terminal (a log file, CI), where a progress bar shows
    nothing until the end: a line at most every ``every`` seconds, flushed, with the steps done,
    the speed, the time left and the best evaluation so far.

    Args:
        total: the steps this run trains.
        evaluation: the run's evaluation callback (its ``best_mean_reward``), or ``None``.
        every: seconds between lines.
        stream: where the lines go (default: standard output).
        clock: seconds, monotonic (tests pass their own).
    """

    def __init__(self, total: int, evaluation=None, every: float = 30.0, stream=None, clock=time.monotonic):
        super().__init__()
        self.total, self.evaluation, self.every = int(total), evaluation, float(every)
        self.stream, self.clock = stream, clock

    def _on_training_start(self) -> None:
        self._started = self._last = self.clock()
        self._first_step = self.num_timesteps

    def _on_step(self) -> bool:
        now = self.clock()
        if now - self._last >= self.every:
            self._last = now
            print(self.line(now), file=self.stream or sys.stdout, flush=True)
        return True

    def line(self, now: float) -> str:
        """The progress line at ``now``."""
        done = self.num_timesteps - self._first_step
        elapsed = max(now - self._started, 1e-9)
        rate = done / elapsed
        left = (self.total - done) / rate if rate > 0 else float("inf")
        best = getattr(self.evaluation, "best_mean_reward", -np.inf)
        best_text = f"{best:.1f}" if np.isfinite(best) else "none yet"
        eta = f"{left / 60:.1f} min" if np.isfinite(left) else "unknown"
        return (
            f"training: {done}/{self.total} steps ({100 * done / max(self.total, 1):.0f} %), "
            f"{rate:.3g} steps/s, {elapsed:.0f} s elapsed, about {eta} left, best evaluation {best_text}"
        )


class SeededEvalCallback(EvalCallback):
    """An :class:`EvalCallback` that meets every checkpoint with the same episodes: its env is
    seeded with ``episode_seed`` before each evaluation, so the best model is chosen by the policy,
    not by the draw. Unseeded, each evaluation drew new pushes, slopes and robots, whose spread (the
    mean of 5 episodes' returns ranged from -494 to 2250 over one balance run) kept as the best model
    one all but untrained, at 150k steps of 1M (docs/results/README.md: the main job)."""

    def __init__(self, eval_env, episode_seed: int, **kwargs) -> None:
        super().__init__(eval_env, **kwargs)
        self.episode_seed = episode_seed

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.eval_env.seed(self.episode_seed)  # used at evaluate_policy's first reset
        return super()._on_step()


def latest_checkpoint(run_dir: Path) -> tuple[Path, Path]:
    """The newest checkpoint of a run and its normalization file."""
    checkpoints = sorted(
        (run_dir / "checkpoints").glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])
    )
    if not checkpoints:
        raise RunFolderError(f"{run_dir} has no checkpoint to resume from")
    model = checkpoints[-1]
    return model, model.with_name(model.name.replace("model_", "normalization_").replace(".zip", ".json"))


def _restore_settings(settings: TrainSettings, saved_config: dict, run_dir: Path) -> None:
    """A resumed run keeps its task, algorithm, seed and environment options."""
    saved = saved_config["args"]
    settings.env_id, settings.algo, settings.seed = saved["env_id"], saved["algo"], saved["seed"]
    settings.observation_set, settings.feedback = (
        saved.get("observation_set"),
        saved.get("feedback", "stream"),
    )
    settings.vec_env = saved.get("vec_env", "dummy")
    saved_profile = run_dir / "robot_profile.json"
    settings.robot_profile = str(saved_profile) if saved_profile.exists() else saved.get("robot_profile")
    saved_fit = run_dir / "calibration.json"
    settings.calibration = str(saved_fit) if saved_fit.exists() else None
    saved_task = run_dir / "task.toml"
    settings.task = str(saved_task.resolve()) if saved_task.exists() else saved.get("task")


def _open_run_folder(settings: TrainSettings, hyperparams: dict | None) -> tuple[Path, dict, dict | None]:
    """The run folder, the hyperparameters it trains with, and (resuming) its saved config."""
    if settings.resume:
        run_dir = Path(settings.resume)
        saved_config = read_run_config(run_dir)
        _restore_settings(settings, saved_config, run_dir)
        hyperparams = dict(saved_config["hyperparams"])
        # Runs made before the YAML files followed rl-zoo3 kept the vector env class there.
        settings.vec_env = hyperparams.pop("vec_env", settings.vec_env)
        return run_dir, hyperparams, saved_config
    if hyperparams is None:
        raise RunFolderError("a new run needs its hyperparameters (load_hyperparams)")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = settings.run_name or f"{settings.env_id.split('/')[-1]}__{settings.algo}__{settings.seed}__{stamp}"
    run_dir = Path(settings.runs_dir) / name
    try:
        run_dir.mkdir(parents=True, exist_ok=False)
    except FileExistsError:
        raise RunFolderError(f"{run_dir} exists already: choose another --run-name or --resume it") from None
    return run_dir, dict(hyperparams), None


def _keep_task_file(settings: TrainSettings, run_dir: Path) -> None:
    """A run trained on a task file keeps a copy (``task.toml``), which its evaluation then uses."""
    if not settings.task:
        return
    kept = (run_dir / "task.toml").resolve()
    if Path(settings.task).resolve() != kept:
        shutil.copyfile(settings.task, kept)
    settings.task = str(kept)


def _write_config(settings, hyperparams, total, run_dir, saved_config, probe_env) -> None:
    """config.json (every setting, versions, commit), the robot profile and the fit the run uses."""
    unwrapped = probe_env.unwrapped
    config = {
        "args": asdict(settings),
        "hyperparams": hyperparams,
        "total_timesteps": total,
        "git_commit": checkout_git("rev-parse", "HEAD") or None,
        "versions": {
            "xgo_gym": __version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "command": sys.argv,
        "observation_set": unwrapped.observation_set,
        "robot_profile": unwrapped.robot_profile.to_dict(),
        "calibration": unwrapped.calibration.to_dict() if unwrapped.calibration else None,
    }
    if saved_config is not None:
        # Keep the run's original configuration; record each resumption beside it.
        saved_config.setdefault("resumed", []).append({"at": time.strftime("%Y%m%d-%H%M%S"), **config})
        config = saved_config
    (run_dir / "config.json").write_text(json.dumps(config, indent=2))
    unwrapped.robot_profile.save(run_dir / "robot_profile.json")
    if unwrapped.calibration is not None:
        (run_dir / "calibration.json").write_text(json.dumps(unwrapped.calibration.to_dict(), indent=1))


def train(settings: TrainSettings, hyperparams: dict | None = None, callbacks: list | None = None) -> Path:
    """Train (or resume ``settings.resume``) into a run folder; returns the folder.

    ``hyperparams`` is an entry of a hyperparameter file (:func:`load_hyperparams`); a resumed run
    uses its own. ``callbacks`` are added to the checkpoint and evaluation callbacks (a sweep's
    reporter reads the evaluation callback's ``last_mean_reward``). Bad settings: an
    :class:`~xgo_gym.errors.XgoError`.
    """
    if settings.algo not in algorithms():
        raise RunFolderError(f"unknown algorithm {settings.algo!r}; known: {', '.join(algorithms())}")
    torch.set_num_threads(settings.torch_threads)
    run_dir, hyperparams, saved_config = _open_run_folder(settings, hyperparams)
    try:
        probe_env = gym.make(settings.env_id, **settings.env_kwargs())
    except XgoError as exc:  # an unreadable profile, an observation the feedback cannot provide, ...
        raise RunFolderError(f"cannot train {settings.env_id}: {exc}") from None
    total = settings.total_timesteps or int(hyperparams["n_timesteps"])
    _keep_task_file(settings, run_dir)  # the run's env options now name its copy of the task file
    kwargs = settings.env_kwargs()
    _write_config(settings, hyperparams, total, run_dir, saved_config, probe_env)
    probe_env.close()

    algo_kwargs = {k: v for k, v in hyperparams.items() if k not in RUN_KEYS}
    n_envs = int(hyperparams.get("n_envs", 1))
    set_random_seed(settings.seed)
    env = VecNormalize(
        make_env(settings.env_id, n_envs, settings.seed, settings.vec_env, **kwargs),
        norm_obs=bool(hyperparams.get("normalize", True)),
        norm_reward=True,
        gamma=algo_kwargs.get("gamma", 0.99),
    )
    eval_seed = settings.seed + 10_000  # apart from the suite's episodes (evaluation.suite.FIRST_SEED)
    eval_env = VecNormalize(
        make_env(settings.env_id, 1, eval_seed, "dummy", **kwargs),
        training=False,
        norm_reward=False,
    )
    model = _make_model(settings, hyperparams, algo_kwargs, env, run_dir)
    model.set_logger(configure(str(run_dir / "tb"), ["csv", "tensorboard"]))

    every = max(1, settings.checkpoint_freq // n_envs)
    evaluation = SeededEvalCallback(
        eval_env,
        eval_seed,
        n_eval_episodes=settings.eval_episodes,
        eval_freq=max(1, settings.eval_freq // n_envs),
        best_model_save_path=str(run_dir / "best"),
        callback_on_new_best=SaveBestNormalization(run_dir / "best" / NORMALIZATION_FILE),
        log_path=str(run_dir),
        deterministic=True,
        verbose=0,
        callback_after_eval=CallbackList(callbacks) if callbacks else None,
    )
    started = time.time()
    remaining = max(0, total - model.num_timesteps)
    # A bar on a terminal; elsewhere (a log file, CI) a bar shows nothing until the end: lines.
    bar = settings.progress_bar and sys.stdout.isatty()
    model.learn(
        remaining,
        callback=CallbackList(
            [
                CheckpointCallback(every, str(run_dir / "checkpoints"), name_prefix="model"),
                SaveNormalization(every, run_dir / "checkpoints"),
                evaluation,
                *([] if bar else [ProgressLines(remaining, evaluation)]),
            ]
        ),
        progress_bar=bar,
        reset_num_timesteps=not settings.resume,
    )
    elapsed = time.time() - started
    _save_final(model, env, run_dir)
    env.close()
    eval_env.close()
    fps = remaining / elapsed if elapsed > 0 else float("nan")
    print(f"trained {remaining} steps in {elapsed:.0f} s ({fps:.0f} steps/s); run folder: {run_dir}")
    return run_dir


def _make_model(settings, hyperparams, algo_kwargs, env, run_dir):
    """A new model, or the resumed run's last checkpoint with its normalization."""
    algorithm = algorithms()[settings.algo]
    if settings.resume:
        checkpoint, normalization = latest_checkpoint(run_dir)
        load_normalization(normalization, env)
        model = algorithm.load(checkpoint, env=env, device="cpu")
        print(f"resuming {run_dir} from {checkpoint.name} ({model.num_timesteps} steps)")
        return model
    noise = _action_noise(hyperparams, env.action_space.shape[0])
    return algorithm(
        hyperparams.get("policy", "MlpPolicy"),
        env,
        seed=settings.seed,
        device="cpu",
        verbose=0,
        **({"action_noise": noise} if noise is not None else {}),
        **algo_kwargs,
    )


def _action_noise(hyperparams: dict, size: int):
    """The exploration noise of an off-policy algorithm, from rl-zoo3's keys ``noise_type``
    (``normal`` or ``ornstein-uhlenbeck``) and ``noise_std``; ``None`` without them."""
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    kind = hyperparams.get("noise_type")
    if kind is None:
        return None
    kinds = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
    if kind not in kinds:
        raise RunFolderError(f"noise_type must be one of {', '.join(kinds)}, got {kind!r}")
    std = float(hyperparams.get("noise_std", 0.1))
    return kinds[kind](mean=np.zeros(size), sigma=std * np.ones(size))


def _save_final(model, env, run_dir: Path) -> None:
    """The final model and normalization, and a last checkpoint so a resume continues from here."""
    model.save(run_dir / "final_model.zip")
    save_normalization(env, run_dir / NORMALIZATION_FILE)
    model.save(run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip")
    save_normalization(env, run_dir / "checkpoints" / f"normalization_{model.num_timesteps}_steps.json")
