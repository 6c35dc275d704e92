"""Robot profiles shipped with the project, as JSON files (see :mod:`xgo_gym.protocol.profile`).

``rider_default.json`` holds every per-robot assumption the project makes until a robot has been
probed (``xgo-gym probe``): the 0x08 stream layout, the set-point signs, the IMU units and the int16
attitude scale. It is the one place those numbers are stated.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

#: The profile used when none is given.
DEFAULT_PROFILE_NAME = "rider_default"


def shipped_profile_path(name: str = DEFAULT_PROFILE_NAME) -> Path:
    """Path of a shipped profile file, by name (without ``.json``)."""
    return Path(str(resources.files(__name__) / f"{name}.json"))


def read_shipped_profile(name: str = DEFAULT_PROFILE_NAME) -> dict[str, Any]:
    """The plain data of a shipped profile."""
    return json.loads(shipped_profile_path(name).read_text())
