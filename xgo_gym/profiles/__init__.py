"""Robot profiles shipped with the project, as JSON files (see :mod:`xgo_gym.protocol.profile`).

``rider_default.json`` is the stock firmware R-1.1.6 as its manufacturer published it: what a
robot out of the box puts on the wire until it has been probed (``xgo-gym probe``): the bare 0x08
stream (battery, legs, attitude, acceleration, odometry x and y; 45 bytes, about 47 a second),
0x65 holding acceleration then attitude, reads that never span, the set-point signs and the int16
attitude registers in whole degrees. It is the one place those numbers are stated.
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
