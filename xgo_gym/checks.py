"""The value checks that the project's validation shares (task files, profiles, env arguments)."""

from __future__ import annotations

import math
import numbers
from typing import Any


def is_number(value: Any) -> bool:
    """A plain ``int`` or ``float``, not a ``bool`` (True would otherwise pass as 1)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_finite_number(value: Any) -> bool:
    """:func:`is_number`, and neither infinite nor NaN."""
    return is_number(value) and math.isfinite(value)


def is_real_number(value: Any) -> bool:
    """Any real number (numpy's too), not a ``bool``: what a set-point may be."""
    kind = type(value)
    if kind is float or kind is int:  # the hot path: the env sends plain floats
        return True
    return isinstance(value, numbers.Real) and kind is not bool
