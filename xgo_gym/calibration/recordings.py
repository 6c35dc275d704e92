"""Excitation recordings read back and checked: what the fit replays and compares."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.calibration.excitation import EXCITATION_KIND, MAX_SPEED, MAX_YAW_RATE, SEQUENCE_VERSION
from xgo_gym.calibration.replay import SIGNALS, initial_state, signals
from xgo_gym.errors import ProfileError, RecordingError, XgoError
from xgo_gym.hardware import load_recording
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
from xgo_gym.sim import firmware_of

#: The fewest packets a recording needs (2 s) to be worth fitting.
MIN_STEPS = 100


@dataclass
class ExcitationRecording:
    """One excitation run: what was sent, what came back, on which robot."""

    path: Path
    setpoints: np.ndarray
    """One row per step: speed (m/s), yaw rate (rad/s), height (m)."""
    rows: np.ndarray
    """Feedback packets, one row per step, in FEEDBACK_FIELDS order (NaN: missing)."""
    profile: RobotProfile
    feedback_source: str
    battery: float
    """State of charge at the start, 0..1."""
    metadata: dict[str, Any]

    @property
    def firmware(self) -> str:
        """The firmware the robot runs (:data:`~xgo_gym.sim.FIRMWARES`), as its preflight read it
        (:func:`~xgo_gym.sim.firmware_of`): the replay runs the same."""
        return firmware_of(self.metadata.get("preflight", {}).get("firmware"))

    @property
    def label(self) -> str:
        """``folder/episode_NNN.npz``: what reports call it."""
        return f"{self.path.parent.name}/{self.path.name}"

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """The compared signals (:data:`~xgo_gym.calibration.replay.SIGNALS`)."""
        return signals(self.rows)

    @property
    def observed(self) -> tuple[str, ...]:
        """The signals this recording has (its feedback source may lack some)."""
        return tuple(name for name, values in self.signals.items() if np.isfinite(values).any())

    @property
    def initial_state(self) -> tuple[float, float]:
        """Forward speed and pitch rate at the first packet."""
        return initial_state(self.rows)


def load_excitation(path: str | Path) -> ExcitationRecording:
    """An excitation recording (``episode_NNN.npz`` + ``.json`` from ``train/excite.py``), checked:
    anything else is a :class:`~xgo_gym.errors.RecordingError` saying what is wrong."""
    path = Path(path)
    if path.is_dir():
        raise RecordingError(f"{path} is a folder: name the recording, e.g. {path / 'episode_000.npz'}")
    if not path.exists():
        raise RecordingError(f"no such recording: {path}")
    try:
        data = load_recording(path)
    except XgoError as exc:
        raise RecordingError(str(exc)) from None
    meta = data["metadata"]
    if not isinstance(meta, dict) or meta.get("kind") != EXCITATION_KIND:
        raise RecordingError(
            f"{path} is not an excitation recording (a hardware evaluation's episode?): record one "
            "with train/excite.py"
        )
    if meta.get("sequence") not in (SEQUENCE_VERSION, "designed"):
        raise RecordingError(
            f"{path} ran excitation sequence {meta.get('sequence')!r}; this version replays "
            f"{SEQUENCE_VERSION} and designed plans"
        )
    setpoints, rows = data["action"].astype(np.float64), data["observation"].astype(np.float64)
    if (
        setpoints.ndim != 2
        or setpoints.shape[1] != 3
        or rows.ndim != 2
        or rows.shape[1] != len(FEEDBACK_FIELDS)
    ):
        raise RecordingError(f"{path}: set-points or feedback rows have the wrong shape")
    if len(rows) < MIN_STEPS:
        raise RecordingError(
            f"{path} holds {len(rows)} steps, fewer than the {MIN_STEPS} a fit needs "
            f"(it ended: {meta.get('end_reason', 'unknown')})"
        )
    if not np.isfinite(setpoints).all():
        raise RecordingError(f"{path}: its set-points are not all finite numbers")
    caps = np.array([MAX_SPEED, MAX_YAW_RATE])
    if (np.abs(setpoints[:, :2]) > caps * (1 + 1e-6)).any():  # recorded as float32: a cap is 1e-8 over
        raise RecordingError(
            f"{path}: its set-points exceed the excitation's caps ({MAX_SPEED} m/s, {MAX_YAW_RATE} rad/s)"
        )
    try:
        profile = resolve_profile(meta.get("robot_profile"))
    except ProfileError as exc:
        raise RecordingError(f"{path}: its robot profile is damaged: {exc}") from None
    battery = meta.get("preflight", {}).get("battery", 95)
    return ExcitationRecording(
        path=path,
        setpoints=setpoints,
        rows=rows,
        profile=profile,
        feedback_source=str(meta.get("feedback_source", "stream")),
        battery=float(battery) / 100.0,
        metadata=meta,
    )


def check_same_robot(recordings: list[ExcitationRecording]) -> tuple[str, ...]:
    """Recordings fitted together must come from one robot (one profile) and observe the same
    signals; returns those signals."""
    if not recordings:
        raise RecordingError("no recordings to fit")
    first = recordings[0]
    for other in recordings[1:]:
        if other.profile.to_dict() != first.profile.to_dict():
            raise RecordingError(
                f"{other.path} was recorded with another robot profile than {first.path}: fit one robot at a time"
            )
        if other.firmware != first.firmware:
            raise RecordingError(
                f"{other.path} was recorded on the {other.firmware} firmware, {first.path} on the "
                f"{first.firmware}: fit one robot at a time"
            )
        if other.observed != first.observed or other.feedback_source != first.feedback_source:
            raise RecordingError(
                f"{other.path} observes {', '.join(other.observed)} ({other.feedback_source} feedback), "
                f"{first.path} {', '.join(first.observed)} ({first.feedback_source}): record both the same way"
            )
    observed = first.observed
    if not observed:
        raise RecordingError(f"{first.path} holds no usable feedback: none of {', '.join(SIGNALS)}")
    return observed
