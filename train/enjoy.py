# Watch a trained policy: one episode on screen, or as an mp4 with the reference controller beside it.
"""Watch one episode of a trained policy (on screen, or to a video file).

    python train/enjoy.py runs/RiderBalance-v1__ppo__1__...                    # a MuJoCo window
    python train/enjoy.py RUN --family pushes --out pushes.mp4                 # a file, headless

With ``--out`` the episode is filmed beside the reference controller's on the same seed, captioned with the
command, the measured speed, the tilt and any push (``xgo_gym.evaluation.videos``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from xgo_gym.errors import XgoError
from xgo_gym.evaluation.suite import EPISODE_STEPS, FAMILIES, FIRST_SEED, family_env, run_episode
from xgo_gym.evaluation.videos import record_episode, side_by_side, write_video
from xgo_gym.runs import load_run_policy, read_run_config, run_env_kwargs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a run folder (train/train.py)")
    parser.add_argument("--family", default="nominal", choices=sorted(FAMILIES), help="scenario family")
    parser.add_argument("--seed", type=int, default=FIRST_SEED, help="the episode's seed")
    parser.add_argument("--steps", type=int, default=EPISODE_STEPS, help="steps (20 ms each)")
    parser.add_argument("--out", default=None, help="write an mp4 here instead of opening a window")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    run = Path(args.run)
    try:
        config = read_run_config(run)
        policy = load_run_policy(run)
        env_id, env_kwargs = config["args"]["env_id"], run_env_kwargs(config)
        if args.out:
            reference = record_episode(
                env_id, "reference", None, args.seed, args.family, args.steps, env_kwargs
            )
            trained = record_episode(env_id, run.name, policy, args.seed, args.family, args.steps, env_kwargs)
            print(f"written: {write_video(side_by_side(reference, trained), Path(args.out))}")
            return 0
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise SystemExit("no display to open a window on: give --out FILE.mp4 for a video instead")
        env = family_env(env_id, args.family, args.steps, env_kwargs, render_mode="human")
        episode = run_episode(env, policy, args.seed, args.family)
        env.close()
    except XgoError as exc:
        raise SystemExit(str(exc)) from None
    print(", ".join(f"{k} {v:.3g}" for k, v in episode.metrics.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
