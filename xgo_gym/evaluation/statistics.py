"""Statistics of the evaluation suite: 95 % intervals of a metric over episodes."""

from __future__ import annotations

import math

import numpy as np

from xgo_gym.errors import ParameterError

#: Metrics that are rates of an event per episode (0 or 1 each), with a Wilson interval.
PROPORTIONS = ("fell", "success")


def wilson_interval(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(values: list[float], metric: str) -> dict[str, float]:
    """Mean and 95 % interval (Wilson for the fall and success rates, normal approximation otherwise)."""
    finite = [v for v in values if not math.isnan(v)]
    n = len(finite)
    if n == 0:
        return {"mean": float("nan"), "low": float("nan"), "high": float("nan"), "n": 0}
    mean = float(np.mean(finite))
    if metric in PROPORTIONS:
        low, high = wilson_interval(sum(finite), n)
    else:
        half = 1.96 * float(np.std(finite, ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
        low, high = mean - half, mean + half
    return {"mean": mean, "low": low, "high": high, "n": n}


def paired_difference(candidate: list[float], reference: list[float]) -> dict[str, float]:
    """Mean and 95 % interval (normal approximation) of ``candidate[i] - reference[i]`` over the
    episodes where both are defined: the same seeds, so the same courses, pushes and robots. The
    spread between episodes (a long course against a short one) cancels, which makes it a much
    sharper comparison than two separate intervals."""
    if len(candidate) != len(reference):
        raise ParameterError(
            f"paired values need the same episodes, got {len(candidate)} and {len(reference)}"
        )
    differences = [a - b for a, b in zip(candidate, reference) if not (math.isnan(a) or math.isnan(b))]
    return summarize(differences, "difference")
