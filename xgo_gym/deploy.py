"""Running an exported policy: plain data in, actions out, with neither SB3 nor pickle.

``train/export.py`` writes a trained policy as one JSON file: the actor network's weights, its
activation, the observation normalization statistics and the action bounds. This module reads it
and evaluates the network with numpy, so that what runs on the robot's Raspberry Pi needs neither
stable-baselines3 nor torch, and loading a file can never execute code.

    from xgo_gym.deploy import ExportedPolicy
    policy = ExportedPolicy.load("policy.json")
    action = policy(observation)            # float32, shape (3,)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.errors import PolicyFileError
from xgo_gym.files import read_user_json

FORMAT = "xgo_gym.mlp_policy/1"
_ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}


class ExportedPolicy:
    """A deterministic MLP policy with its observation normalization.

    Args:
        layers: (weight, bias) pairs; weight has shape (out, in).
        activation: ``"tanh"`` or ``"relu"``, between hidden layers.
        squash: apply ``tanh`` to the output (SAC) before scaling to the action bounds.
        obs_mean, obs_var, epsilon, clip_obs: VecNormalize's statistics.
        action_low, action_high: the action space's bounds.
        metadata: anything else the file carries (env id, algorithm, observation layout).
    """

    def __init__(
        self,
        layers: list[tuple[np.ndarray, np.ndarray]],
        activation: str,
        squash: bool,
        obs_mean: np.ndarray,
        obs_var: np.ndarray,
        epsilon: float,
        clip_obs: float,
        action_low: np.ndarray,
        action_high: np.ndarray,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        if activation not in _ACTIVATIONS:
            raise PolicyFileError(f"unknown activation {activation!r}")
        self.layers = layers
        self.activation = activation
        self._activate = _ACTIVATIONS[activation]
        self.squash = squash
        self.obs_mean = obs_mean
        with np.errstate(invalid="ignore"):
            self.obs_std = np.sqrt(obs_var + epsilon)
        self.clip_obs = clip_obs
        self.action_low = action_low
        self.action_high = action_high
        self.metadata = metadata or {}

    @property
    def observation_set(self) -> str:
        """The observation set the policy was trained on (``"stream"`` for files that predate sets)."""
        return str(self.metadata.get("observation_set", "stream"))

    @property
    def observation_size(self) -> int:
        """Length of the observation vector the policy expects."""
        return self.layers[0][0].shape[1]

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """The action for one observation."""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape != (self.observation_size,):
            raise ValueError(f"observation must have shape ({self.observation_size},), got {obs.shape}")
        x = np.clip((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            x = weight @ x + bias
            if i < last:
                x = self._activate(x)
        if self.squash:
            x = self.action_low + 0.5 * (np.tanh(x) + 1.0) * (self.action_high - self.action_low)
        return np.clip(x, self.action_low, self.action_high).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """The policy as plain data (the JSON file's content)."""
        return {
            "format": FORMAT,
            "activation": self.activation,
            "squash": self.squash,
            "layers": [{"weight": w.tolist(), "bias": b.tolist()} for w, b in self.layers],
            "obs_mean": self.obs_mean.tolist(),
            "obs_var": (self.obs_std**2).tolist(),
            "epsilon": 0.0,
            "clip_obs": self.clip_obs,
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "metadata": self.metadata,
        }

    def save(self, path: str | Path) -> None:
        """Write the policy as JSON."""
        Path(path).write_text(json.dumps(self.to_dict()))

    @classmethod
    def from_dict(cls, data: Any) -> ExportedPolicy:
        """Build a policy from plain data, checking every field."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise PolicyFileError(f"not an exported xgo_gym policy (format {found!r}, expected {FORMAT!r})")
        try:
            layers = [
                (np.asarray(layer["weight"], dtype=np.float64), np.asarray(layer["bias"], dtype=np.float64))
                for layer in data["layers"]
            ]
            vectors = {
                key: np.asarray(data[key], dtype=np.float64)
                for key in ("obs_mean", "obs_var", "action_low", "action_high")
            }
            policy = cls(
                layers,
                data["activation"],
                bool(data["squash"]),
                vectors["obs_mean"],
                vectors["obs_var"],
                float(data["epsilon"]),
                float(data["clip_obs"]),
                vectors["action_low"],
                vectors["action_high"],
                dict(data.get("metadata", {})),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"malformed policy file: {exc}") from None
        _check_shapes(policy)
        return policy

    @classmethod
    def load(cls, path: str | Path) -> ExportedPolicy:
        """Read a policy file written by ``train/export.py``."""
        return cls.from_dict(read_user_json(path, PolicyFileError, "policy file"))


def _check_shapes(policy: ExportedPolicy) -> None:
    if not policy.layers:
        raise PolicyFileError("a policy has at least one layer")
    width = policy.layers[0][0].shape[1] if policy.layers[0][0].ndim == 2 else -1
    for i, (weight, bias) in enumerate(policy.layers):
        if weight.ndim != 2 or bias.shape != (weight.shape[0],) or weight.shape[1] != width:
            raise PolicyFileError(f"layer {i} has inconsistent shapes {weight.shape} and {bias.shape}")
        if not (np.all(np.isfinite(weight)) and np.all(np.isfinite(bias))):
            raise PolicyFileError(f"layer {i} holds non-finite weights")
        width = weight.shape[0]
    if policy.obs_mean.shape != (policy.observation_size,) or policy.obs_std.shape != (
        policy.observation_size,
    ):
        raise PolicyFileError("normalization statistics do not match the observation size")
    # A variance below zero (or NaN) would make every action NaN: refuse the file instead.
    if not (
        np.all(np.isfinite(policy.obs_mean))
        and np.all(np.isfinite(policy.obs_std))
        and np.all(policy.obs_std > 0)
    ):
        raise PolicyFileError("normalization statistics must be finite, with obs_var + epsilon > 0")
    if not (np.isfinite(policy.clip_obs) and policy.clip_obs > 0):
        raise PolicyFileError(f"clip_obs must be a positive number, got {policy.clip_obs}")
    if not (np.all(np.isfinite(policy.action_low)) and np.all(policy.action_low < policy.action_high)):
        raise PolicyFileError("action bounds must be finite with low < high")
    if policy.action_low.shape != (width,) or policy.action_high.shape != (width,):
        raise PolicyFileError("action bounds do not match the network's output")
