# Evaluate policies on an XGO Rider task's scenario suite: physical metrics, not reward.
"""Evaluate trained policies against the task's reference controller on seeded, versioned scenario families.

    python train/evaluate.py --run runs/RiderBalance-v1__ppo__1__...      # run vs neutral and the reference
    python train/evaluate.py --env-id XGO/RiderVelocity-v1                # the scripted rows alone

Every policy meets the same episodes: episode ``i`` of a family uses seed ``seed + i`` for all of
them, so the comparison is paired. Metrics, per episode:

* ``fell``: the episode ended in a fall (fall rate with a Wilson 95 % interval);
* ``tilt_rms_deg``: RMS of the body tilt, sqrt(mean(pitch^2 + roll^2)), degrees;
* ``drift_m``: distance from the starting point at the end, by odometer, m;
* ``speed_rmse``: forward-speed tracking error against the command, m/s;
* ``yaw_rate_rmse``: yaw-rate tracking error, rad/s;
* ``settle_time_s``: after each push, time until |pitch| < 2 deg for 0.25 s (pushes family).

A waypoint task (``--env-id XGO/RiderWaypoints-v1``) has its own families (``nominal``,
``waypoints``, ``rough``), runs its whole 20 s episode, and is measured by success rate, time to
goal, path-length ratio, falls and max tilt against tuned pure pursuit; ``courses.png`` draws
the paths on their courses. ``xgo_gym.evaluation.suite`` documents every metric.

Outputs in ``--out`` (default ``<run>/eval`` or ``eval/``): ``report.md`` (a markdown table),
``results.json`` (all episodes and summaries) and PNG plots; with ``--video``, one mp4 per family
(the reference controller and the policy side by side on the family's first seed), linked from
the report. Every evaluation has two scripted rows: ``neutral`` (neutral set-points, the firmware
alone) and ``reference`` (the task's tuned classical controller:
:func:`~xgo_gym.evaluation.suite.reference_policy`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from xgo_gym.cli import baud_argument, preflight_arguments, rerun_arguments
from xgo_gym.envs.observations import OBSERVATION_SETS
from xgo_gym.errors import RunFolderError
from xgo_gym.evaluation.hardware_run import capped, run_hardware  # noqa: F401 - public through the script too
from xgo_gym.evaluation.reports import markdown_table, plot, write_outputs  # noqa: F401
from xgo_gym.evaluation.statistics import summarize, wilson_interval  # noqa: F401
from xgo_gym.evaluation.suite import (  # noqa: F401
    EPISODE_STEPS,
    FAMILIES,
    FIRST_SEED,
    METRICS,
    SCRIPTED_POLICIES,
    SUITE_VERSION,
    Episode,
    Policy,
    episode_steps,
    evaluate,
    families_of,
    run_episode,
    settle_time,
)
from xgo_gym.evaluation.verdicts import verdict, wins  # noqa: F401
from xgo_gym.evaluation.videos import family_videos, link_videos
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.runs import load_run, load_run_policy, read_run_config, run_env_kwargs  # noqa: F401
from xgo_gym.sim import FIRMWARES


def open_telemetry(args):
    """The run's Rerun recording, if ``--rerun`` or ``--rerun-spawn`` asks for one."""
    if not (args.rerun or args.rerun_spawn):
        return None
    from xgo_gym.telemetry import Telemetry

    return Telemetry(args.rerun, spawn=args.rerun_spawn, application="xgo_gym evaluate")


def main(argv: list[str] | None = None) -> dict:
    """Evaluate; prints the table and where the outputs went (bad input: a one-line exit)."""
    try:
        return _main(argv)
    except RunFolderError as exc:
        raise SystemExit(str(exc)) from None


def _main(argv: list[str] | None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", action="append", default=[], help="a run folder (repeatable)")
    parser.add_argument("--env-id", default=None, help="the task (default: the run's)")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per family and policy")
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="steps per episode (20 ms each; default 500, a waypoint task's whole episode)",
    )
    parser.add_argument("--seed", type=int, default=FIRST_SEED, help="seed of the first episode")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="simulation: processes evaluating the (family, policy) pairs side by side (default: one "
        "per core; 1: in this process, as with --rerun); the results are the same",
    )
    parser.add_argument(
        "--families",
        default=None,
        help="comma-separated scenario families (default: the task's, families_of)",
    )
    parser.add_argument("--out", default=None, help="output folder (hardware: recordings folder)")
    add_report_argument(parser)
    parser.add_argument("--policy", default=None, help="an exported policy file (train/export.py)")
    parser.add_argument("--backend", default="sim", choices=("sim", "serial"), help="serial: a real robot")
    parser.add_argument(
        "--firmware",
        default=None,
        choices=FIRMWARES,
        help="simulation: the virtual Rider's firmware (default: the policies' own; a policy trained on one tried on the other)",
    )
    parser.add_argument("--port", default=None, help="serial device or pyserial URL (--backend serial)")
    parser.add_argument(
        "--baud",
        type=baud_argument,
        default=DEFAULT_BAUDRATE,
        help="hardware: line speed (xgo-gym probe finds it)",
    )
    parser.add_argument("--yes", action="store_true", help="do not ask the operator to confirm")
    parser.add_argument("--max-speed", type=float, default=0.3, help="hardware speed cap, m/s")
    parser.add_argument("--max-yaw-rate", type=float, default=1.0, help="hardware yaw-rate cap, rad/s")
    preflight_arguments(parser)
    parser.add_argument(
        "--watchdog", type=float, default=0.06, help="neutral set-points after this loop stall, s"
    )
    parser.add_argument(
        "--robot-profile", default=None, help="hardware: the robot's profile (xgo-gym probe); default shipped"
    )
    parser.add_argument(
        "--observation-set",
        default=None,
        choices=tuple(OBSERVATION_SETS),
        help="what the scripted controllers observe (a trained policy observes what it was trained on)",
    )
    parser.add_argument(
        "--feedback",
        default="auto",
        choices=("stream", "polled", "auto"),
        help="hardware: where feedback comes from (auto: the stream if it matches the profile, else polling)",
    )
    parser.add_argument(
        "--video",
        action="store_true",
        help="also write video_<family>.mp4 per family: the reference controller and the policy side by side (sim)",
    )
    rerun_arguments(parser)
    args = parser.parse_args(argv)

    env_id = args.env_id
    policies: dict[str, Policy | None] = dict(SCRIPTED_POLICIES)
    observation_sets: dict[str, str] = {}
    trained_with: dict = {}
    for run in args.run:
        config = read_run_config(Path(run))
        env_id = env_id or config["args"]["env_id"]
        policies[Path(run).name] = load_run_policy(Path(run))
        trained_with = run_env_kwargs(config)
        observation_sets[Path(run).name] = config.get("observation_set") or "stream"
    if args.policy:
        from xgo_gym.deploy import ExportedPolicy, PolicyFileError

        try:
            exported = ExportedPolicy.load(args.policy)
        except PolicyFileError as exc:
            raise SystemExit(str(exc)) from None
        env_id = env_id or exported.metadata.get("env_id")
        policies[Path(args.policy).stem] = exported
        observation_sets[Path(args.policy).stem] = exported.observation_set
        trained_with = {"observation_set": exported.observation_set}
        if exported.metadata.get("robot_profile"):
            trained_with["robot_profile"] = exported.metadata["robot_profile"]
    if len(set(observation_sets.values())) > 1:
        raise SystemExit(
            f"the policies observe different observation sets ({observation_sets}): evaluate them apart"
        )
    env_id = env_id or "XGO/RiderBalance-v1"
    if args.firmware is not None:
        if args.backend == "serial":
            raise SystemExit("--firmware chooses the simulated robot's firmware; a real robot runs its own")
        trained_with = {**trained_with, "firmware": args.firmware}
    families = [f for f in args.families.split(",") if f] if args.families else list(families_of(env_id))
    unknown = set(families) - set(FAMILIES)
    if unknown:
        raise SystemExit(f"unknown families {sorted(unknown)}; known: {', '.join(FAMILIES)}")
    args.steps = args.steps or episode_steps(env_id)
    if args.backend == "serial":
        if not args.port:
            raise SystemExit("--backend serial needs --port (e.g. /dev/ttyAMA0)")
        name, policy = list(policies.items())[-1]
        if name in SCRIPTED_POLICIES:  # no policy given: the robot gets the command as set-points
            name, policy = "pass_through", None
        from xgo_gym.errors import XgoError

        observation_set = observation_sets.get(name) or args.observation_set
        if args.observation_set and observation_set != args.observation_set:
            raise SystemExit(
                f"{name} was trained on the {observation_set!r} observation set, not {args.observation_set!r}: "
                "a policy observes what it was trained on"
            )
        try:
            status = run_hardware(args, env_id, name, policy, observation_set, open_telemetry(args))
        except XgoError as exc:  # a vanished port, a robot that will not balance, ...
            raise SystemExit(f"hardware evaluation stopped: {exc}") from None
        raise SystemExit(status)
    if args.episodes < 1 or args.steps < 1:
        raise SystemExit(f"--episodes and --steps must be at least 1, got {args.episodes} and {args.steps}")
    if args.workers is not None and args.workers < 1:
        raise SystemExit(f"--workers must be at least 1, got {args.workers}")
    telemetry = open_telemetry(args)
    try:
        results = evaluate(
            env_id,
            policies,
            args.episodes,
            args.steps,
            args.seed,
            families,
            trained_with,
            telemetry,
            args.workers,
        )
    finally:
        if telemetry is not None:
            telemetry.close()
            print(f"telemetry: {args.rerun or 'the live viewer'}")
    out = Path(args.out) if args.out else (Path(args.run[0]) / "eval" if args.run else Path("eval"))
    table = write_outputs(results, out)
    with recorded_output(args.report, f"Evaluation on {env_id}", markdown=True):
        print(table)
        for name in list(policies)[len(SCRIPTED_POLICIES) :]:
            print(f"\n{verdict(results, name)}")
    if args.video:
        name = list(policies)[-1]
        if name in SCRIPTED_POLICIES:
            raise SystemExit("--video shows a policy beside the reference controller: give --run or --policy")
        videos = family_videos(
            env_id, (name, policies[name]), families, args.seed, args.steps, out, trained_with
        )
        link_videos(out / "report.md", videos)
        print(f"\nvideos: {', '.join(str(v) for v in videos)}")
    print(f"\nreport: {out / 'report.md'}, data: {out / 'results.json'}, plots: {out}/*.png")
    return results


if __name__ == "__main__":
    main()
