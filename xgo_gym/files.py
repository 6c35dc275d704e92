"""Reading the files users hand to the project (task files, robot profiles, policy files)."""

from __future__ import annotations

import json
from pathlib import Path


def read_user_file(path: str | Path, error: type[Exception], what: str) -> str:
    """The text of ``path``; a missing, unreadable or binary file is ``error`` naming ``what``."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise error(f"{what} {path} cannot be read: {exc}") from None


def read_user_json(path: str | Path, error: type[Exception], what: str):
    """The JSON data of ``path``; missing, unreadable or not JSON is ``error`` naming ``what``."""
    try:
        return json.loads(read_user_file(path, error, what))
    except json.JSONDecodeError as exc:
        raise error(f"{what} {path} is not valid JSON: {exc}") from None
