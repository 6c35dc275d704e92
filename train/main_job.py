# The project's main job (`make train`): train the default task in simulation, then evaluate the
# policy against the task's tuned reference controller on the scenario suite and print the table.
"""Train the default task, evaluate it against neutral set-points and the tuned reference
controller, print the comparison and the verdict.

    python train/main_job.py [--env-id XGO/RiderBalance-v1] [--total-timesteps N] [--episodes 20] [--strict]

The verdict: whether the trained policy is worth deploying instead of the task's reference
controller (:func:`xgo_gym.evaluation.suite.reference_policy`), by its task's deployment criteria
(:data:`xgo_gym.evaluation.verdicts.DEPLOYMENT_CRITERIA`; balance: no worse than the reference
beyond stated tolerances on the nominal, payload and latency families, and better on drift under
pushes and on slopes, paired episode by episode). An id without criteria must beat the reference
on some metric with non-overlapping 95 % intervals. The job exits with status 0 once it has
trained, evaluated and judged (the verdict is its result, either way); with ``--strict``, with
status 1 unless the policy is worth deploying (for pipelines that deploy what passes).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from xgo_gym.envs.observations import OBSERVATION_SETS
from xgo_gym.errors import XgoError
from xgo_gym.evaluation.reports import write_outputs
from xgo_gym.evaluation.suite import FIRST_SEED, SCRIPTED_POLICIES, episode_steps, evaluate, families_of
from xgo_gym.evaluation.verdicts import judge, verdict
from xgo_gym.evaluation.videos import family_videos, link_videos
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.runs import algorithms, load_run_policy, read_run_config, run_env_kwargs
from xgo_gym.training import TrainSettings, load_hyperparams, train

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def main() -> int:
    """Train, evaluate, print; 0, or with ``--strict`` 1 unless the policy is worth deploying (:func:`judge`)."""
    sys.stdout.reconfigure(line_buffering=True)  # into a log file too, each line as it comes
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="XGO/RiderBalance-v1")
    parser.add_argument(
        "--task",
        default=None,
        help="a task file (TOML) instead of the env id's own (train.py's --task); the evaluation uses it too",
    )
    parser.add_argument("--algo", default="ppo", choices=sorted(algorithms()))
    parser.add_argument(
        "--hyperparams",
        default=None,
        help="a YAML file instead of hyperparams/<algo>.yml (train.py's --hyperparams)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        nargs="+",
        default=[1],
        help="the seed; several: each trained and judged in turn, and how often the verdict agrees",
    )
    parser.add_argument(
        "--robot-profile",
        default=None,
        help="the robot profile trained and evaluated on (train.py's --robot-profile; default: the stock robot)",
    )
    parser.add_argument(
        "--observation-set",
        default=None,
        choices=tuple(OBSERVATION_SETS),
        help="what the policy observes (train.py's --observation-set; default: the task's)",
    )
    parser.add_argument(
        "--total-timesteps", type=int, default=None, help="default: the hyperparameter file's"
    )
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per family")
    parser.add_argument("--runs-dir", default="runs")
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.add_argument(
        "--video-family",
        default=None,
        help="the family whose first episode is filmed, policy beside baseline "
        "(default: pushes, or a waypoint task's 'waypoints'; '' for none)",
    )
    parser.add_argument(
        "--strict", action="store_true", help="exit with status 1 unless the policy is worth deploying"
    )
    add_report_argument(parser)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    outcomes = []
    for seed in args.seed:
        outcomes.append(_train_and_judge(args, seed))
        if len(args.seed) > 1:  # the table comes at the end; say how this seed went meanwhile
            word = "worth deploying" if outcomes[-1]["deployable"] else "not worth deploying"
            print(f"seed {seed}: {word} ({len(outcomes)} of {len(args.seed)} seeds done)", flush=True)
    with recorded_output(args.report, "Main job: train and evaluate", markdown=True):
        for outcome in outcomes:
            print(outcome["text"])
        if len(outcomes) > 1:
            print(f"\nThe verdict, seed by seed ({len(outcomes)} seeds, each trained and judged as above):\n")
            print("| seed | verdict | criteria failed |")
            print("|---|---|---|")
            for outcome in outcomes:
                failed = [
                    line.split(":")[0].removeprefix("FAIL ")
                    for line in outcome["judgement"]
                    if line.startswith("FAIL")
                ]
                print(
                    f"| {outcome['seed']} | {'worth deploying' if outcome['deployable'] else 'not worth deploying'} "
                    f"| {', '.join(failed) or '—'} |"
                )
            agreeing = max(sum(o["deployable"] for o in outcomes), sum(not o["deployable"] for o in outcomes))
            print(f"\nThe same verdict for {agreeing} of {len(outcomes)} seeds.")
    deployable = all(o["deployable"] for o in outcomes)
    return 1 if args.strict and not deployable else 0


def _train_and_judge(args, seed: int) -> dict:
    """One seed's run: trained, evaluated against the scripted rows, filmed and judged."""
    settings = TrainSettings(
        env_id=args.env_id,
        algo=args.algo,
        seed=seed,
        task=args.task,
        hyperparams=args.hyperparams,
        total_timesteps=args.total_timesteps,
        runs_dir=args.runs_dir,
        progress_bar=not args.no_progress_bar,
        robot_profile=args.robot_profile,
        observation_set=args.observation_set,
    )
    started = time.perf_counter()
    try:
        hyperparams = load_hyperparams(args.hyperparams or HYPERPARAMS_DIR / f"{args.algo}.yml", args.env_id)
        run_dir = train(settings, hyperparams)
        policies = {**SCRIPTED_POLICIES, run_dir.name: load_run_policy(run_dir)}
        config = read_run_config(run_dir)
    except XgoError as exc:
        raise SystemExit(str(exc)) from None
    trained = time.perf_counter() - started
    print(
        f"evaluating the policy, neutral set-points and the reference controller, {args.episodes} episodes per family",
        flush=True,
    )
    results = evaluate(
        args.env_id, policies, args.episodes, env_kwargs=run_env_kwargs(config), progress=print
    )
    deployable, judgement = judge(results, run_dir.name)
    out = run_dir / "eval"
    table = write_outputs(results, out)
    videos = []
    family = args.video_family
    if family is None:
        family = "pushes" if "pushes" in families_of(args.env_id) else families_of(args.env_id)[1]
    if family:
        candidate = (run_dir.name, policies[run_dir.name])
        videos = family_videos(
            args.env_id,
            candidate,
            [family],
            FIRST_SEED,
            episode_steps(args.env_id),
            out,
            run_env_kwargs(config),
        )
        link_videos(out / "report.md", videos)
    lines = [
        f"{args.algo} on {args.env_id}, seed {seed}: {config['total_timesteps']} steps trained in "
        f"{trained:.0f} s, evaluated and filmed in {time.perf_counter() - started - trained:.0f} s "
        f"({args.episodes} paired episodes per family); run folder {run_dir}\n",
        table,
        f"\n{verdict(results, run_dir.name)}\n",
        ("Worth deploying" if deployable else "Not worth deploying")
        + " instead of the reference controller, by the task's criteria:",
        *(f"- {line}" for line in judgement),
        f"\nreport: {out / 'report.md'}, data: {out / 'results.json'}, plots: {out}/*.png",
    ]
    if videos:
        lines.append(f"video ({family}, reference controller left, policy right): {videos[0]}")
    return {"seed": seed, "deployable": deployable, "judgement": judgement, "text": "\n".join(lines)}


if __name__ == "__main__":
    sys.exit(main())
