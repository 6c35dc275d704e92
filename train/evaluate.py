# Evaluate policies on an XGO Rider task's scenario suite: physical metrics, not reward.
"""Evaluate trained policies against scripted baselines on seeded, versioned scenario families.

    python train/evaluate.py --run runs/RiderBalance-v0__ppo__1__...      # run vs the task's baseline
    python train/evaluate.py --env-id XGO/RiderVelocity-v0                # the baseline alone

Every policy meets the same episodes: episode ``i`` of a family uses seed ``seed + i`` for all of
them, so the comparison is paired. Metrics, per episode:

* ``fell``: the episode ended in a fall (fall rate with a Wilson 95 % interval);
* ``tilt_rms_deg``: RMS of the body tilt, sqrt(mean(pitch^2 + roll^2)), degrees;
* ``drift_m``: distance from the starting point at the end, by odometer, m;
* ``speed_rmse``: forward-speed tracking error against the command, m/s;
* ``yaw_rate_rmse``: yaw-rate tracking error, rad/s;
* ``settle_time_s``: after each push, time until |pitch| < 2 deg for 0.25 s (pushes family).

Outputs in ``--out`` (default ``<run>/eval`` or ``eval/``): ``report.md`` (a markdown table),
``results.json`` (all episodes and summaries) and PNG plots.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

import xgo_gym  # noqa: F401 - registers the environments

#: Scenario families, versioned: change a family, bump the version.
SUITE_VERSION = "v1"
FAMILIES: dict[str, dict] = {
    "nominal": {},
    "pushes": {"push_probability": 0.02, "push_impulse": [0.15, 0.35]},
    "payload": {"payload_mass": [0.10, 0.15]},
    "slopes": {"slope_deg": [-6.0, 6.0]},
    "latency": {"latency": [0.03, 0.05]},
}
METRICS = ("fell", "tilt_rms_deg", "drift_m", "speed_rmse", "yaw_rate_rmse", "settle_time_s")
LOWER_IS_BETTER = set(METRICS)
PERIOD = 0.02

Policy = Callable[[np.ndarray], np.ndarray]


# ---------------------------------------------------------------- policies


def baseline_policy(env: gym.Env) -> Policy:
    """The scripted controller of a task: neutral set-points, or the command passed straight through."""
    unwrapped = env.unwrapped
    command = unwrapped.observation_structure["command"]
    spec = unwrapped.task.action

    def act(obs: np.ndarray) -> np.ndarray:
        speed, yaw_rate = obs[command]
        return np.array([speed / spec.max_speed, yaw_rate / spec.max_yaw_rate, 0.0], dtype=np.float32)

    return act


def read_run_config(run_dir: Path) -> dict:
    """A run folder's config.json; a missing, truncated or foreign file is a one-line SystemExit."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise SystemExit(f"{run_dir} is not a run folder (no config.json)")
    try:
        config = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SystemExit(f"{path} is not valid JSON ({exc}): the run folder is damaged") from None
    if (
        not isinstance(config, dict)
        or not isinstance(config.get("args"), dict)
        or "env_id" not in config["args"]
    ):
        raise SystemExit(f"{path} is not an xgo_gym run configuration (no args.env_id)")
    return config


def load_run(run_dir: Path) -> tuple:
    """A run's (model, config, normalization, model path): the best model if the evaluation
    callback kept one, else the final one. SB3 zips hold pickles: load only runs you made."""
    from stable_baselines3 import PPO, SAC

    run_dir = Path(run_dir)
    config = read_run_config(run_dir)
    algorithms = {"ppo": PPO, "sac": SAC}
    algo = config["args"].get("algo")
    if algo not in algorithms:
        raise SystemExit(f"{run_dir}/config.json names algorithm {algo!r}; known: {', '.join(algorithms)}")
    algorithm = algorithms[algo]
    model_path = run_dir / "best" / "best_model.zip"
    if not model_path.exists():
        model_path = run_dir / "final_model.zip"
    try:
        model = algorithm.load(model_path, device="cpu")
    except Exception as exc:  # a corrupt or foreign file: say which, not a pickle traceback
        raise SystemExit(f"cannot load the model {model_path}: {exc}") from None
    norm = json.loads((run_dir / "normalization.json").read_text())
    return model, config, norm, model_path


def run_env_kwargs(config: dict) -> dict:
    """The environment options a run was trained with: its observation set, robot profile, feedback."""
    kwargs = {}
    if config.get("observation_set"):
        kwargs["observation_set"] = config["observation_set"]
    if config.get("robot_profile"):
        kwargs["robot_profile"] = config["robot_profile"]
    if config.get("args", {}).get("feedback"):
        kwargs["feedback"] = config["args"]["feedback"]
    return kwargs


def load_run_policy(run_dir: Path) -> Policy:
    """A trained run's policy: its model and its plain-JSON observation normalization."""
    model, _, norm, _ = load_run(run_dir)
    mean, std = np.array(norm["obs_mean"]), np.sqrt(np.array(norm["obs_var"]) + norm["epsilon"])
    clip = norm["clip_obs"]

    def act(obs: np.ndarray) -> np.ndarray:
        normalized = np.clip((obs - mean) / std, -clip, clip).astype(np.float32)
        action, _ = model.predict(normalized, deterministic=True)
        return action

    return act


# ---------------------------------------------------------------- episodes


@dataclass
class Episode:
    """One episode's time series and metrics."""

    family: str
    seed: int
    metrics: dict[str, float]
    series: dict[str, list[float]]
    end_reason: str = "time limit"


def run_episode(
    env: gym.Env, policy: Policy, seed: int, family: str, before_step=None, on_step=None
) -> Episode:
    """Roll one episode; compute its physical metrics.

    ``before_step()`` runs before each step and ``on_step(obs, action, reward, info)`` after it
    (the hardware loop kicks its watchdog and records there).
    """
    obs, _ = env.reset(seed=seed)
    series = {
        k: [] for k in ("pitch", "roll", "odometer", "speed", "command_speed", "yaw_rate", "command_yaw_rate")
    }
    pushes: list[int] = []
    fell = False
    step = 0
    while True:
        if before_step is not None:
            before_step()
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(obs, info["applied_action"], reward, info)
        series["pitch"].append(float(info["pitch"]))
        series["roll"].append(float(info["roll"]))
        series["odometer"].append(float(info["odometer"]))
        series["speed"].append(float(info["speed"]))
        series["command_speed"].append(float(info["command"][0]))
        series["yaw_rate"].append(float(info["yaw_rate"]))
        series["command_yaw_rate"].append(float(info["command"][1]))
        if "push_impulse" in info:
            pushes.append(step)
        step += 1
        if terminated or truncated:
            fell = bool(terminated)
            break
    pitch, roll = np.array(series["pitch"]), np.array(series["roll"])
    metrics = {
        "fell": float(fell and info.get("end_reason") in ("fallen", "tilt limit")),
        "tilt_rms_deg": math.degrees(math.sqrt(float(np.mean(pitch**2 + roll**2)))),
        "drift_m": abs(series["odometer"][-1]),
        "speed_rmse": float(np.sqrt(np.mean((np.array(series["speed"]) - series["command_speed"]) ** 2))),
        "yaw_rate_rmse": float(
            np.sqrt(np.mean((np.array(series["yaw_rate"]) - series["command_yaw_rate"]) ** 2))
        ),
        "settle_time_s": settle_time(pitch, pushes),
    }
    return Episode(family, seed, metrics, series, info.get("end_reason", "time limit"))


def settle_time(
    pitch: np.ndarray, pushes: list[int], threshold: float = math.radians(2.0), hold: int = 12
) -> float:
    """Mean time from each push until |pitch| stays under ``threshold`` for ``hold`` steps; NaN without pushes."""
    times = []
    calm = np.abs(pitch) < threshold
    for start in pushes:
        for i in range(start, len(pitch) - hold + 1):
            if calm[i : i + hold].all():
                times.append((i - start) * PERIOD)
                break
        else:
            times.append((len(pitch) - start) * PERIOD)  # never settled before the end
    return float(np.mean(times)) if times else float("nan")


# ---------------------------------------------------------------- statistics


def wilson_interval(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(values: list[float], metric: str) -> dict[str, float]:
    """Mean and 95 % interval (Wilson for the fall rate, normal approximation otherwise)."""
    finite = [v for v in values if not math.isnan(v)]
    n = len(finite)
    if n == 0:
        return {"mean": float("nan"), "low": float("nan"), "high": float("nan"), "n": 0}
    mean = float(np.mean(finite))
    if metric == "fell":
        low, high = wilson_interval(sum(finite), n)
    else:
        half = 1.96 * float(np.std(finite, ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
        low, high = mean - half, mean + half
    return {"mean": mean, "low": low, "high": high, "n": n}


def evaluate(
    env_id: str,
    policies: dict[str, Policy | None],
    episodes: int,
    steps: int,
    seed: int,
    families,
    env_kwargs: dict | None = None,
) -> dict:
    """Run every policy on every family; returns summaries and episodes.

    ``env_kwargs`` are the policies' environment options (observation set, robot profile).
    """
    results: dict = {
        "suite": SUITE_VERSION,
        "env_id": env_id,
        "episodes": episodes,
        "steps": steps,
        "seed": seed,
    }
    results["summary"] = {}
    results["episodes_detail"] = {}
    for family in families:
        env = gym.make(
            env_id,
            randomize=False,
            randomization=FAMILIES[family],
            max_episode_steps=steps,
            **(env_kwargs or {}),
        )
        for name, policy in policies.items():
            act = policy or baseline_policy(env)
            runs = [run_episode(env, act, seed + i, family) for i in range(episodes)]
            results["summary"].setdefault(family, {})[name] = {
                metric: summarize([r.metrics[metric] for r in runs], metric) for metric in METRICS
            }
            results["episodes_detail"].setdefault(family, {})[name] = runs
        env.close()
    return results


def wins(results: dict, candidate: str, reference: str) -> list[tuple[str, str]]:
    """(family, metric) where ``candidate`` beats ``reference`` with non-overlapping 95 % intervals."""
    found = []
    for family, by_policy in results["summary"].items():
        for metric in METRICS:
            a, b = by_policy[candidate][metric], by_policy[reference][metric]
            if a["n"] and b["n"] and a["high"] < b["low"]:
                found.append((family, metric))
    return found


# ---------------------------------------------------------------- reports


def markdown_table(results: dict) -> str:
    """One row per family and metric, one column per policy: mean [95 % interval]."""
    families = list(results["summary"])
    names = list(results["summary"][families[0]])
    lines = [
        f"Suite {results['suite']} on {results['env_id']}: {results['episodes']} episodes of "
        f"{results['steps']} steps (20 ms) per family, seeds {results['seed']}..{results['seed'] + results['episodes'] - 1}.",
        "",
        "| family | metric | " + " | ".join(names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for family in families:
        for metric in METRICS:
            cells = []
            for name in names:
                s = results["summary"][family][name][metric]
                cells.append("-" if s["n"] == 0 else f"{s['mean']:.3f} [{s['low']:.3f}, {s['high']:.3f}]")
            if all(c == "-" for c in cells):
                continue
            lines.append(f"| {family} | {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(results: dict, out: Path) -> list[Path]:
    """Bar charts of each metric with intervals, and one example trajectory; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = list(results["summary"])
    names = list(results["summary"][families[0]])
    shown = [m for m in METRICS if any(results["summary"][f][n][m]["n"] for f in families for n in names)]
    fig, axes = plt.subplots(1, len(shown), figsize=(3.2 * len(shown), 3.4), squeeze=False)
    width = 0.8 / len(names)
    for ax, metric in zip(axes[0], shown):
        for k, name in enumerate(names):
            s = [results["summary"][f][name][metric] for f in families]
            means = np.array([v["mean"] for v in s])
            err = np.array([[v["mean"] - v["low"], v["high"] - v["mean"]] for v in s]).T
            ax.bar(
                np.arange(len(families)) + k * width,
                means,
                width,
                yerr=np.nan_to_num(err),
                capsize=2,
                label=name,
            )
        ax.set_xticks(
            np.arange(len(families)) + width * (len(names) - 1) / 2, families, rotation=45, ha="right"
        )
        ax.set_title(metric, fontsize=9)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(names), fontsize=8)
    fig.suptitle(f"{results['env_id']} - suite {results['suite']} (95 % intervals)", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    bars = out / "metrics.png"
    fig.savefig(bars, dpi=110)
    plt.close(fig)

    family = "slopes" if "slopes" in families else families[0]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    for name in names:
        episode = results["episodes_detail"][family][name][0]
        t = np.arange(len(episode.series["pitch"])) * PERIOD
        top.plot(t, np.degrees(episode.series["pitch"]), label=name)
        bottom.plot(t, episode.series["odometer"], label=name)
    top.set_ylabel("pitch (deg)")
    bottom.set_ylabel("odometer (m)")
    bottom.set_xlabel("time (s)")
    top.legend(fontsize=8)
    top.set_title(f"{family}, episode seed {results['seed']}", fontsize=10)
    fig.tight_layout()
    trajectory = out / f"trajectory_{family}.png"
    fig.savefig(trajectory, dpi=110)
    plt.close(fig)
    return [bars, trajectory]


def write_outputs(results: dict, out: Path) -> str:
    """report.md, results.json and the plots; returns the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(results)
    (out / "report.md").write_text(table + "\n")
    serializable = {k: v for k, v in results.items() if k != "episodes_detail"}
    serializable["episodes"] = {
        family: {name: [{"seed": e.seed, **e.metrics} for e in runs] for name, runs in by_policy.items()}
        for family, by_policy in results["episodes_detail"].items()
    }
    (out / "results.json").write_text(json.dumps(serializable, indent=1))
    plot(results, out)
    return table


# ---------------------------------------------------------------- hardware


def capped(policy: Policy, env: gym.Env, max_speed: float, max_yaw_rate: float) -> Policy:
    """The policy with its speed and yaw-rate set-points capped (in SI units) for a real robot."""
    spec = env.unwrapped.task.action
    speed_cap = min(1.0, max_speed / spec.max_speed) if spec.max_speed else 0.0
    yaw_cap = min(1.0, max_yaw_rate / spec.max_yaw_rate) if spec.max_yaw_rate else 0.0

    def act(obs: np.ndarray) -> np.ndarray:
        action = np.array(policy(obs), dtype=np.float32)
        action[0] = np.clip(action[0], -speed_cap, speed_cap)
        action[1] = np.clip(action[1], -yaw_cap, yaw_cap)
        return action

    return act


def run_hardware(
    args, env_id: str, policy_name: str, policy: Policy | None, observation_set: str | None = None
) -> int:
    """Episodes on a robot behind a serial port: preflight, confirmation, watchdog, recordings.

    The environment observes what the policy was trained to observe (``observation_set``); a robot
    whose feedback cannot provide it is refused at the first reset, before anything moves.
    """
    import signal

    from xgo_gym.envs import serial_id
    from xgo_gym.errors import XgoError
    from xgo_gym.hardware import EpisodeRecorder, LoopTimer, Watchdog, preflight

    options = {"robot_profile": args.robot_profile, "feedback": args.feedback}
    if observation_set:
        options["observation_set"] = observation_set
    env = gym.make(serial_id(env_id), port=args.port, max_episode_steps=args.steps, **options)
    unwrapped = env.unwrapped
    size = getattr(policy, "observation_size", None)
    if size is not None and size != unwrapped.observation_space.shape[0]:
        env.close()
        raise XgoError(
            f"the policy observes {size} values, the environment ({unwrapped.observation_set!r}) "
            f"{unwrapped.observation_space.shape[0]}: it was trained on another observation set"
        )
    rider = unwrapped.open_robot()
    watchdog = recorder = None
    end_reason = "interrupted"
    # SIGTERM stops the robot the same way Ctrl-C does.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        state = preflight(rider, args.min_battery)
        print(f"preflight: firmware {state['firmware']}, battery {state['battery']} %, balancing")
        if not args.yes:
            answer = input(
                f"run {args.episodes} episode(s) of {policy_name} on the robot at {args.port}? [yes/no] "
            )
            if answer.strip().lower() not in ("y", "yes"):
                print("not confirmed: nothing was sent")
                return 1
        out = Path(args.out or "recordings")
        recorder = EpisodeRecorder(
            out,
            {
                "env_id": env_id,
                "policy": policy_name,
                "port": args.port,
                "preflight": state,
                "suite": SUITE_VERSION,
                "observation_set": unwrapped.observation_set,
                "feedback": args.feedback,
                "robot_profile": unwrapped.robot_profile.to_dict(),
            },
        )
        act = capped(policy or baseline_policy(env), env, args.max_speed, args.max_yaw_rate)
        watchdog = Watchdog(rider, deadline=args.watchdog)
        episodes = []
        for i in range(args.episodes):
            timer = LoopTimer()
            recorder.start()

            def before_step(timer: LoopTimer = timer) -> None:
                timer.tick()
                watchdog.kick()

            def on_step(obs, action, reward, info) -> None:
                recorder.step(obs, action, reward, None if info["stale"] else rider.latest_feedback_bytes)

            try:
                episode = run_episode(env, act, args.seed + i, "hardware", before_step, on_step)
            finally:
                watchdog.disarm()
                rider.stop()
            episodes.append(episode)
            recorder.finish(
                {
                    "seed": args.seed + i,
                    "feedback_source": unwrapped.feedback_source,
                    "end_reason": episode.end_reason,
                    "metrics": episode.metrics,
                    "timing": timer.report(),
                    "link": rider.link_counters(),
                    "watchdog_trips": watchdog.trips,
                }
            )
            timing = timer.report()
            print(
                f"episode {i}: {episode.end_reason}, {timing['steps']} steps at {timing['rate_hz']:.1f} Hz, "
                f"{timing['overruns']} overruns, jitter {timing['jitter_ms']:.1f} ms, watchdog trips {watchdog.trips}"
            )
        for metric in METRICS:
            s = summarize([e.metrics[metric] for e in episodes], metric)
            if s["n"]:
                print(f"  {metric}: {s['mean']:.3f} [{s['low']:.3f}, {s['high']:.3f}]")
        print(f"recordings: {out}")
        return 0
    except KeyboardInterrupt:
        end_reason = "interrupted (Ctrl-C or SIGTERM)"
        print("interrupted: neutral set-points sent, the episode so far is recorded")
        return 130
    except XgoError as exc:
        end_reason = f"error: {exc}"
        raise
    finally:
        try:
            if rider.link.is_open:
                rider.stop()
        except XgoError:
            pass  # the link is gone: nothing more can be sent
        finally:
            if watchdog is not None:
                watchdog.close()
            if recorder is not None and recorder.unsaved:
                recorder.finish({"end_reason": end_reason, "link": rider.link_counters()})
            try:
                env.close()
            except XgoError:
                pass


def main(argv: list[str] | None = None) -> dict:
    """Evaluate; prints the table and where the outputs went."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", action="append", default=[], help="a run folder (repeatable)")
    parser.add_argument("--env-id", default=None, help="the task (default: the run's)")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per family and policy")
    parser.add_argument("--steps", type=int, default=500, help="steps per episode (20 ms each)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the first episode")
    parser.add_argument("--families", default=",".join(FAMILIES), help="comma-separated scenario families")
    parser.add_argument("--out", default=None, help="output folder (hardware: recordings folder)")
    parser.add_argument("--policy", default=None, help="an exported policy file (train/export.py)")
    parser.add_argument("--backend", default="sim", choices=("sim", "serial"), help="serial: a real robot")
    parser.add_argument("--port", default=None, help="serial device or pyserial URL (--backend serial)")
    parser.add_argument("--yes", action="store_true", help="do not ask the operator to confirm")
    parser.add_argument("--max-speed", type=float, default=0.3, help="hardware speed cap, m/s")
    parser.add_argument("--max-yaw-rate", type=float, default=1.0, help="hardware yaw-rate cap, rad/s")
    parser.add_argument("--min-battery", type=int, default=30, help="preflight battery threshold, %%")
    parser.add_argument(
        "--watchdog", type=float, default=0.06, help="neutral set-points after this loop stall, s"
    )
    parser.add_argument(
        "--robot-profile", default=None, help="hardware: the robot's profile (xgo-gym probe); default shipped"
    )
    parser.add_argument(
        "--observation-set",
        default=None,
        choices=("stream", "documented"),
        help="what the baseline observes (a trained policy observes what it was trained on)",
    )
    parser.add_argument(
        "--feedback",
        default="auto",
        choices=("stream", "polled", "auto"),
        help="hardware: where feedback comes from (auto: the stream if it matches the profile, else polling)",
    )
    args = parser.parse_args(argv)

    families = [f for f in args.families.split(",") if f]
    unknown = set(families) - set(FAMILIES)
    if unknown:
        raise SystemExit(f"unknown families {sorted(unknown)}; known: {', '.join(FAMILIES)}")
    env_id = args.env_id
    policies: dict[str, Policy | None] = {"baseline": None}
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
    env_id = env_id or "XGO/RiderBalance-v0"
    if args.backend == "serial":
        if not args.port:
            raise SystemExit("--backend serial needs --port (e.g. /dev/ttyAMA0)")
        name, policy = list(policies.items())[-1]
        from xgo_gym.errors import XgoError

        observation_set = observation_sets.get(name) or args.observation_set
        if args.observation_set and observation_set != args.observation_set:
            raise SystemExit(
                f"{name} was trained on the {observation_set!r} observation set, not {args.observation_set!r}: "
                "a policy observes what it was trained on"
            )
        try:
            status = run_hardware(args, env_id, name, policy, observation_set)
        except XgoError as exc:  # a vanished port, a robot that will not balance, ...
            raise SystemExit(f"hardware evaluation stopped: {exc}") from None
        raise SystemExit(status)
    if args.episodes < 1 or args.steps < 1:
        raise SystemExit(f"--episodes and --steps must be at least 1, got {args.episodes} and {args.steps}")
    results = evaluate(env_id, policies, args.episodes, args.steps, args.seed, families, trained_with)
    out = Path(args.out) if args.out else (Path(args.run[0]) / "eval" if args.run else Path("eval"))
    table = write_outputs(results, out)
    print(table)
    for name in list(policies)[1:]:
        found = wins(results, name, "baseline")
        verdict = ", ".join(f"{m} ({f})" for f, m in found) if found else "nothing"
        print(f"\n{name} beats the baseline, with non-overlapping 95 % intervals, on: {verdict}")
    print(f"\nreport: {out / 'report.md'}, data: {out / 'results.json'}, plots: {out}/*.png")
    return results


if __name__ == "__main__":
    main()
