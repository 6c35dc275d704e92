"""Telemetry in Rerun: what a robot run looked like, as time series (and, in simulation, the
robot's 3D pose and the camera image), in a ``.rrd`` file or a live viewer.

Entity paths, under an optional prefix (an evaluation puts each episode under
``<family>/<policy>/seed_<seed>/``):

* ``feedback/{pitch,roll,yaw}`` (deg), ``feedback/gyro/{x,y,z}`` (rad/s),
  ``feedback/wheel_speed/{left,right}`` (rad/s), ``feedback/odometer`` (m), ``feedback/battery`` (%);
* ``setpoint/{speed,yaw_rate,height}`` (m/s, rad/s, m): what was sent;
* ``link/stale`` (1 on a step without fresh feedback) and ``link/<counter>`` (the link's counters);
* ``world/robot`` (a transform: the chassis pose) and ``world/camera`` (the rendered image), in
  simulation.

Timelines: ``time`` (the robot's or the simulation's clock, s) and ``step``. Needs the ``rerun``
extra (``pip install 'xgo_gym[rerun]'``).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from xgo_gym.errors import XgoError

#: Scalars taken from a :class:`~xgo_gym.protocol.feedback.Feedback`, with their unit conversion.
_FEEDBACK_SERIES = (
    ("feedback/pitch", "pitch", math.degrees),
    ("feedback/roll", "roll", math.degrees),
    ("feedback/yaw", "yaw", math.degrees),
    ("feedback/gyro/x", "gyro_x", float),
    ("feedback/gyro/y", "gyro_y", float),
    ("feedback/gyro/z", "gyro_z", float),
    ("feedback/wheel_speed/left", "left_wheel_speed", float),
    ("feedback/wheel_speed/right", "right_wheel_speed", float),
    ("feedback/odometer", "odometer", float),
    ("feedback/accel/x", "accel_x", float),
    ("feedback/accel/y", "accel_y", float),
    ("feedback/accel/z", "accel_z", float),
    ("feedback/leg/left", "left_leg", math.degrees),
    ("feedback/leg/right", "right_leg", math.degrees),
    ("feedback/odometry/distance", "distance", float),
    ("feedback/mode", "status", float),
    ("feedback/battery", "battery", float),
)


class Telemetry:
    """A Rerun recording of one run: to ``path`` (``.rrd``), to a spawned viewer, or both.

    Args:
        path: the ``.rrd`` file to write (``None``: none).
        spawn: also open a live viewer (a warning, not an error, where none can be spawned).
        application: Rerun's application id.
    """

    def __init__(
        self, path: str | Path | None = None, spawn: bool = False, application: str = "xgo_gym"
    ) -> None:
        if not path and not spawn:  # before importing Rerun, which can take seconds on a cold start
            raise XgoError("telemetry needs a file (--rerun FILE.rrd) or a viewer (--rerun-spawn)")
        try:
            import rerun as rr
        except ImportError:
            raise XgoError("telemetry needs rerun-sdk: pip install 'xgo_gym[rerun]'") from None
        self._rr = rr
        self.path = Path(path) if path else None
        self.stream = rr.RecordingStream(application)
        sinks = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if spawn:
            try:
                rr.spawn(connect=False)
                sinks.append(rr.GrpcSink())
            except Exception as exc:  # no viewer binary, no display
                warnings.warn(f"no live Rerun viewer ({exc}); recording to the file only", stacklevel=2)
        if not sinks:
            raise XgoError("telemetry needs a file (--rerun FILE.rrd) or a viewer (--rerun-spawn)")
        self.stream.set_sinks(*sinks)
        self.prefix = ""
        self._step = 0

    def start_episode(self, prefix: str) -> None:
        """Put what follows under ``prefix/`` (one episode), with its step count from 0."""
        self.prefix = prefix.strip("/") + "/" if prefix else ""
        self._step = 0

    def _at(self, t: float) -> None:
        self.stream.set_time("time", duration=float(t))
        self.stream.set_time("step", sequence=self._step)

    def _scalar(self, name: str, value) -> None:
        if value is None:
            return
        value = float(value)
        if math.isfinite(value):
            self.stream.log(self.prefix + name, self._rr.Scalars(value))

    def log_step(
        self,
        t: float,
        feedback=None,
        setpoints: tuple[float, float, float] | None = None,
        stale: bool | None = None,
        counters: dict | None = None,
    ) -> None:
        """One control step at time ``t``: the feedback, the set-points sent, staleness, counters."""
        self._at(t)
        if feedback is not None:
            for name, field, convert in _FEEDBACK_SERIES:
                value = getattr(feedback, field, None)
                self._scalar(name, None if value is None else convert(value))
        if setpoints is not None:
            for name, value in zip(("speed", "yaw_rate", "height"), setpoints):
                self._scalar(f"setpoint/{name}", value)
        if stale is not None:
            self._scalar("link/stale", float(stale))
        for name, value in (counters or {}).items():
            if isinstance(value, (int, float)):
                self._scalar(f"link/{name}", value)
        self._step += 1

    def log_setpoint(self, t: float, name: str, value: float) -> None:
        """One set-point sent (``speed``, ``yaw_rate`` or ``height``), SI units."""
        self._at(t)
        self._scalar(f"setpoint/{name}", value)

    def log_pose(self, t: float, position, quaternion_wxyz) -> None:
        """The chassis pose in the world (simulation)."""
        self._at(t)
        w, x, y, z = (float(q) for q in quaternion_wxyz)
        self.stream.log(
            self.prefix + "world/robot",
            self._rr.Transform3D(translation=[float(p) for p in position], quaternion=[x, y, z, w]),
        )

    def log_image(self, t: float, frame: np.ndarray) -> None:
        """A rendered camera image (simulation)."""
        self._at(t)
        self.stream.log(self.prefix + "world/camera", self._rr.Image(frame))

    def close(self) -> None:
        """Write everything out."""
        self.stream.flush()
        self.stream.disconnect()


def read_recording(path: str | Path) -> dict[str, list]:
    """The scalar series and logged entities of an ``.rrd`` file, by entity path, read back with
    Rerun's own reader: ``{path: [values...]}`` (images and transforms as their row count)."""
    from rerun.chunk import RrdReader

    series: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        entity = str(chunk.entity_path).lstrip("/")
        if entity.startswith("__"):
            continue
        batch = chunk.to_record_batch()
        column = next((c for c in batch.schema.names if c.endswith("Scalars:scalars")), None)
        if column is None:
            series.setdefault(entity, []).extend([None] * chunk.num_rows)
            continue
        for row in batch.column(column).to_pylist():
            series.setdefault(entity, []).extend(row if isinstance(row, list) else [row])
    return series
