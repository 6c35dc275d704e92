"""The hardware evaluation loop: the suite's episodes on a robot behind a serial port, safely."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np

from xgo_gym.evaluation.statistics import summarize
from xgo_gym.evaluation.suite import (
    SUITE_VERSION,
    Policy,
    metrics_of,
    pass_through_policy,
    run_episode,
    telemetry_logger,
)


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
    args,
    env_id: str,
    policy_name: str,
    policy: Policy | None,
    observation_set: str | None = None,
    telemetry=None,
) -> int:
    """Episodes on a robot behind a serial port: preflight, confirmation, watchdog, recordings.

    The environment observes what the policy was trained to observe (``observation_set``); a robot
    whose feedback cannot provide it is refused at the first reset, before anything moves.
    """
    from xgo_gym.envs import serial_id
    from xgo_gym.errors import XgoError
    from xgo_gym.hardware import EpisodeRecorder, Watchdog, preflight, stop_on_signals

    options = {"robot_profile": args.robot_profile, "feedback": args.feedback, "baudrate": args.baud}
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
    stop_on_signals()
    try:
        state = preflight(rider, args.min_battery, args.firmware_prefix)
        print(
            f"preflight: firmware {state['firmware'] or 'unreadable'}, battery {state['battery']} %, balancing"
        )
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
                "baudrate": rider.link.baudrate,
                "preflight": state,
                "suite": SUITE_VERSION,
                "observation_set": unwrapped.observation_set,
                "feedback": args.feedback,
                "robot_profile": unwrapped.robot_profile.to_dict(),
            },
        )
        act = capped(policy or pass_through_policy(env), env, args.max_speed, args.max_yaw_rate)
        watchdog = Watchdog(rider, deadline=args.watchdog)
        episodes = []
        for i in range(args.episodes):
            episode, timing = _hardware_episode(env, act, i, args, recorder, watchdog, telemetry, policy_name)
            episodes.append(episode)
            print(
                f"episode {i}: {episode.end_reason}, {timing['steps']} steps at {timing['rate_hz']:.1f} Hz, "
                f"{timing['overruns']} overruns, jitter {timing['jitter_ms']:.1f} ms, watchdog trips {watchdog.trips}"
            )
        for metric in metrics_of(env_id):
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
            if telemetry is not None:
                telemetry.close()
            try:
                env.close()
            except XgoError:
                pass


def _hardware_episode(env, act, index: int, args, recorder, watchdog, telemetry, policy_name: str):
    """One episode on the robot: the watchdog kicked before each step, every step recorded and shown
    on the status line (and in the telemetry), neutral set-points at its end, whatever ends it.
    Returns the episode and its loop timing."""
    from xgo_gym.hardware import LoopTimer, StatusLine

    unwrapped = env.unwrapped
    rider = unwrapped.rider
    timer = LoopTimer()
    status = StatusLine(args.episodes, args.steps)
    log = None
    if telemetry is not None:
        telemetry.start_episode(f"hardware/{policy_name}/episode_{index:03d}")
        log = telemetry_logger(env, telemetry)
    stale = 0

    def before_step() -> None:
        timer.tick()
        watchdog.kick()

    def on_step(obs, action, reward, info) -> None:
        nonlocal stale
        recorder.step(obs, action, reward, None if info["stale"] else rider.latest_feedback_bytes)
        if log is not None:
            log(obs, action, reward, info)
        stale += bool(info["stale"])
        feedback = rider.latest_feedback
        status.update(
            episode=index,
            step=len(timer.starts),
            rate_hz=timer.recent_rate_hz(),
            stale=stale,
            tilt_deg=math.degrees(math.hypot(float(info["pitch"]), float(info["roll"]))),
            battery=None if feedback is None else feedback.battery,
            trips=watchdog.trips,
        )

    recorder.start()
    try:
        episode = run_episode(
            env, act, args.seed + index, "hardware", before_step, on_step, recorder.observe_reset
        )
    finally:
        status.close()
        watchdog.disarm()
        rider.stop()
    timing = timer.report()
    recorder.finish(
        {
            "seed": args.seed + index,
            "feedback_source": unwrapped.feedback_source,
            "write_type": rider.write_type,  # the profile's first, or the one the client fell back to
            "end_reason": episode.end_reason,
            "metrics": episode.metrics,
            "timing": timing,
            "link": rider.link_counters(),
            "watchdog_trips": watchdog.trips,
        }
    )
    return episode, timing
