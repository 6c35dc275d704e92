# Train a policy on an XGO Rider environment with stable-baselines3: PPO by default, or SAC.
"""Train a policy on an XGO Rider environment (simulation).

    python train/train.py --env-id XGO/RiderBalance-v1                 # PPO, hyperparams/ppo.yml
    python train/train.py --env-id XGO/RiderVelocity-v1 --algo sac
    python train/train.py --resume runs/RiderBalance-v1__ppo__1__20261212-180000

Each run gets its own folder under ``--runs-dir``::

    config.json             every setting: arguments, hyperparameters, versions, git commit
    tb/                     TensorBoard logs (``tensorboard --logdir runs``) and progress.csv
    checkpoints/            model_<steps>_steps.zip + normalization_<steps>_steps.json
    best/best_model.zip     best model of the evaluation callback (separate simulated env),
    best/normalization.json   with the normalization it was evaluated with (loaded together)
    evaluations.npz         the evaluation callback's returns
    final_model.zip         the model at the end
    normalization.json      observation normalization statistics, as plain data (no pickle)
    robot_profile.json      the robot profile whose wire format the run trained on
    calibration.json        the fit the simulated robot was calibrated to (--calibration)
    task.toml               the task file the run trained on (--task)

Model zips are SB3's format, which holds pickled objects: load only runs you made yourself.
For the robot, export weights and ``normalization.json`` instead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from xgo_gym.envs.observations import OBSERVATION_SETS
from xgo_gym.errors import XgoError
from xgo_gym.runs import algorithms
from xgo_gym.training import VEC_ENVS, TrainSettings, load_hyperparams, train

#: The hyperparameter files, one per algorithm, in rl-zoo3's layout (``rl_zoo3.train --conf-file``).
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def parse_args(argv: list[str] | None = None) -> TrainSettings:
    """Parse the command line into :class:`~xgo_gym.training.TrainSettings`."""
    defaults = TrainSettings()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-id", default=defaults.env_id, help="registered environment id")
    p.add_argument("--algo", default=defaults.algo, choices=sorted(algorithms()), help="algorithm")
    p.add_argument("--seed", type=int, default=defaults.seed, help="seed of everything")
    p.add_argument("--total-timesteps", type=int, default=None, help="overrides the hyperparameter file")
    p.add_argument("--runs-dir", default=defaults.runs_dir, help="where run folders are made")
    p.add_argument("--run-name", default=None, help="run folder name (default: env__algo__seed__time)")
    p.add_argument("--resume", default=None, help="a run folder to continue from its last checkpoint")
    p.add_argument("--hyperparams", default=None, help="a YAML file instead of hyperparams/<algo>.yml")
    p.add_argument(
        "--vec-env",
        default=defaults.vec_env,
        choices=sorted(VEC_ENVS),
        help="vector env class (as rl-zoo3's option): workers (default) steps envs that batch as one batch "
        "in this process, others shared with a worker per spare core; dummy and subproc are SB3's",
    )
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
        "--task",
        default=None,
        help="a task file (TOML) instead of the env id's own, e.g. a sweep's best_task.toml",
    )
    p.add_argument(
        "--calibration",
        default=None,
        help="fit.json (train/calibrate.py): train on the fitted robot, randomization centred on the fit",
    )
    return TrainSettings(**vars(p.parse_args(argv)))


def main(argv: list[str] | None = None) -> Path:
    """Train; returns the run folder (bad input: a one-line exit)."""
    sys.stdout.reconfigure(line_buffering=True)  # into a log file too, each line as it comes
    settings = parse_args(argv)
    try:
        hyperparams = None
        if not settings.resume:
            path = settings.hyperparams or HYPERPARAMS_DIR / f"{settings.algo}.yml"
            hyperparams = load_hyperparams(path, settings.env_id)
        return train(settings, hyperparams)
    except XgoError as exc:
        raise SystemExit(str(exc)) from None


if __name__ == "__main__":
    main()
