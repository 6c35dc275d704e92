"""``fit.json``: a calibration's fitted parameters, as environments and ``xgo-gym serve`` use them.

``{"parameters": {NAME: {"value": v, "low": l, "high": h, "unit": u}, ...}, "converged": bool, ...}``
with NAME and units as in the task files' ``[randomization]``, ``low``/``high`` a 95 % interval.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from xgo_gym.errors import CalibrationError, ParameterError
from xgo_gym.sim import FIRMWARES
from xgo_gym.sim.parameters import PARAMETERS, check_parameters


def fitted_parameters(
    names, values: dict[str, float], intervals: dict[str, tuple[float, float]]
) -> dict[str, dict[str, Any]]:
    """The ``parameters`` table of a ``fit.json``: each name's value, 95 % interval and unit."""
    return {
        n: {"value": values[n], "low": intervals[n][0], "high": intervals[n][1], "unit": PARAMETERS[n].unit}
        for n in names
    }


@dataclass(frozen=True)
class Calibration:
    """A fitted robot: each parameter's value and 95 % interval."""

    values: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    source: str = ""
    robot_profile: dict[str, Any] | None = None
    firmware: str = "lqr"
    """The firmware of the fitted robot (a fit file from before it was recorded: ``"lqr"``)."""

    def to_dict(self) -> dict[str, Any]:
        """What a run folder keeps (the parameters part of ``fit.json``)."""
        return {
            "parameters": {
                n: {"value": v, "low": self.intervals[n][0], "high": self.intervals[n][1]}
                for n, v in self.values.items()
            },
            "converged": True,
            "source": self.source,
            "robot_profile": self.robot_profile,
            "firmware": self.firmware,
        }


def load_calibration(source: str | Path | dict | Calibration | None) -> Calibration | None:
    """A :class:`Calibration` from a ``fit.json`` path or its content; ``None`` passes through.

    A fit that did not converge, a damaged file, an unknown parameter or an interval that does
    not hold its value is a :class:`~xgo_gym.errors.CalibrationError`.
    """
    if source is None or isinstance(source, Calibration):
        return source
    where = "calibration"
    if isinstance(source, (str, Path)):
        path = Path(source)
        where = str(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"no such fit file: {path}") from None
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"{path} is not a readable fit file: {exc}") from None
    else:
        data = source
    if not isinstance(data, dict) or not isinstance(data.get("parameters"), dict) or not data["parameters"]:
        raise CalibrationError(f"{where}: a fit file holds a non-empty 'parameters' table")
    if data.get("converged") is False:
        raise CalibrationError(
            f"{where}: this fit did not converge ({data.get('message', 'no message')}): refit before using it"
        )
    values, intervals = {}, {}
    for name, entry in data["parameters"].items():
        if not isinstance(entry, dict) or not {"value", "low", "high"} <= set(entry):
            raise CalibrationError(f"{where}: parameters.{name} needs value, low and high")
        try:
            value, low, high = (
                check_parameters({name: entry[key]}, f"{where}: parameters ({key})")[name]
                for key in ("value", "low", "high")
            )
        except ParameterError as exc:
            raise CalibrationError(str(exc)) from None
        if not low <= value <= high:
            raise CalibrationError(
                f"{where}: parameters.{name}: the interval [{low}, {high}] does not hold {value}"
            )
        values[name] = value
        intervals[name] = (low, high)
    profile = data.get("robot_profile")
    firmware = data.get("firmware", "lqr")
    if firmware not in FIRMWARES:
        raise CalibrationError(f"{where}: firmware must be one of {', '.join(FIRMWARES)}, got {firmware!r}")
    return Calibration(values, intervals, where, profile if isinstance(profile, dict) else None, firmware)
