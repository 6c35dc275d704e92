"""The simulation backend: the virtual Rider in-process, stepped in simulated time.

:func:`xgo_gym.envs.backends.make_backend` builds it for ``backend="sim"``; this is the only
module of the environments that imports MuJoCo, so a serial-only install never loads it.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Protocol

import numpy as np

from xgo_gym.envs.tasks import Randomization
from xgo_gym.errors import RenderError, XgoError
from xgo_gym.link.faults import FaultProfile, FaultyLink
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import DEFAULT_PROFILE, RobotProfile
from xgo_gym.rendering import renderer, viewer
from xgo_gym.rider import Rider
from xgo_gym.sim import DEFAULT_FIRMWARE
from xgo_gym.sim.model import scene_cameras
from xgo_gym.sim.parameters import NOMINAL, apply_parameters, check_parameters
from xgo_gym.sim.virtual_rider import VirtualRider

__all__ = ["SimBackend", "check_render_options"]

DEG = math.pi / 180.0


def check_render_options(scene: str, render_size: Any, camera: Any) -> None:
    """A :class:`RenderError` at once for a frame size or camera the scene cannot render, rather
    than an empty frame or MuJoCo's error at the first ``render()``."""
    cameras, (max_width, max_height) = scene_cameras(scene)
    for name, value, limit in zip(("width", "height"), render_size, (max_width, max_height)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 1 <= value <= limit:
            raise RenderError(
                f"render {name} must be a whole number of pixels from 1 to {limit} (the scene's "
                f"offscreen buffer), got {value!r}"
            )
    if camera not in cameras:
        raise RenderError(f"unknown camera {camera!r}; the {scene} scene has {', '.join(cameras)}")


class BatchedBoard(Protocol):
    """A board's row of a batch of boards (:class:`xgo_gym.envs.batched.BatchedBoard`), as the
    backend reaches it while the batch runs the board: a board to the link, and these."""

    def push(self, impulse_x: float, impulse_y: float) -> None:
        """Push the chassis by a horizontal impulse, N s."""

    @property
    def time(self) -> float:
        """The board's simulated time, s."""

    def chassis_state(self) -> tuple[float, float, float, float, float, float]:
        """The board's ``RiderPhysics.chassis_state``, from the batch's state of it."""


def _uniform(rng: np.random.Generator, span: tuple[float, float] | None, nominal: float) -> float:
    if span is None:
        return nominal
    lo, hi = span
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


class SimBackend:
    """The virtual Rider, in-process, stepped in simulated time.

    Args:
        scene: the MuJoCo scene.
        wire_time: charge each byte its time on a 115200-baud line.
        render_size: (width, height) of ``rgb_array`` frames.
        camera: the camera ``rgb_array`` renders from.
        faults: a fault profile for the link.
        profile: the robot profile the virtual Rider speaks.
        firmware: the emulated firmware (:class:`~xgo_gym.sim.virtual_rider.VirtualRider`'s).
        parameters: the robot's physical parameters where they differ from the nominal model (a
            calibration's fitted values): what a reset uses for everything not randomized.
    """

    deterministic = True

    def __init__(
        self,
        scene: str = "flat",
        *,
        wire_time: bool = False,
        render_size: tuple[int, int] = (480, 360),
        camera: str = "follow",
        faults: FaultProfile | None = None,
        profile: RobotProfile = DEFAULT_PROFILE,
        parameters: dict[str, float] | None = None,
        firmware: str = DEFAULT_FIRMWARE,
    ) -> None:
        self.scene = scene
        self.firmware = firmware
        self.profile = profile
        self.nominal = {**NOMINAL, **check_parameters(parameters or {})}
        self.wire_time = wire_time
        self.faults = faults
        self.faulty_link: FaultyLink | None = None
        self.render_size = render_size
        self.camera = camera
        self.board: VirtualRider | None = None
        self.link: SimLink | None = None
        self.rider: Rider | None = None
        self._renderer = None
        self._viewer = None
        self._push_probability = 0.0
        self._push_impulse: tuple[float, float] | None = None
        self._start = (0.0, 0.0, 0.0)
        self.batched_board: BatchedBoard | None = None
        """The board's row of a batch of boards while one runs it (:meth:`join_batch`), else ``None``."""

    def __getstate__(self) -> dict:
        # A copy (deepcopy, pickle) takes the simulation's whole state; it opens a renderer or
        # viewer of its own when it first renders (a GL context does not copy).
        return {**self.__dict__, "_renderer": None, "_viewer": None}

    def open(self) -> Rider:
        """Create the virtual Rider (speaking the profile's wire format) and a client over a SimLink."""
        if self.rider is None:
            self.board = VirtualRider(self.scene, seed=0, profile=self.profile, firmware=self.firmware)
            self.link = SimLink(self.board, wire_time=self.wire_time)
            if self.faults is not None:
                self.faulty_link = FaultyLink(self.link, self.faults)
            self.rider = Rider(self.faulty_link or self.link, profile=self.profile)
        return self.rider

    def reset(self, rng: np.random.Generator, randomization: Randomization) -> None:
        """Randomize the robot and the world as declared, and power the board on anew."""
        board, physics, link = self.board, self.board.physics, self.link
        r = randomization
        robot = {name: _uniform(rng, getattr(r, name), value) for name, value in self.nominal.items()}
        apply_parameters(board, robot, noise_seed=int(rng.integers(2**63)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        slope = _uniform(rng, r.slope_deg, 0.0) * DEG if self.scene == "flat" else 0.0
        physics.set_slope(slope, heading=yaw)
        link.clear()
        board.reset(
            yaw=yaw,
            velocity=_uniform(rng, r.initial_speed, 0.0),
            pitch_rate=_uniform(rng, r.initial_pitch_rate, 0.0),
        )
        self._push_probability = r.push_probability
        self._push_impulse = r.push_impulse
        self.rider.parser.reset()
        if self.faulty_link is not None:
            # Faults continue across episodes, reproducibly from the episode's seed.
            self.faulty_link.restart(rng)
        data = physics.data
        self._start = (float(data.qpos[0]), float(data.qpos[1]), yaw)

    def join_batch(self, batched_board: BatchedBoard) -> None:
        """Let a batch of boards run the board (its row of the batch, which holds the board's state
        now): the link talks to the row, pushes and the truth reach the row."""
        self.batched_board = batched_board
        self.link.board = batched_board

    def leave_batch(self) -> None:
        """The board runs by itself again (the batch has given its state back)."""
        self.batched_board = None
        self.link.board = self.board

    def disturb(self, rng: np.random.Generator) -> float:
        """Maybe push the robot (as randomized); returns the impulse applied, N s."""
        push = self.draw_push(rng)
        if push is None:
            return 0.0
        impulse, impulse_x, impulse_y = push
        (self.batched_board or self.board.physics).push(impulse_x, impulse_y)
        return impulse

    @property
    def pushes(self) -> bool:
        """Whether :meth:`disturb` may push the robot this episode (it draws from the generator)."""
        return self._push_probability > 0.0 and self._push_impulse is not None

    def draw_push(self, rng: np.random.Generator) -> tuple[float, float, float] | None:
        """This step's push, as randomized: its impulse and the impulse's x and y (N s), or
        ``None`` for none (:meth:`disturb` applies it)."""
        if not self.pushes or rng.random() >= self._push_probability:
            return None
        impulse = _uniform(rng, self._push_impulse, 0.0)
        direction = float(rng.uniform(-math.pi, math.pi))
        return impulse, impulse * math.cos(direction), impulse * math.sin(direction)

    def fault_counters(self) -> dict[str, dict[str, int]] | None:
        """What the fault injection has done, if a fault profile is set."""
        return self.faulty_link.counters() if self.faulty_link is not None else None

    def truth(self) -> dict[str, float]:
        """Simulator-only state, for ``info``: never part of an observation."""
        batched = self.batched_board
        if batched is None:
            physics = self.board.physics
            x, y, z, heading, forward_velocity, yaw_rate = physics.chassis_state()
            sim_time = float(physics.data.time)
        else:
            x, y, z, heading, forward_velocity, yaw_rate = batched.chassis_state()
            sim_time = batched.time
        x0, y0, heading0 = self._start
        return {
            "x_position": x,
            "y_position": y,
            "z_position": z,
            "forward_velocity": forward_velocity,
            "forward_displacement": (x - x0) * math.cos(heading0) + (y - y0) * math.sin(heading0),
            "heading": heading,
            "yaw_rate": yaw_rate,
            "sim_time": sim_time,
        }

    def render(self, mode: str):
        """An RGB frame (``rgb_array``) or a viewer window update (``human``)."""
        physics = self.board.physics
        if mode == "rgb_array":
            if self._renderer is None:
                width, height = self.render_size
                self._renderer = renderer(physics.model, width, height)
            self._renderer.update_scene(physics.data, camera=self.camera)
            return self._renderer.render()
        if mode == "human":
            if self._viewer is None:
                self._viewer = viewer(physics.model, physics.data)
            self._viewer.sync()
            return None
        raise XgoError(f"unknown render mode {mode!r}")

    def close(self) -> None:
        """Release the renderer, the viewer and the client."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        if self.rider is not None:
            self.rider.close()
            self.rider = None
