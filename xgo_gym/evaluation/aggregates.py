"""Aggregate scores over runs and tasks with stratified-bootstrap intervals, as the ``rliable``
package defines them (Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical
Precipice", NeurIPS 2021).

Scores are an array ``(runs, tasks)`` of normalized scores, one per training run (seed) and task:
0 is the "do nothing" controller and 1 the task's tuned reference controller
(:func:`normalized_score`). The statistics:

* :func:`interquartile_mean`: the mean of the middle 50 % of all runs' scores (robust to outlier
  runs, more efficient than the median);
* :func:`optimality_gap`: how far the scores fall short of the reference, on average
  (``mean(max(1 - score, 0))``; lower is better, 0 means every run at least matches it);
* :func:`probability_of_improvement`: the probability that a run of one algorithm scores higher
  than a run of another (or of the reference) on a task picked at random (Mann-Whitney's U over
  each task's runs, averaged over tasks).

Intervals come from :func:`stratified_bootstrap`: each task's runs are resampled with replacement,
separately (the tasks are the strata), as ``rliable.library.get_interval_estimates`` does.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = [
    "interquartile_mean",
    "normalized_score",
    "optimality_gap",
    "probability_of_improvement",
    "stratified_bootstrap",
]


def normalized_score(value: float, neutral: float, reference: float) -> float:
    """``value`` on the scale where ``neutral`` is 0 and ``reference`` is 1."""
    span = reference - neutral
    if not span:
        raise ValueError(f"the reference ({reference}) and neutral ({neutral}) scores are equal: no scale")
    return (value - neutral) / span


def interquartile_mean(scores: np.ndarray) -> float:
    """The mean of the middle 50 % of all scores (25 % trimmed from each end, as scipy's
    ``trim_mean``: whole scores only)."""
    flat = np.sort(np.asarray(scores, dtype=float).ravel())
    cut = int(0.25 * flat.size)
    return float(flat[cut : flat.size - cut].mean())


def optimality_gap(scores: np.ndarray, target: float = 1.0) -> float:
    """The mean shortfall of the scores below ``target`` (the reference's score)."""
    return float(np.mean(np.maximum(target - np.asarray(scores, dtype=float), 0.0)))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(a run of ``x`` scores higher than a run of ``y``), ties counting half, averaged over the
    tasks; ``x`` is ``(runs_x, tasks)``, ``y`` is ``(runs_y, tasks)``."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y have different tasks: {x.shape[1]} and {y.shape[1]}")
    per_task = [
        float(np.mean((x[:, t, None] > y[None, :, t]) + 0.5 * (x[:, t, None] == y[None, :, t])))
        for t in range(x.shape[1])
    ]
    return float(np.mean(per_task))


def stratified_bootstrap(
    statistic: Callable[..., float],
    *score_arrays: np.ndarray,
    repetitions: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``statistic(*score_arrays)`` and its percentile interval: each array's runs resampled with
    replacement within each task (column), independently per array; (point, low, high)."""
    arrays = [np.asarray(a, dtype=float) for a in score_arrays]
    rng = np.random.default_rng(seed)
    draws = np.empty(repetitions)
    for r in range(repetitions):
        resampled = []
        for a in arrays:
            rows = rng.integers(0, a.shape[0], size=a.shape)  # per task, its own runs
            resampled.append(np.take_along_axis(a, rows, axis=0))
        draws[r] = statistic(*resampled)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(draws, [tail, 100 - tail])
    return float(statistic(*arrays)), float(low), float(high)
