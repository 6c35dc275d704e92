# Export a trained run's policy for the robot: one JSON file, run by xgo_gym.deploy with numpy only.
"""Export a run's policy as plain data (weights, activation, normalization, action bounds).

    python train/export.py runs/RiderBalance-v0__ppo__1__... [--out policy.json]

The exported policy is checked against SB3's own deterministic ``predict`` on observations from
the environment; the largest difference is printed, and the export fails if it exceeds 1e-4.
Load the file on the robot with ``xgo_gym.deploy.ExportedPolicy.load``: no SB3, no torch, no pickle.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.deploy import ExportedPolicy
from xgo_gym.errors import RunFolderError
from xgo_gym.runs import load_run, run_env_kwargs

TOLERANCE = 1e-4


def linear_layers(module: torch.nn.Module) -> list[torch.nn.Linear]:
    """The Linear layers of a Sequential, in order."""
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def activation_name(module: torch.nn.Module) -> str:
    """``tanh`` or ``relu``: the activation between a Sequential's layers."""
    kinds = {type(m) for m in module.modules()} & {torch.nn.Tanh, torch.nn.ReLU}
    if len(kinds) != 1:
        raise SystemExit(f"cannot export a network with activations {kinds or 'none'}")
    return "tanh" if kinds == {torch.nn.Tanh} else "relu"


def export(run_dir: Path) -> ExportedPolicy:
    """Build the exported policy of a run (our own SB3 zip: load only runs you made)."""
    model, config, norm, model_path = load_run(run_dir)
    algo = config["args"]["algo"]
    if algo == "ppo":
        hidden, head, squash = model.policy.mlp_extractor.policy_net, model.policy.action_net, False
    else:
        hidden, head, squash = model.policy.actor.latent_pi, model.policy.actor.mu, True
    layers = [
        (layer.weight.detach().double().numpy(), layer.bias.detach().double().numpy())
        for layer in linear_layers(hidden) + [head]
    ]
    space = model.action_space
    policy = ExportedPolicy(
        layers,
        activation_name(hidden),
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


def largest_difference(policy: ExportedPolicy, model, norm: dict, env_id: str, steps: int = 300) -> float:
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


def main(argv: list[str] | None = None) -> Path:
    """Export and verify; returns the written file."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a run folder made by train/train.py")
    parser.add_argument("--out", default=None, help="output file (default: <run>/policy.json)")
    args = parser.parse_args(argv)
    run_dir = Path(args.run)
    try:
        policy, model, norm = export(run_dir)
    except RunFolderError as exc:
        raise SystemExit(str(exc)) from None
    difference = largest_difference(policy, model, norm, policy.metadata["env_id"])
    if difference > TOLERANCE:
        raise SystemExit(f"exported policy differs from SB3's by {difference:.2e} (> {TOLERANCE:g})")
    out = Path(args.out) if args.out else run_dir / "policy.json"
    policy.save(out)
    print(
        f"wrote {out} ({out.stat().st_size} bytes); largest difference from SB3's predict: {difference:.2e}"
    )
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
