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
from xgo_gym.sim import DEFAULT_FIRMWARE
from xgo_gym.sim.parameters import apply_parameters
from xgo_gym.sim.virtual_rider import VirtualRider

_COLUMN = {name: i for i, name in enumerate(FEEDBACK_FIELDS)}

#: The compared signals, name -> unit: the rich stream's first, then the stand-ins a stock robot's
#: stream gives where it lacks them (:func:`signals`).
SIGNALS: dict[str, str] = {
    "pitch": "rad",
    "pitch_rate": "rad/s",
    "wheel_speed": "rad/s",
    "odometer": "m",
    "yaw_rate": "rad/s",
    "forward_accel": "m/s^2",
    "legs": "as streamed",
    "heading": "rad",
}
#: Each stand-in and the rich signal it stands in for: it is compared only where that one is
#: missing, so that a robot with the rich stream is fitted on the rich signals alone.
STAND_INS: dict[str, str] = {
    "forward_accel": "pitch_rate",
    "legs": "pitch_rate",
    "heading": "yaw_rate",
}


def signals(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The compared signals from feedback rows (FEEDBACK_FIELDS order); NaN where not reported.
    Wheel speed is the mean of both wheels; the odometer counts from the run's set-origin.

    A stock robot streams no gyroscope, wheel speeds or odometer; its stand-ins are the forward
    acceleration (the accelerometer's x: the balance loop's pushes, and the lean), the legs' mean
    (the servos' delay) and the heading (the yaw attitude, unwrapped, from the first packet: the
    turns). Its streamed odometry is no stand-in for the odometer: the stock firmware adds up an
    encoder's count where a speed belongs, so its x and y grow with wherever that count started,
    which no recording knows."""
    c = _COLUMN
    rich = {
        "pitch": rows[:, c["pitch"]],
        "pitch_rate": rows[:, c["gyro_y"]],
        "wheel_speed": 0.5 * (rows[:, c["left_wheel_speed"]] + rows[:, c["right_wheel_speed"]]),
        "odometer": rows[:, c["odometer"]],
        "yaw_rate": rows[:, c["gyro_z"]],
    }
    stand_ins = {
        "forward_accel": rows[:, c["accel_x"]],
        "legs": 0.5 * (rows[:, c["left_leg"]] + rows[:, c["right_leg"]]),
        "heading": _from_first(_unwrapped(rows[:, c["yaw"]])),
    }
    nothing = np.full(len(rows), np.nan)
    for name, instead_of in STAND_INS.items():
        if np.isfinite(rich[instead_of]).any():
            stand_ins[name] = nothing
    return {**rich, **stand_ins}


def _unwrapped(angle: np.ndarray) -> np.ndarray:
    finite = np.isfinite(angle)
    out = np.full(angle.shape, np.nan)
    out[finite] = np.unwrap(angle[finite])
    return out


def _from_first(series: np.ndarray) -> np.ndarray:
    finite = np.flatnonzero(np.isfinite(series))
    return series - series[finite[0]] if finite.size else series


def initial_state(rows: np.ndarray) -> tuple[float, float]:
    """Forward speed (m/s) and pitch rate (rad/s) in the first packet (zero where not reported)."""
    first = signals(rows[:1])
    pitch_rate = float(np.nan_to_num(first["pitch_rate"][0]))
    wheel = float(np.nan_to_num(first["wheel_speed"][0]))
    return WHEEL_RADIUS * (wheel + pitch_rate), pitch_rate


#: The firmware calibration is built and checked on (the named hidden robots, the excitation
#: design, the fit to a frequency response): the LQR, whose runs a replay follows sample by
#: sample. A stock-firmware robot's runs differ about as much as two robots do; it is fitted on
#: statistics of its motion instead (fitting.FITTED_ON_STATISTICS), and checked on robots drawn at
#: random (docs/results/calibration_random_stock_firmware.md).
CALIBRATION_FIRMWARE = "lqr"


class Replayer:
    """Replays set-point sequences on one virtual Rider, re-used from run to run (building one
    designs its controller, which takes longer than a replay).

    Args:
        profile: the robot profile the recording's robot speaks (the replayed board speaks it too).
        feedback_source: ``"stream"`` or ``"polled"``, as in the recording.
        firmware: the firmware the recording's robot runs (the replayed board runs it too).
    """

    def __init__(
        self, profile: RobotProfile, feedback_source: str = "stream", firmware: str = DEFAULT_FIRMWARE
    ) -> None:
        self.profile = profile
        self.feedback_source = feedback_source
        self.board = VirtualRider("flat", seed=0, profile=profile, sensor_noise=None, firmware=firmware)

    def run(
        self,
        setpoints: np.ndarray,
        parameters: Mapping[str, float],
        initial: tuple[float, float] = (0.0, 0.0),
        battery: float = 0.95,
        noise_seed: int | None = None,
    ) -> np.ndarray:
        """Feedback rows of the robot ``parameters`` describe, under ``setpoints``; a simulation
        that diverges yields the rows up to there (NaN after). Without sensor noise, unless
        ``noise_seed`` is given (then the nominal noise, from that seed)."""
        board = self.board
        noise = {"sensor_noise_scale": 0.0} if noise_seed is None else {"sensor_noise_scale": 1.0}
        # Seeded even without noise: the stock firmware's tick lengths come from the same seed,
        # and a replay must be the same robot every time.
        apply_parameters(board, {**parameters, **noise}, noise_seed=0 if noise_seed is None else noise_seed)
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
