"""The XGO Rider environment: set-point actions, decoded-feedback observations.

Over 500 lines: a quarter of them are :class:`RiderEnv`'s docstring, the env's full reference in
Gymnasium's MuJoCo style; the rest is one env's step, built from named helpers.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from xgo_gym.calibration.fit_file import load_calibration
from xgo_gym.checks import is_finite_number
from xgo_gym.envs.backends import make_backend
from xgo_gym.envs.estimators import StockMotionEstimator
from xgo_gym.envs.observations import (
    OBSERVATION_SETS,
    host_estimates,
    needed_fields,
    observation_groups,
    observed_fields,
)
from xgo_gym.envs.rewards import REWARD_TERMS, RewardInputs, upright_gate
from xgo_gym.envs.tasks import Randomization, TaskSpec, load_task
from xgo_gym.errors import ActionError, FeedbackError, LinkDisconnectedError, LinkError, XgoError
from xgo_gym.geometry import TRACK_WIDTH, WHEEL_RADIUS, wheel_travel
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.protocol.feedback import Feedback, values_of
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
from xgo_gym.protocol.registers import RiderMode
from xgo_gym.rider import FEEDBACK_PERIOD, FEEDBACK_SOURCES

#: Why an episode ended, as ``info["end_reason"]`` says it.
END_FALLEN = "fallen"
END_TILT = "tilt limit"
END_TIME_LIMIT = "time limit"


def limit_action(action: float, previous: float, max_change: float) -> float:
    """``action`` clipped to [-1, 1], then to within ``max_change`` of ``previous``."""
    a = 1.0 if action > 1.0 else -1.0 if action < -1.0 else action
    low, high = previous - max_change, previous + max_change
    return high if a > high else low if a < low else a


def beyond_deadzone(action: float, zone: float) -> float:
    """``action`` with [-zone, zone] sent as neutral and the rest stretched back over [-1, 1]."""
    if action > zone:
        return (action - zone) / (1.0 - zone)
    if action < -zone:
        return (action + zone) / (1.0 - zone)
    return 0.0


class RiderEnv(gym.Env):
    r"""
    ## Description

    The XGO Rider, a 578 g two-wheel-legged robot, balanced by its own driver board. The policy
    does what a host computer does on the real robot: it writes set-point registers over the XGO
    serial protocol (forward speed 0x30, yaw rate 0x32, body height 0x35) and observes the decoded
    50 Hz feedback packets. Behind the protocol sits the virtual Rider (a MuJoCo model driven by an
    emulation of the driver board; the default) or a real robot on a serial port. The task --
    rewards, commands, randomization, episode length -- comes from a file in ``envs/``:

    | id | task file | what |
    |---|---|---|
    | `XGO/RiderBalance-v1` | `rider_balance_v1.toml` | stay upright and hold position under pushes, payload and slopes |
    | `XGO/RiderVelocity-v1` | `rider_velocity_v1.toml` | track resampled forward-speed and yaw-rate commands |
    | `XGO/RiderWaypoints-v1` | `rider_waypoints_v1.toml` | drive through a course of waypoints (:class:`~xgo_gym.envs.waypoints_env.RiderWaypointsEnv`, a subclass: its docstring has the differences) |

    ## Action Space

    `Box(-1, 1, (3,), float32)`, each step clipped to the box, then rate-limited to change by at
    most `action.max_change` per step (0.1 balance, 0.25 velocity); speed and yaw rate within
    `±action.deadzone` (0.08 balance, 0 velocity) are sent as neutral and the rest of the range is
    stretched over the whole set-point range; then the protocol quantizes (one LSB is 11.8 mm/s,
    2.8 °/s, 0.24 mm):

    | index | set-point | register | at -1 | at +1 |
    |---|---|---|---|---|
    | 0 | forward speed | 0x30 | `-action.max_speed` (1.0 m/s) | `+max_speed` |
    | 1 | yaw rate, left positive | 0x32 | `-action.max_yaw_rate` (1.0 / 3.0 rad/s) | `+max_yaw_rate` |
    | 2 | body height | 0x35 | `action.height_range[0]` (0.070 m, nominal scale) | `height_range[1]` (0.110 m) |

    Action 0 is neutral: standing still at middle height. A NaN, infinite, complex or non-numeric
    action, or one of another shape, sends neutral set-points and raises `ActionError` (an
    `XgoError` and a `ValueError`). One step writes the set-points and waits for the next
    feedback packet: 20 ms, simulated or real.

    ## Observation Space

    `Box(float32, (15,))` for the `"stock"` observation set (the default: what a stock robot,
    firmware R-1.1.6, sends, and what the host computes from it, :mod:`xgo_gym.envs.estimators`),
    `Box(float32, (18,))` for `"stream"` (gyroscope, wheel speeds and odometer too: a robot, or the
    simulation profile `rider_rich.json`, that streams them) and `Box(float32, (13,))` for
    `"documented"` (pitch, roll, gyroscope, accelerometer, command, previous action: what the
    documented registers hold on a robot whose 0x65 has a gyroscope); the table of groups is
    `xgo_gym/envs/observations.py`. Built only from what the robot reports (decoded feedback and
    the host's estimates from it), the task's command and the previous (rate-limited) action;
    values are clipped into the bounds below. `env.unwrapped.observation_structure` maps names to
    slices. A field that the feedback source cannot provide is a `FeedbackError` at `make` (or,
    for `feedback="auto"`, at the first `reset`), never a silent zero.

    | slice (stock set) | name | unit | bounds |
    |---|---|---|---|
    | 0 | pitch (positive leaning forward) | rad | ±π/2 |
    | 1 | roll (positive left side up) | rad | ±π/2 |
    | 2:5 | accelerometer x, y, z | m/s² | ±80 |
    | 5:7 | leg servo angles left, right | rad | ±2 |
    | 7 | pitch rate, the host's difference of the pitch | rad/s | ±35 |
    | 8:10 | displacement since reset and speed, from the stock odometry's distance | m, m/s | ±50 |
    | 10:12 | command: forward speed, yaw rate | m/s, rad/s | ±10 |
    | 12:15 | previous action | - | ±1 |

    Simulator-only truth (position, true velocity) is in `info`, never in the observation.

    ## Rewards

    The sum of the task file's weighted terms (`xgo_gym/envs/rewards.py`); each weighted term is in
    `info["reward_<name>"]` and they add up exactly to the reward. Tracking terms are multiplied by
    an uprightness gate `exp(-(tilt / upright_gate_sigma)²)`. Speed is measured as the robot
    measures it: wheel radius × (mean wheel speed + pitch rate).

    A feedback source without wheels, odometer or gyroscope (a stock robot, or polled feedback) has
    the simulator's truth stand in for those inputs in simulation; on a real robot the host's
    estimates do where the env computes them (the stock set), and the terms are NaN otherwise. The weights
    below are the task files' (a test keeps them equal).

    | term | value | balance weight | velocity weight |
    |---|---|---|---|
    | `alive` | 1 | 0.5 | 0.2 |
    | `upright` | exp(-(pitch² + roll²) / σ²) | 1.0 (σ 0.15) | 0.3 (σ 0.15) |
    | `hold_position` | gate · exp(-(odometer / σ)²) | 1.0 (σ 0.25) | - |
    | `drift` | -\|odometer\| (m) | 10.0 | - |
    | `track_speed` | gate · exp(-((v - v_cmd) / σ)²) | - | 1.5 (σ 0.15) |
    | `track_yaw_rate` | gate · exp(-((ω - ω_cmd) / σ)²) | 0.3 (σ 0.5) | 0.8 (σ 0.4) |
    | `action_rate` | -‖a - a_prev‖² | 1.0 | 0.5 |
    | `action_magnitude` | -‖a‖² | 3.0 | - |

    ## Starting State

    Simulation: the board powers on anew with the robot standing at the origin, heading uniform in
    [-π, π], then given a forward speed and a pitch rate drawn from `initial_speed` and
    `initial_pitch_rate`, with the episode's randomized physics. Hardware: no teleporting --
    neutral set-points, wait until the status register says balancing (`RobotNotReadyError` after
    `ready_timeout`), then zero heading and odometer (0x06). Then the feedback source is started
    (`feedback`: the 0x08 stream, polled registers, or `auto`, resolved at the first reset and kept).

    ## Episode End

    Terminated when the board reports a fall (status 0x00) or |pitch| or |roll| exceeds
    `termination.max_tilt` (0.8 rad balance, 0.6 velocity and waypoints). Truncated after the task
    file's `max_episode_steps` (1000 = 21.3 s at the stock stream's 47 a second, 20 s at 50; the
    env itself enforces it, so a `task=` file with a shorter episode is obeyed, and
    `gym.make(..., max_episode_steps=N)` can shorten an episode but not lengthen it past the task
    file's), or after `max_missing_packets` consecutive steps without feedback (`info["end_reason"]`
    says which). A termination and a loss of feedback both send neutral
    set-points.

    ## Arguments

    `gym.make("XGO/RiderVelocity-v1", **kwargs)`:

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
    | `feedback_timeout` | float | 2.5 packets | s to wait for a feedback packet before the step is stale (0.053 for the stock stream's 47 a second, 0.05 at 50) |
    | `max_missing_packets` | int | 10 | consecutive stale steps that end the episode |
    | `ready_timeout` | float | 10.0 | s a hardware reset waits for the robot to balance |
    | `render_mode` | str | None | `"rgb_array"` (headless: see `xgo_gym.rendering`) or `"human"` (viewer) |
    | `width`, `height` | int | 480, 360 | `rgb_array` frame size |
    | `camera` | str | `"follow"` | the MJCF camera to render from |
    | `faults` | dict | None | simulation only: a fault profile for the link (`drop`, `flip`, `duplicate`, `burst`, `burst_length`, `delay`, `delay_time`, `disconnect_after`, `seed`; see `xgo_gym/link/faults.py`) |
    | `robot_profile` | path, dict or `RobotProfile` | shipped default | the robot's wire format (stream layout, set-point signs, IMU units; `xgo-gym probe` writes one); in simulation the virtual Rider speaks it |
    | `feedback` | `"stream"`, `"polled"`, `"auto"` | `"stream"` (sim), `"auto"` (serial) | where feedback comes from; `auto` takes the stream if it matches the profile, else polls (with a warning) |
    | `observation_set` | `"stream"` or `"documented"` | task's | what the policy observes |
    | `firmware` | `"stock"` or `"lqr"` | `"stock"` (a calibration's: its robot's) | simulation only: the virtual Rider's firmware, the stock R-1.1.6 cascade (speed PI to a pitch set-point, pitch P, rate damping; its command filters, IMU fusion and ~6 ms jittered tick) or the emulation's LQR at a regular 4 ms tick |
    | `calibration` | path or dict | None | simulation only: a `fit.json` (`train/calibrate.py`): the robot has the fitted parameters, and those the task randomizes are drawn from the fit's 95 % intervals instead |

    ## Version History

    * v0: initial release. Since 2026-12-21 the default robot profile is the stock firmware's and
      the default observation set `"stock"` (15 values, was the 18 of `"stream"`); the ids move to
      v1 with the stock dynamics.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": int(round(1 / FEEDBACK_PERIOD))}
    #: Whether the task dead-reckons from the distance rolled (the waypoint task does).
    reckons = False
    #: The observation group of the task's goal (:data:`~xgo_gym.envs.observations.GOAL_GROUPS`).
    goal_group = "command"

    def __init__(
        self,
        task: str = "rider_balance_v1",
        backend: str = "sim",
        port: str | None = None,
        baudrate: int = DEFAULT_BAUDRATE,
        scene: str | None = None,
        randomize: bool = True,
        randomization: dict[str, Any] | None = None,
        wire_time: bool = False,
        feedback_timeout: float | None = None,
        max_missing_packets: int = 10,
        ready_timeout: float = 10.0,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        camera: str = "follow",
        faults: dict[str, Any] | None = None,
        robot_profile: RobotProfile | str | dict | None = None,
        feedback: str | None = None,
        observation_set: str | None = None,
        calibration: str | dict | None = None,
        firmware: str | None = None,
    ) -> None:
        self.task: TaskSpec = load_task(task)
        self.calibration = load_calibration(calibration)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise XgoError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.robot_profile = resolve_profile(robot_profile)
        rate = self.robot_profile.stream.rate_hz if self.robot_profile.stream is not None else math.inf
        self._packet_period = max(FEEDBACK_PERIOD, 1.0 / rate)
        # Videos play at the robot's own pace (47 a second for a stock robot).
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self._packet_period))}
        if feedback_timeout is None:  # two and a half packets of this robot's stream, or of steps
            feedback_timeout = 2.5 * self._packet_period
        self.feedback_timeout = _positive("feedback_timeout", feedback_timeout)
        if (
            isinstance(max_missing_packets, bool)
            or not isinstance(max_missing_packets, int)
            or max_missing_packets < 0
        ):
            raise XgoError(f"max_missing_packets must be a non-negative integer, got {max_missing_packets!r}")
        self.max_missing_packets = max_missing_packets
        self.feedback = feedback if feedback is not None else ("stream" if backend == "sim" else "auto")
        if self.feedback not in FEEDBACK_SOURCES:
            raise FeedbackError(
                f"feedback must be one of {', '.join(FEEDBACK_SOURCES)}, got {self.feedback!r}"
            )
        self.observation_set = observation_set or self.task.observation_set
        if self.observation_set not in OBSERVATION_SETS:
            raise XgoError(
                f"observation_set must be one of {', '.join(OBSERVATION_SETS)}, got {self.observation_set!r}"
            )
        if self.feedback != "auto":
            self._check_observable(self.feedback)
        self.backend = make_backend(
            backend,
            scene=scene or self.task.scene,
            port=port,
            baudrate=baudrate,
            wire_time=wire_time,
            render_mode=render_mode,
            render_size=(width, height),
            camera=camera,
            faults=faults,
            ready_timeout=_positive("ready_timeout", ready_timeout),
            profile=self.robot_profile,
            parameters=self.calibration.values if self.calibration else None,
            firmware=firmware or (self.calibration.firmware if self.calibration else None),
        )
        self.randomization = self.task.randomization if randomize else Randomization()
        if self.calibration is not None:
            self.randomization = self.randomization.recentred(self.calibration.intervals)
        self.randomization = self.randomization.overridden(randomization)
        self._build_observation_table()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)

        action = self.task.action
        self.height_mid = 0.5 * (action.height_range[0] + action.height_range[1])
        """The body height set-point of action[2] = 0, m."""
        self.height_half = 0.5 * (action.height_range[1] - action.height_range[0])
        """How far action[2] = ±1 moves the height set-point from :attr:`height_mid`, m."""
        self._reward_terms = [
            ("reward_" + term.name, term.weight, REWARD_TERMS[term.name].function, term.params)
            for term in self.task.rewards
        ]
        self.rider = None
        self.feedback_source: str | None = None
        """``"stream"`` or ``"polled"``: what ``feedback`` resolved to at the last reset."""
        self._previous_action = (0.0, 0.0, 0.0)
        self._command = (0.0, 0.0)
        self._command_steps_left = 0
        self._missing = 0
        self._elapsed_steps = 0
        self._step_truth: dict[str, float] | None = None
        self._odometer_origin = 0.0

    def _check_observable(self, source: str) -> None:
        provided = self.robot_profile.provided_fields(source)
        missing = [f for f in needed_fields(self.observation_set) if f not in provided]
        if missing:
            usable = [name for name in OBSERVATION_SETS if all(f in provided for f in needed_fields(name))]
            advice = f"use observation_set={usable[0]!r}" if usable else "no observation set fits this robot"
            raise FeedbackError(
                f"observation field {missing[0]!r} (observation set {self.observation_set!r}) is not provided "
                f"by feedback source {source!r} with robot profile {self.robot_profile.name or 'given'!r}: "
                f"{advice}, or a robot whose stream carries it"
            )

    def _build_observation_table(self) -> None:
        groups = observation_groups(self.observation_set, self.goal_group)
        self.observation_structure: dict[str, slice] = {}
        start = 0
        for group in groups:
            self.observation_structure[group.name] = slice(start, start + group.size)
            start += group.size
        low = np.concatenate([np.full(g.size, g.low) for g in groups]).astype(np.float32)
        high = np.concatenate([np.full(g.size, g.high) for g in groups]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._obs_low, self._obs_high = self.observation_space.low, self.observation_space.high
        fields = observed_fields(self.observation_set)
        self._feedback_values = values_of(fields)
        self._odometer_index = fields.index("odometer") if "odometer" in fields else None
        self._host_estimates = host_estimates(self.observation_set)
        # The host's estimates: for the observation, or for the distance a task reckons with on a
        # robot that streams no odometer.
        reckons_without_odometer = self.reckons and "odometer" not in self.robot_profile.streamed_fields
        self._estimator = (
            StockMotionEstimator(WHEEL_RADIUS, TRACK_WIDTH)
            if self._host_estimates or reckons_without_odometer
            else None
        )
        self._observes_goal = self.goal_group in self.observation_structure
        self._observes_previous_action = "previous_action" in self.observation_structure

    @property
    def dt(self) -> float:
        """The time between two steps, s, on either backend (as ``MujocoEnv.dt``, for videos at the
        env's own rate and rewards integrated over time): a step waits for the robot's next packet,
        so this is 20 ms, or the stream's own mean period where it streams more slowly (a stock
        robot's 1/47 s, whose steps take 20 or 24 ms of the virtual Rider's 4 ms ticks in turn)."""
        return self._packet_period

    @property
    def physics(self):
        """The virtual Rider's :class:`~xgo_gym.sim.physics.RiderPhysics` (simulation only; after
        :meth:`reset`): for benchmarks, tests and tools that need the model itself."""
        board = getattr(self.backend, "board", None)
        if board is None:
            raise XgoError("physics exists in simulation only, after reset(); a real robot has none")
        return board.physics

    def open_robot(self):
        """Connect to the robot (or the simulator) without resetting, and return the client.

        For tools that check a robot before the first episode (the hardware evaluation's
        preflight); :meth:`reset` uses the same connection.
        """
        if self.rider is None:
            self.rider = self.backend.open()
        return self.rider

    # ------------------------------------------------------------------ Gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.open_robot()
        self.backend.reset(self.np_random, self.randomization)
        feedback = self._start_feedback()
        self._previous_action = (0.0, 0.0, 0.0)
        self._send_action(self._previous_action)
        self._missing = 0
        self._elapsed_steps = 0
        self._sample_command()
        if feedback is None:
            raise FeedbackError(
                f"no feedback packet arrived after reset ({self.feedback_source} feedback): "
                "is the robot powered and connected?"
            )
        self._odometer_origin = feedback.odometer if math.isfinite(feedback.odometer) else 0.0
        self._feedback = feedback
        if self._estimator is not None:
            self._estimator.reset()
            self._estimate(feedback)
        self._start_goal(feedback)
        observation = self._observe(feedback)
        info = {**self.backend.truth(), "command": self._command, "feedback_source": self.feedback_source}
        if self.render_mode == "human":
            self.render()
        return observation, info

    def step(self, action):
        if self.rider is None:
            raise XgoError("call reset() before step(): the env was never reset, or it is closed")
        applied, previous = self._applied_action(action)
        return self._complete_step(applied, previous, *self._exchange(applied))

    def _complete_step(self, applied, previous, feedback: Feedback, stale: bool, pushed: float):
        """The step after the exchange with the robot: goal, reward, observation, episode end, info."""
        self._step_truth = None
        self._advance_goal(feedback)
        info: dict[str, Any] = {}
        reward_inputs = self._reward_inputs(feedback, applied, previous)
        reward = self._reward(reward_inputs, info)
        self._previous_action = applied
        observation = self._observe(feedback)
        terminated, truncated = self._episode_end(feedback, info)
        self._fill_info(info, feedback, reward_inputs, applied, stale, truncated, pushed)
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

    # ------------------------------------------------------------------ the parts of a step

    def _start_feedback(self) -> Feedback | None:
        """Start the feedback source (``auto`` is resolved once, at the first reset); the first packet."""
        rider = self.rider
        source = self.feedback_source or self.feedback
        start = rider.start_feedback(source, also=("distance",) if self._estimator is not None else ())
        if self.feedback_source is None:
            self.feedback_source = start.source
            self._check_observable(start.source)
        if start.source == "stream":
            return rider.latest_feedback
        return rider.next_feedback(max(self.feedback_timeout, 0.2))

    def _applied_action(self, action) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The action clipped and rate-limited; anything but three finite reals sends neutral and raises."""
        try:
            values = np.asarray(action)
            if values.dtype.kind not in "biuf":
                raise TypeError(f"dtype {values.dtype}")
            values = values.astype(np.float64, copy=False)
        except (TypeError, ValueError) as exc:
            self._stop()
            raise ActionError(
                f"action must be three real numbers, got {action!r} ({exc}): neutral set-points were sent"
            ) from None
        if values.shape != (3,):
            self._stop()
            raise ActionError(
                f"action must have shape (3,), got {values.shape}: neutral set-points were sent"
            )
        speed, yaw_rate, height = values = values.tolist()
        total = speed + yaw_rate + height
        if not math.isfinite(total) or total != total:
            self._stop()
            raise ActionError(f"action must be finite, got {values}: neutral set-points were sent")
        limit = self.task.action.max_change
        previous = self._previous_action
        applied = (
            limit_action(speed, previous[0], limit),
            limit_action(yaw_rate, previous[1], limit),
            limit_action(height, previous[2], limit),
        )
        return applied, previous

    def _exchange(self, applied) -> tuple[Feedback, bool, float]:
        """Send the set-points, maybe push, wait for feedback: (feedback, stale, push impulse)."""
        try:
            self._send_action(applied)
            pushed = self.backend.disturb(self.np_random)
            feedback = self.rider.next_feedback(self.feedback_timeout)
        except LinkError as exc:
            self._stop()
            raise LinkDisconnectedError(
                f"the link to the robot failed mid-episode ({exc}); neutral set-points were attempted"
            ) from exc
        return self._received(feedback, pushed)

    def _received(self, feedback: Feedback | None, pushed: float) -> tuple[Feedback, bool, float]:
        """(feedback, stale, push impulse) from the packet the wait gave: none is a stale step, on
        which the last packet stands."""
        if feedback is None:
            self._missing += 1
            return self._feedback, True, pushed
        self._missing = 0
        self._feedback = feedback
        if self._estimator is not None:
            self._estimate(feedback)
        return feedback, False, pushed

    def _estimate(self, fb: Feedback) -> None:
        self._estimator.update(fb.pitch, fb.yaw, fb.distance, self.rider.latest_feedback_time)

    def odometer_reading(self, fb: Feedback) -> float:
        """The distance rolled forward, m: the robot's odometer where it reports one, else what the
        host computes from a stock robot's odometry (:mod:`~xgo_gym.envs.estimators`), since reset."""
        if fb.odometer == fb.odometer or self._estimator is None:
            return fb.odometer
        return self._estimator.displacement

    def _reward(self, inputs: RewardInputs, info: dict[str, Any]) -> float:
        reward = 0.0
        for key, weight, function, params in self._reward_terms:
            value = weight * function(inputs, **params)
            info[key] = value
            reward += value
        return reward

    def _episode_end(self, feedback: Feedback, info: dict[str, Any]) -> tuple[bool, bool]:
        """(terminated, truncated); a fall, a tilt beyond the limit and a deaf line send neutral."""
        tilt = max(abs(feedback.pitch), abs(feedback.roll))
        mode = feedback.status
        # A documented mode but balancing: the firmware stopped. A value no firmware documents
        # (a corrupted byte that passed the checksum, most likely) ends nothing; NaN: no mode read.
        stopped = mode in _STOPPED_MODES
        terminated = bool(stopped or tilt > self.task.max_tilt)
        truncated = False
        self._elapsed_steps += 1
        if self._missing > self.max_missing_packets:
            self._stop()
            truncated = True
            info["end_reason"] = f"no feedback for {self._missing} consecutive steps"
        elif terminated:
            self._stop()  # a robot that has fallen or tilted too far gets no more speed
            if feedback.fallen:
                info["end_reason"] = END_FALLEN
            elif stopped:  # the firmware stopped balancing for a reason of its own
                info["end_reason"] = f"the robot left balancing: {RiderMode.describe(mode)}"
            else:
                info["end_reason"] = END_TILT
        elif self._elapsed_steps >= self.task.max_episode_steps:
            # The task file's own limit: a task= file with a shorter episode than its id's is kept
            # (gym.make's TimeLimit, from the registration, can only cut an episode shorter).
            truncated = True
            info["end_reason"] = END_TIME_LIMIT
        return terminated, truncated

    def _fill_info(self, info, feedback, inputs, applied, stale, truncated, pushed) -> None:
        info.update(self._truth())
        info["stale"] = stale
        info["command"] = self._command
        info["applied_action"] = applied
        info["setpoints"] = self._setpoints
        info["speed"] = inputs.speed
        info["odometer"] = inputs.odometer
        info["pitch"] = feedback.pitch
        info["roll"] = feedback.roll
        info["yaw_rate"] = inputs.yaw_rate
        if pushed:
            info["push_impulse"] = pushed
        if stale or truncated:
            info["link"] = self.rider.link_counters()
            faults = self.backend.fault_counters()
            if faults is not None:
                info["faults"] = faults

    # ------------------------------------------------------------------ helpers

    def _send_action(self, action: tuple[float, float, float]) -> None:
        spec = self.task.action
        rider = self.rider
        speed, yaw_rate = action[0], action[1]
        if spec.deadzone:
            speed, yaw_rate = (
                beyond_deadzone(speed, spec.deadzone),
                beyond_deadzone(yaw_rate, spec.deadzone),
            )
        self._setpoints = (
            speed * spec.max_speed,
            yaw_rate * spec.max_yaw_rate,
            self.height_mid + action[2] * self.height_half,
        )
        rider.set_speed(self._setpoints[0])
        rider.set_yaw_rate(self._setpoints[1])
        rider.set_height(self._setpoints[2])

    def _stop(self) -> None:
        """Send neutral set-points if the link still works (a failed link is reported elsewhere)."""
        if self.rider is not None and self.rider.link.is_open:
            try:
                self.rider.stop()
            except LinkError:
                pass

    def _start_goal(self, feedback: Feedback) -> None:
        """Set up the episode's goal from its first feedback (a command task: drawn at reset)."""

    def _advance_goal(self, feedback: Feedback) -> None:
        """Follow the goal after a step: a command is resampled when its time is up."""
        self._command_steps_left -= 1
        if self._command_steps_left <= 0:
            self._sample_command()

    def _goal(self) -> tuple[float, ...]:
        """The goal's observation values: the command."""
        return self._command

    def _sample_command(self) -> None:
        spec = self.task.command
        rng = self.np_random
        self._command = (
            float(rng.uniform(*spec.speed_range)),
            float(rng.uniform(*spec.yaw_rate_range)),
        )
        seconds = float(rng.uniform(*spec.resample_seconds))
        self._command_steps_left = max(1, round(seconds / FEEDBACK_PERIOD))

    def _truth(self) -> dict[str, float]:
        """The backend's truth after this step's exchange, read once (rewards and info both use it;
        nothing between them moves the robot)."""
        if self._step_truth is None:
            self._step_truth = self.backend.truth()
        return self._step_truth

    def _reward_inputs(self, fb: Feedback, action, previous) -> RewardInputs:
        tilt = max(abs(fb.pitch), abs(fb.roll))
        sigma = self.task.upright_gate_sigma
        speed = wheel_travel(fb.left_wheel_speed, fb.right_wheel_speed, fb.gyro_y)
        odometer = fb.odometer - self._odometer_origin
        yaw_rate = fb.gyro_z
        if yaw_rate != yaw_rate:  # no gyroscope: the simulator's truth, or what the host computes
            yaw_rate = self._truth().get("yaw_rate", math.nan)
            if yaw_rate != yaw_rate and self._estimator is not None:
                yaw_rate = self._estimator.yaw_rate
        if speed != speed or odometer != odometer:
            # A source without wheels or odometer (polled feedback): the simulator's truth stands
            # in for rewards; a real robot has none, and those terms are then NaN.
            truth = self._truth()
            if speed != speed:
                speed = truth.get("forward_velocity", math.nan)
            if odometer != odometer:
                odometer = truth.get("forward_displacement", math.nan)
            if self._estimator is not None:  # a real robot: what the host computes from the stream
                speed = self._estimator.speed if speed != speed else speed
                odometer = self._estimator.displacement if odometer != odometer else odometer
        return RewardInputs(
            pitch=fb.pitch,
            roll=fb.roll,
            speed=speed,
            yaw_rate=yaw_rate,
            odometer=odometer,
            command_speed=self._command[0],
            command_yaw_rate=self._command[1],
            action=action,
            previous_action=previous,
            upright_gate=upright_gate(tilt, sigma),
        )

    def _observe(self, fb: Feedback) -> np.ndarray:
        values = list(self._feedback_values(fb))
        if self._odometer_index is not None:
            values[self._odometer_index] -= self._odometer_origin
        if self._estimator is not None:
            values += [getattr(self._estimator, name) for name in self._host_estimates]
        if self._observes_goal:
            values += self._goal()
        if self._observes_previous_action:
            values += self._previous_action
        obs = np.array(values, dtype=np.float32)
        total = sum(values)
        if total != total:  # a NaN somewhere: a field the source did not deliver this step
            np.nan_to_num(obs, copy=False, nan=0.0)
        # np.clip's own order (the upper bound last), without its Python-level dispatch.
        np.maximum(obs, self._obs_low, out=obs)
        np.minimum(obs, self._obs_high, out=obs)
        return obs


#: The documented modes in which the firmware does not balance.
_STOPPED_MODES = frozenset(float(m) for m in RiderMode if m != RiderMode.BALANCING)


def _positive(name: str, value: Any) -> float:
    if not is_finite_number(value) or value <= 0:
        raise XgoError(f"{name} must be a positive number of seconds, got {value!r}")
    return float(value)
