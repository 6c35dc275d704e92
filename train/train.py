# Train a policy on an XGO Rider environment with stable-baselines3: PPO by default, or SAC.
"""Train a policy on an XGO Rider environment (simulation).

    python train/train.py --env-id XGO/RiderBalance-v0                 # PPO, hyperparams/ppo.yml
    python train/train.py --env-id XGO/RiderVelocity-v0 --algo sac
    python train/train.py --resume runs/RiderBalance-v0__ppo__1__20261212-180000

Each run gets its own folder under ``--runs-dir``::

    config.json             every setting: arguments, hyperparameters, versions, git commit
    tb/                     TensorBoard logs (``tensorboard --logdir runs``) and progress.csv
    checkpoints/            model_<steps>_steps.zip + normalization_<steps>_steps.json
    best/best_model.zip     best model of the evaluation callback (separate simulated env)
    evaluations.npz         the evaluation callback's returns
    final_model.zip         the model at the end
    normalization.json      observation normalization statistics, as plain data (no pickle)
    robot_profile.json      the robot profile whose wire format the run trained on
    calibration.json        the fit the simulated robot was calibrated to (--calibration)

Model zips are SB3's format, which holds pickled objects: load only runs you made yourself.
For the robot, export weights and ``normalization.json`` instead.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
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

import xgo_gym
from xgo_gym.envs.observations import OBSERVATION_SETS
from xgo_gym.errors import XgoError
from xgo_gym.runs import NORMALIZATION_FILE, algorithms, load_normalization, save_normalization

ALGORITHMS = algorithms()
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Keys of a hyperparameter entry that configure the run rather than the algorithm.
RUN_KEYS = ("n_timesteps", "policy", "n_envs", "vec_env", "normalize")


@dataclass
class Args:
    """Command-line arguments (each documented in ``--help``)."""

    env_id: str = "XGO/RiderBalance-v0"
    algo: str = "ppo"
    seed: int = 1
    total_timesteps: int | None = None
    runs_dir: str = "runs"
    run_name: str | None = None
    resume: str | None = None
    hyperparams: str | None = None
    eval_freq: int = 50_000
    eval_episodes: int = 5
    checkpoint_freq: int = 100_000
    torch_threads: int = 1
    progress_bar: bool = True
    observation_set: str | None = None
    robot_profile: str | None = None
    feedback: str = "stream"
    calibration: str | None = None


def parse_args(argv: list[str] | None = None) -> Args:
    """Parse the command line into :class:`Args`."""
    defaults = Args()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-id", default=defaults.env_id, help="registered environment id")
    p.add_argument("--algo", default=defaults.algo, choices=sorted(ALGORITHMS), help="algorithm")
    p.add_argument("--seed", type=int, default=defaults.seed, help="seed of everything")
    p.add_argument("--total-timesteps", type=int, default=None, help="overrides the hyperparameter file")
    p.add_argument("--runs-dir", default=defaults.runs_dir, help="where run folders are made")
    p.add_argument("--run-name", default=None, help="run folder name (default: env__algo__seed__time)")
    p.add_argument("--resume", default=None, help="a run folder to continue from its last checkpoint")
    p.add_argument("--hyperparams", default=None, help="a YAML file instead of hyperparams/<algo>.yml")
    p.add_argument("--eval-freq", type=int, default=defaults.eval_freq, help="env steps between evaluations")
    p.add_argument(
        "--eval-episodes", type=int, default=defaults.eval_episodes, help="episodes per evaluation"
    )
    p.add_argument(
        "--checkpoint-freq", type=int, default=defaults.checkpoint_freq, help="env steps between checkpoints"
    )
    p.add_argument("--torch-threads", type=int, default=defaults.torch_threads, help="torch CPU threads")
    p.add_argument("--no-progress-bar", dest="progress_bar", action="store_false", help="no progress bar")
    p.add_argument(
        "--observation-set",
        default=None,
        choices=sorted(OBSERVATION_SETS),
        help="what the policy observes (default: the task file's); 'documented' for a robot without a stream",
    )
    p.add_argument(
        "--robot-profile", default=None, help="train on the wire format of this robot profile (xgo-gym probe)"
    )
    p.add_argument(
        "--feedback",
        default=defaults.feedback,
        choices=("stream", "polled"),
        help="the simulated robot's feedback source (the bytes a given robot provides)",
    )
    p.add_argument(
        "--calibration",
        default=None,
        help="fit.json (train/calibrate.py): train on the fitted robot, randomization centred on the fit",
    )
    return Args(**vars(p.parse_args(argv)))


def env_kwargs(args: Args) -> dict[str, Any]:
    """The environment options a run was trained with (also what its evaluation must use)."""
    kwargs: dict[str, Any] = {"feedback": args.feedback}
    if args.observation_set:
        kwargs["observation_set"] = args.observation_set
    if args.robot_profile:
        kwargs["robot_profile"] = args.robot_profile
    if args.calibration:
        kwargs["calibration"] = args.calibration
    return kwargs


def load_hyperparams(algo: str, env_id: str, path: str | None = None) -> dict[str, Any]:
    """The hyperparameter entry of ``env_id`` in the algorithm's YAML file."""
    path = Path(path) if path else HYPERPARAMS_DIR / f"{algo}.yml"
    table = yaml.safe_load(path.read_text())
    if env_id not in table:
        raise SystemExit(f"{path} has no entry for {env_id}; it has: {', '.join(table)}")
    return dict(table[env_id])


def make_env(env_id: str, n_envs: int, seed: int, vec_env: str, **env_kwargs: Any) -> VecEnv:
    """Vectorized envs; ``module:id`` lets SubprocVecEnv workers import xgo_gym themselves."""
    cls = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}[vec_env]
    return make_vec_env(f"xgo_gym:{env_id}", n_envs=n_envs, seed=seed, vec_env_cls=cls, env_kwargs=env_kwargs)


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


def git_commit() -> str | None:
    """The checkout's commit, if it is a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent, timeout=5
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def latest_checkpoint(run_dir: Path) -> tuple[Path, Path]:
    """The newest checkpoint of a run and its normalization file."""
    checkpoints = sorted(
        (run_dir / "checkpoints").glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])
    )
    if not checkpoints:
        raise SystemExit(f"{run_dir} has no checkpoint to resume from")
    model = checkpoints[-1]
    return model, model.with_name(model.name.replace("model_", "normalization_").replace(".zip", ".json"))


def main(argv: list[str] | None = None) -> Path:
    """Train; returns the run folder."""
    args = parse_args(argv)
    torch.set_num_threads(args.torch_threads)
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "config.json").exists():
            raise SystemExit(f"{run_dir} is not a run folder (no config.json)")
        saved_config = json.loads((run_dir / "config.json").read_text())
        saved = saved_config["args"]
        args.env_id, args.algo, args.seed = saved["env_id"], saved["algo"], saved["seed"]
        args.observation_set, args.feedback = saved.get("observation_set"), saved.get("feedback", "stream")
        saved_profile = run_dir / "robot_profile.json"
        args.robot_profile = str(saved_profile) if saved_profile.exists() else saved.get("robot_profile")
        saved_fit = run_dir / "calibration.json"
        args.calibration = str(saved_fit) if saved_fit.exists() else None
        hyperparams = saved_config["hyperparams"]
    else:
        hyperparams = load_hyperparams(args.algo, args.env_id, args.hyperparams)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = args.run_name or f"{args.env_id.split('/')[-1]}__{args.algo}__{args.seed}__{stamp}"
        run_dir = Path(args.runs_dir) / name
        run_dir.mkdir(parents=True, exist_ok=False)
    try:
        probe_env = gym.make(args.env_id, **env_kwargs(args))
    except XgoError as exc:  # an unreadable profile, an observation the feedback cannot provide, ...
        raise SystemExit(f"cannot train {args.env_id}: {exc}") from None
    observation_set = probe_env.unwrapped.observation_set
    robot_profile = probe_env.unwrapped.robot_profile
    calibration = probe_env.unwrapped.calibration
    probe_env.close()
    total = args.total_timesteps or int(hyperparams["n_timesteps"])
    algo_kwargs = {k: v for k, v in hyperparams.items() if k not in RUN_KEYS}
    n_envs = int(hyperparams.get("n_envs", 1))

    config = {
        "args": asdict(args),
        "hyperparams": hyperparams,
        "total_timesteps": total,
        "git_commit": git_commit(),
        "versions": {
            "xgo_gym": xgo_gym.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "command": sys.argv,
        "observation_set": observation_set,
        "robot_profile": robot_profile.to_dict(),
        "calibration": calibration.to_dict() if calibration else None,
    }
    if args.resume:
        # Keep the run's original configuration; record each resumption beside it.
        saved_config.setdefault("resumed", []).append({"at": time.strftime("%Y%m%d-%H%M%S"), **config})
        config = saved_config
    (run_dir / "config.json").write_text(json.dumps(config, indent=2))
    robot_profile.save(run_dir / "robot_profile.json")
    if calibration is not None:
        (run_dir / "calibration.json").write_text(json.dumps(calibration.to_dict(), indent=1))

    set_random_seed(args.seed)
    kwargs = env_kwargs(args)
    env = make_env(args.env_id, n_envs, args.seed, hyperparams.get("vec_env", "dummy"), **kwargs)
    env = VecNormalize(
        env,
        norm_obs=bool(hyperparams.get("normalize", True)),
        norm_reward=True,
        gamma=algo_kwargs.get("gamma", 0.99),
    )
    eval_env = VecNormalize(
        make_env(args.env_id, 1, args.seed + 10_000, "dummy", **kwargs), training=False, norm_reward=False
    )

    algorithm = ALGORITHMS[args.algo]
    if args.resume:
        checkpoint, normalization = latest_checkpoint(run_dir)
        load_normalization(normalization, env)
        model = algorithm.load(checkpoint, env=env, device="cpu")
        print(f"resuming {run_dir} from {checkpoint.name} ({model.num_timesteps} steps)")
    else:
        model = algorithm(
            hyperparams.get("policy", "MlpPolicy"),
            env,
            seed=args.seed,
            device="cpu",
            verbose=0,
            **algo_kwargs,
        )
    model.set_logger(configure(str(run_dir / "tb"), ["csv", "tensorboard"]))

    every = max(1, args.checkpoint_freq // n_envs)
    callbacks = CallbackList(
        [
            CheckpointCallback(every, str(run_dir / "checkpoints"), name_prefix="model"),
            SaveNormalization(every, run_dir / "checkpoints"),
            EvalCallback(
                eval_env,
                n_eval_episodes=args.eval_episodes,
                eval_freq=max(1, args.eval_freq // n_envs),
                best_model_save_path=str(run_dir / "best"),
                log_path=str(run_dir),
                deterministic=True,
                verbose=0,
            ),
        ]
    )
    started = time.time()
    remaining = max(0, total - model.num_timesteps)
    model.learn(
        remaining, callback=callbacks, progress_bar=args.progress_bar, reset_num_timesteps=not args.resume
    )
    elapsed = time.time() - started
    model.save(run_dir / "final_model.zip")
    save_normalization(env, run_dir / NORMALIZATION_FILE)
    # A last checkpoint, so that --resume continues from exactly here.
    model.save(run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip")
    save_normalization(env, run_dir / "checkpoints" / f"normalization_{model.num_timesteps}_steps.json")
    env.close()
    eval_env.close()
    fps = remaining / elapsed if elapsed > 0 else float("nan")
    print(f"trained {remaining} steps in {elapsed:.0f} s ({fps:.0f} steps/s); run folder: {run_dir}")
    return run_dir


if __name__ == "__main__":
    main()
