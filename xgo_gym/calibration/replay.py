"""A recording's set-points replayed through the whole virtual Rider (board and physics), and the
signals the calibration compares.

The replay does what the excitation run did, in simulated time: power the board on with the
robot's parameters, start the same feedback source, zero the odometer, then send set-point ``k``
right after packet ``k`` (:func:`~xgo_gym.calibration.excitation.drive`). Sensor noise is off:
the replay is deterministic, so the fit sees the model and nothing else.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from xgo_gym.calibration.excitation import drive
from xgo_gym.errors import FeedbackError, SimulationError
from xgo_gym.geometry import WHEEL_RADIUS
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.rider import Rider
from xgo_gym.sim.parameters import apply_parameters
from xgo_gym.sim.virtual_rider import VirtualRider

_COLUMN = {name: i for i, name in enumerate(FEEDBACK_FIELDS)}

#: The compared signals: name -> (unit, how it is read from feedback rows).
SIGNALS: dict[str, str] = {
    "pitch": "rad",
    "pitch_rate": "rad/s",
    "wheel_speed": "rad/s",
    "odometer": "m",
    "yaw_rate": "rad/s",
}


def signals(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The compared signals from feedback rows (FEEDBACK_FIELDS order); NaN where not reported.
    Wheel speed is the mean of both wheels; the odometer counts from the run's set-origin."""
    c = _COLUMN
    return {
        "pitch": rows[:, c["pitch"]],
        "pitch_rate": rows[:, c["gyro_y"]],
        "wheel_speed": 0.5 * (rows[:, c["left_wheel_speed"]] + rows[:, c["right_wheel_speed"]]),
        "odometer": rows[:, c["odometer"]],
        "yaw_rate": rows[:, c["gyro_z"]],
    }


def initial_state(rows: np.ndarray) -> tuple[float, float]:
    """Forward speed (m/s) and pitch rate (rad/s) in the first packet (zero where not reported)."""
    first = signals(rows[:1])
    pitch_rate = float(np.nan_to_num(first["pitch_rate"][0]))
    wheel = float(np.nan_to_num(first["wheel_speed"][0]))
    return WHEEL_RADIUS * (wheel + pitch_rate), pitch_rate


class Replayer:
    """Replays set-point sequences on one virtual Rider, re-used from run to run (building one
    designs its controller, which takes longer than a replay).

    Args:
        profile: the robot profile the recording's robot speaks (the replayed board speaks it too).
        feedback_source: ``"stream"`` or ``"polled"``, as in the recording.
    """

    def __init__(self, profile: RobotProfile, feedback_source: str = "stream") -> None:
        self.profile = profile
        self.feedback_source = feedback_source
        self.board = VirtualRider("flat", seed=0, profile=profile, sensor_noise=None)

    def run(
        self,
        setpoints: np.ndarray,
        parameters: Mapping[str, float],
        initial: tuple[float, float] = (0.0, 0.0),
        battery: float = 0.95,
    ) -> np.ndarray:
        """Feedback rows of the robot ``parameters`` describe, under ``setpoints``; a simulation
        that diverges yields the rows up to there (NaN after)."""
        board = self.board
        apply_parameters(board, {**parameters, "sensor_noise_scale": 0.0}, noise_seed=None)
        board.reset(velocity=initial[0], pitch_rate=initial[1], battery=battery)
        rider = Rider(SimLink(board), profile=self.profile)
        rider.start_feedback(self.feedback_source)
        rider.set_origin()
        rows = np.full((len(setpoints), len(FEEDBACK_FIELDS)), np.nan)
        try:
            drive(rider, setpoints, rows=rows)
        except (SimulationError, FeedbackError):
            pass  # a robot that diverges or goes silent: the rows so far stand, the rest is NaN
        return rows
