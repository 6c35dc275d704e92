"""The XGO Rider environment: set-point actions, decoded-feedback observations."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from xgo_gym.envs.backends import SerialBackend, SimBackend
from xgo_gym.envs.rewards import REWARD_TERMS, RewardInputs
from xgo_gym.envs.tasks import RANDOMIZATION_RANGES, TaskFileError, TaskSpec, load_task
from xgo_gym.errors import LinkDisconnectedError, LinkError, XgoError
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.link.faults import FaultProfile
from xgo_gym.protocol.feedback import Feedback
from xgo_gym.rider import FEEDBACK_PERIOD
from xgo_gym.sim.model import WHEEL_RADIUS

#: (name, size, low, high) of each observation field, in order.
OBSERVATION_FIELDS: tuple[tuple[str, int, float, float], ...] = (
    ("pitch", 1, -math.pi / 2, math.pi / 2),
    ("roll", 1, -math.pi / 2, math.pi / 2),
    ("gyro", 3, -35.0, 35.0),
    ("accel", 3, -80.0, 80.0),
    ("wheel_speeds", 2, -80.0, 80.0),
    ("legs", 2, -2.0, 2.0),
    ("odometer", 1, -50.0, 50.0),
    ("command", 2, -10.0, 10.0),
    ("previous_action", 3, -1.0, 1.0),
)


def _limit(action: float, previous: float, max_change: float) -> float:
    """``action`` clipped to [-1, 1], then to within ``max_change`` of ``previous``."""
    a = 1.0 if action > 1.0 else -1.0 if action < -1.0 else action
    low, high = previous - max_change, previous + max_change
    return high if a > high else low if a < low else a


def _structure() -> dict[str, slice]:
    structure, start = {}, 0
    for name, size, _, _ in OBSERVATION_FIELDS:
        structure[name] = slice(start, start + size)
        start += size
    return structure


class RiderEnv(gym.Env):
    r"""
    ## Description

    The XGO Rider, a 560 g two-wheel-legged robot, balanced by its own driver board. The policy
    does what a host computer does on the real robot: it writes set-point registers over the XGO
    serial protocol (forward speed 0x30, yaw rate 0x32, body height 0x35) and observes the decoded
    50 Hz feedback packets. Behind the protocol sits the virtual Rider (a MuJoCo model driven by an
    emulation of the driver board; the default) or a real robot on a serial port. The task --
    rewards, commands, randomization, episode length -- comes from a file in ``envs/``:

    | id | task file | what |
    |---|---|---|
    | `XGO/RiderBalance-v0` | `rider_balance_v0.toml` | stay upright and hold position under pushes, payload and slopes |
    | `XGO/RiderVelocity-v0` | `rider_velocity_v0.toml` | track resampled forward-speed and yaw-rate commands |

    ## Action Space

    `Box(-1, 1, (3,), float32)`, each step clipped to the box, then rate-limited to change by at
    most `action.max_change` per step (0.25), then quantized by the protocol (one LSB is 11.8 mm/s,
    2.8 °/s, 0.24 mm):

    | index | set-point | register | at -1 | at +1 |
    |---|---|---|---|---|
    | 0 | forward speed | 0x30 | `-action.max_speed` (0.3 m/s balance, 1.0 m/s velocity) | `+max_speed` |
    | 1 | yaw rate, left positive | 0x32 | `-action.max_yaw_rate` (1.0 / 3.0 rad/s) | `+max_yaw_rate` |
    | 2 | body height | 0x35 | `action.height_range[0]` (0.070 m, nominal scale) | `height_range[1]` (0.110 m) |

    Action 0 is neutral: standing still at middle height. A NaN or infinite action sends neutral
    set-points and raises `ValueError`. One step writes the set-points and waits for the next
    feedback packet: 20 ms, simulated or real.

    ## Observation Space

    `Box(float32, (18,))`, built only from what the robot reports (decoded feedback), the task's
    command and the previous (rate-limited) action; values are clipped into the bounds below.
    `env.unwrapped.observation_structure` maps names to slices.

    | slice | name | unit | bounds |
    |---|---|---|---|
    | 0 | pitch (positive leaning forward) | rad | ±π/2 |
    | 1 | roll (positive left side up) | rad | ±π/2 |
    | 2:5 | gyroscope x, y, z | rad/s | ±35 |
    | 5:8 | accelerometer x, y, z | m/s² | ±80 |
    | 8:10 | wheel speeds left, right (forward positive) | rad/s | ±80 |
    | 10:12 | leg servo angles left, right | rad | ±2 |
    | 12 | odometer since reset | m | ±50 |
    | 13:15 | command: forward speed, yaw rate | m/s, rad/s | ±10 |
    | 15:18 | previous action | - | ±1 |

    Simulator-only truth (position, true velocity) is in `info`, never in the observation.

    ## Rewards

    The sum of the task file's weighted terms (`xgo_gym/envs/rewards.py`); each weighted term is in
    `info["reward_<name>"]` and they add up exactly to the reward. Tracking terms are multiplied by
    an uprightness gate `exp(-(tilt / upright_gate_sigma)²)`. Speed is measured as the robot
    measures it: wheel radius × (mean wheel speed + pitch rate).

    | term | value | balance weight | velocity weight |
    |---|---|---|---|
    | `alive` | 1 | 0.5 | 0.2 |
    | `upright` | exp(-(pitch² + roll²) / σ²) | 1.0 (σ 0.08) | 0.3 (σ 0.15) |
    | `hold_position` | gate · exp(-(odometer / σ)²) | 1.0 (σ 0.25 m) | - |
    | `drift` | -\|odometer\| (m) | 4.0 | - |
    | `track_speed` | gate · exp(-((v - v_cmd) / σ)²) | - | 1.5 (σ 0.15 m/s) |
    | `track_yaw_rate` | gate · exp(-((ω - ω_cmd) / σ)²) | 0.3 (σ 0.5) | 0.8 (σ 0.4 rad/s) |
    | `action_rate` | -‖a - a_prev‖² | 0.1 | 0.5 |

    ## Starting State

    Simulation: the board powers on anew with the robot standing at the origin, heading uniform in
    [-π, π], then given a forward speed and a pitch rate drawn from `initial_speed` and
    `initial_pitch_rate`, with the episode's randomized physics. Hardware: no teleporting --
    neutral set-points, wait until the status register says balancing (`RobotNotReadyError` after
    `ready_timeout`), then zero heading and odometer (0x06).

    ## Episode End

    Terminated when the board reports a fall (status 0x00) or |pitch| or |roll| exceeds
    `termination.max_tilt` (0.6 rad). Truncated by `TimeLimit` after `max_episode_steps` (1000 =
    20 s), or after `max_missing_packets` consecutive steps without feedback (then
    `info["end_reason"]` says so). A termination and a loss of feedback both send neutral
    set-points.

    ## Arguments

    `gym.make("XGO/RiderVelocity-v0", **kwargs)`:

    | parameter | type | default | description |
    |---|---|---|---|
    | `task` | str or path | per id | a task file name in `envs/` or a path to one |
    | `backend` | `"sim"` or `"serial"` | `"sim"` | the virtual Rider, or a real robot |
    | `port` | str | None | serial device or pyserial URL (`backend="serial"`) |
    | `baudrate` | int | 115200 | serial line speed |
    | `scene` | str | task's | `"flat"`, `"slope"` or `"rough"` (simulation) |
    | `randomize` | bool | True | False: the deterministic evaluation mode, nominal physics, no pushes, no initial perturbation |
    | `randomization` | dict | None | overrides of the task's `[randomization]` entries |
    | `wire_time` | bool | False | simulation charges each byte its 115200-baud line time |
    | `feedback_timeout` | float | 0.05 | s to wait for a feedback packet before the step is stale |
    | `max_missing_packets` | int | 10 | consecutive stale steps that end the episode |
    | `ready_timeout` | float | 10.0 | s a hardware reset waits for the robot to balance |
    | `render_mode` | str | None | `"rgb_array"` (headless, `MUJOCO_GL=egl`) or `"human"` (viewer) |
    | `width`, `height` | int | 480, 360 | `rgb_array` frame size |
    | `camera` | str | `"follow"` | the MJCF camera to render from |
    | `faults` | dict | None | simulation only: a fault profile for the link (`drop`, `flip`, `duplicate`, `burst`, `burst_length`, `delay`, `delay_time`, `disconnect_after`, `seed`; see `xgo_gym/link/faults.py`) |

    ## Version History

    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": int(round(1 / FEEDBACK_PERIOD))}

    def __init__(
        self,
        task: str = "rider_balance_v0",
        backend: str = "sim",
        port: str | None = None,
        baudrate: int = DEFAULT_BAUDRATE,
        scene: str | None = None,
        randomize: bool = True,
        randomization: dict[str, Any] | None = None,
        wire_time: bool = False,
        feedback_timeout: float = 2.5 * FEEDBACK_PERIOD,
        max_missing_packets: int = 10,
        ready_timeout: float = 10.0,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        camera: str = "follow",
        faults: dict[str, Any] | None = None,
    ) -> None:
        self.task: TaskSpec = load_task(task)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise XgoError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        if backend == "sim":
            try:
                profile = FaultProfile.from_dict(faults) if faults else None
            except (TypeError, ValueError) as exc:
                raise XgoError(f"invalid fault profile: {exc}") from None
            self.backend = SimBackend(
                scene or self.task.scene,
                wire_time=wire_time,
                render_size=(width, height),
                camera=camera,
                faults=profile,
            )
        elif backend == "serial":
            if faults:
                raise XgoError('faults are injected in simulation only (backend="sim")')
            if render_mode is not None:
                raise XgoError('render_mode needs backend="sim": a real robot is filmed, not rendered')
            self.backend = SerialBackend(port, baudrate, ready_timeout)
        else:
            raise XgoError(f'backend must be "sim" or "serial", got {backend!r}')
        self.randomization = self._effective_randomization(randomize, randomization)
        self.feedback_timeout = float(feedback_timeout)
        self.max_missing_packets = int(max_missing_packets)

        self.observation_structure = _structure()
        low = np.concatenate([np.full(size, lo) for _, size, lo, _ in OBSERVATION_FIELDS])
        high = np.concatenate([np.full(size, hi) for _, size, _, hi in OBSERVATION_FIELDS])
        self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._obs_low, self._obs_high = self.observation_space.low, self.observation_space.high

        action = self.task.action
        self._height_mid = 0.5 * (action.height_range[0] + action.height_range[1])
        self._height_half = 0.5 * (action.height_range[1] - action.height_range[0])
        self._reward_terms = [
            (term.name, term.weight, REWARD_TERMS[term.name].function, term.params)
            for term in self.task.rewards
        ]
        self.rider = None
        self._previous_action = (0.0, 0.0, 0.0)
        self._command = (0.0, 0.0)
        self._command_steps_left = 0
        self._missing = 0
        self._odometer_origin = 0.0

    def _effective_randomization(self, randomize: bool, overrides: dict[str, Any] | None) -> dict[str, Any]:
        chosen = dict(self.task.randomization) if randomize else {}
        for key, value in (overrides or {}).items():
            if key == "push_probability":
                if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                    raise TaskFileError(f"randomization push_probability must be in [0, 1], got {value!r}")
                chosen[key] = float(value)
            elif key in RANDOMIZATION_RANGES:
                span = (value, value) if isinstance(value, (int, float)) else tuple(value)
                if len(span) != 2 or not span[0] <= span[1]:
                    raise TaskFileError(f"randomization {key} must be a number or [low, high], got {value!r}")
                chosen[key] = (float(span[0]), float(span[1]))
            else:
                raise TaskFileError(
                    f"unknown randomization {key!r}; known: {', '.join(RANDOMIZATION_RANGES)}, push_probability"
                )
        return chosen

    # ------------------------------------------------------------------ Gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.rider is None:
            self.rider = self.backend.open()
        self.backend.reset(self.np_random, self.randomization)
        self._previous_action = (0.0, 0.0, 0.0)
        self._send_action(self._previous_action)
        self._missing = 0
        self._sample_command()
        feedback = self.rider.next_feedback(max(self.feedback_timeout, 0.2))
        if feedback is None:
            raise XgoError("no feedback packet arrived after reset: is the robot powered and connected?")
        self._odometer_origin = feedback.odometer if math.isfinite(feedback.odometer) else 0.0
        self._feedback = feedback
        observation = self._observe(feedback)
        info = {**self.backend.truth(), "command": self._command}
        if self.render_mode == "human":
            self.render()
        return observation, info

    def step(self, action):
        values = np.asarray(action, dtype=np.float64)
        if values.shape != (3,):
            self._stop()
            raise ValueError(f"action must have shape (3,), got {values.shape}")
        values = values.tolist()
        total = values[0] + values[1] + values[2]
        if not math.isfinite(total) or total != total:
            self._stop()
            raise ValueError(f"action must be finite, got {values}: neutral set-points were sent")
        limit = self.task.action.max_change
        previous = self._previous_action
        applied = tuple(_limit(a, p, limit) for a, p in zip(values, previous))
        try:
            self._send_action(applied)
            pushed = self.backend.disturb(self.np_random)
            feedback = self.rider.next_feedback(self.feedback_timeout)
        except LinkError as exc:
            self._stop()
            raise LinkDisconnectedError(
                f"the link to the robot failed mid-episode ({exc}); neutral set-points were attempted"
            ) from exc
        stale = feedback is None
        if stale:
            self._missing += 1
            feedback = self._feedback
        else:
            self._missing = 0
            self._feedback = feedback
        self._command_steps_left -= 1
        if self._command_steps_left <= 0:
            self._sample_command()

        reward_inputs = self._reward_inputs(feedback, applied, previous)
        reward = 0.0
        info: dict[str, Any] = {}
        for name, weight, function, params in self._reward_terms:
            value = weight * function(reward_inputs, **params)
            info["reward_" + name] = value
            reward += value
        self._previous_action = applied
        observation = self._observe(feedback)

        tilt = max(abs(feedback.pitch), abs(feedback.roll))
        terminated = bool(feedback.status == 0 or tilt > self.task.max_tilt)
        truncated = False
        if self._missing > self.max_missing_packets:
            self._stop()
            truncated = True
            info["end_reason"] = f"no feedback for {self._missing} consecutive steps"
        elif terminated:
            self._stop()  # a robot that has fallen or tilted too far gets no more speed
            info["end_reason"] = "fallen" if feedback.status == 0 else "tilt limit"
        info.update(self.backend.truth())
        info["stale"] = stale
        info["command"] = self._command
        info["applied_action"] = applied
        info["speed"] = reward_inputs.speed
        if pushed:
            info["push_impulse"] = pushed
        if stale or truncated:
            info["link"] = self.rider.link_counters()
            faults = self.backend.fault_counters()
            if faults is not None:
                info["faults"] = faults
        if self.render_mode == "human":
            self.render()
        return observation, reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('render() called without a render_mode; pass render_mode="rgb_array"')
            return None
        if self.rider is None:
            raise XgoError("call reset() before render()")
        return self.backend.render(self.render_mode)

    def close(self):
        self.backend.close()
        self.rider = None

    # ------------------------------------------------------------------ internals

    def _send_action(self, action: tuple[float, float, float]) -> None:
        spec = self.task.action
        rider = self.rider
        rider.set_speed(action[0] * spec.max_speed)
        rider.set_yaw_rate(action[1] * spec.max_yaw_rate)
        rider.set_height(self._height_mid + action[2] * self._height_half)

    def _stop(self) -> None:
        """Send neutral set-points if the link still works (a failed link is reported elsewhere)."""
        if self.rider is not None and self.rider.link.is_open:
            try:
                self.rider.stop()
            except LinkError:
                pass

    def _sample_command(self) -> None:
        spec = self.task.command
        rng = self.np_random
        self._command = (
            float(rng.uniform(*spec.speed_range)),
            float(rng.uniform(*spec.yaw_rate_range)),
        )
        seconds = float(rng.uniform(*spec.resample_seconds))
        self._command_steps_left = max(1, round(seconds / FEEDBACK_PERIOD))

    def _reward_inputs(self, fb: Feedback, action, previous) -> RewardInputs:
        tilt = max(abs(fb.pitch), abs(fb.roll))
        sigma = self.task.upright_gate_sigma
        return RewardInputs(
            pitch=fb.pitch,
            roll=fb.roll,
            speed=WHEEL_RADIUS * (0.5 * (fb.left_wheel_speed + fb.right_wheel_speed) + fb.gyro_y),
            yaw_rate=fb.gyro_z,
            odometer=fb.odometer - self._odometer_origin,
            command_speed=self._command[0],
            command_yaw_rate=self._command[1],
            action=action,
            previous_action=previous,
            upright_gate=math.exp(-((tilt / sigma) ** 2)),
        )

    def _observe(self, fb: Feedback) -> np.ndarray:
        values = (
            fb.pitch,
            fb.roll,
            fb.gyro_x,
            fb.gyro_y,
            fb.gyro_z,
            fb.accel_x,
            fb.accel_y,
            fb.accel_z,
            fb.left_wheel_speed,
            fb.right_wheel_speed,
            fb.left_leg,
            fb.right_leg,
            fb.odometer - self._odometer_origin,
            self._command[0],
            self._command[1],
            *self._previous_action,
        )
        obs = np.array(values, dtype=np.float32)
        total = sum(values)
        if total != total:  # a NaN somewhere: a field the feedback source does not report
            np.nan_to_num(obs, copy=False, nan=0.0)
        np.clip(obs, self._obs_low, self._obs_high, out=obs)
        return obs
