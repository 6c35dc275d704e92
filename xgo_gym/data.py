"""Where the project's data folders are: the task catalogue and the MJCF models.

In the checkout they are the top-level ``envs/`` (task files) and ``models/`` (MJCF scenes);
installed, the wheel carries them as the packages ``xgo_gym.tasks`` and ``xgo_gym.models``
(``pyproject.toml`` maps one to the other). Code finds them through this module either way, so
the package also runs straight from a checkout that was never installed.
"""

from __future__ import annotations

import subprocess
from importlib import resources
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parent.parent


def _folder(package: str, checkout_name: str) -> Path:
    try:
        return Path(str(resources.files(package)))
    except ModuleNotFoundError:  # a checkout run without installing: the top-level folder
        return _CHECKOUT / checkout_name


def task_folder() -> Path:
    """The task catalogue: ``envs/`` in the checkout, ``xgo_gym.tasks`` installed."""
    return _folder("xgo_gym.tasks", "envs")


def model_folder() -> Path:
    """The MJCF models: ``models/`` in the checkout, ``xgo_gym.models`` installed."""
    return _folder("xgo_gym.models", "models")


def checkout_git(*args: str) -> str | None:
    """What ``git ARGS`` prints in the package's checkout (``None`` when installed, or without git):
    the commit a run folder or a measurement file records."""
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, cwd=_CHECKOUT, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None
