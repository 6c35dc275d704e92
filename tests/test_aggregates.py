"""rliable's aggregates over (runs, tasks) score arrays, and their stratified-bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from xgo_gym.evaluation.aggregates import (
    interquartile_mean,
    normalized_score,
    optimality_gap,
    probability_of_improvement,
    stratified_bootstrap,
)


def test_scores_are_normalized_between_neutral_and_the_reference():
    assert normalized_score(-1000.0, -1000.0, 1500.0) == 0.0
    assert normalized_score(1500.0, -1000.0, 1500.0) == 1.0
    assert normalized_score(2750.0, -1000.0, 1500.0) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="no scale"):
        normalized_score(1.0, 2.0, 2.0)


def test_the_interquartile_mean_ignores_the_outer_quarters():
    scores = np.array([[-100.0, 0.2], [0.4, 0.6], [0.8, 100.0], [0.5, 0.5]])  # 8 scores, 2 cut at each end
    assert interquartile_mean(scores) == pytest.approx(np.mean([0.4, 0.5, 0.5, 0.6]))


def test_the_optimality_gap_counts_only_the_shortfall():
    assert optimality_gap(np.array([[0.5, 1.5], [1.0, 0.0]])) == pytest.approx((0.5 + 0.0 + 0.0 + 1.0) / 4)


def test_probability_of_improvement_is_mann_whitney_averaged_over_tasks():
    x = np.array([[2.0, 0.0], [3.0, 1.0]])
    y = np.array([[1.0, 1.0]])
    # Task 0: both runs beat y's one; task 1: one loses, one ties.
    assert probability_of_improvement(x, y) == pytest.approx((1.0 + 0.25) / 2)
    with pytest.raises(ValueError, match="different tasks"):
        probability_of_improvement(x, np.ones((1, 3)))


def test_the_stratified_bootstrap_resamples_runs_within_each_task():
    rng = np.random.default_rng(1)
    scores = np.column_stack([rng.normal(0.0, 1.0, 50), rng.normal(10.0, 1.0, 50)])
    point, low, high = stratified_bootstrap(np.mean, scores, repetitions=500)
    assert low < point < high and point == pytest.approx(scores.mean())
    # Each task keeps its own runs: the per-task mean of a resample stays near that task's.
    task0, low0, high0 = stratified_bootstrap(lambda s: s[:, 0].mean(), scores, repetitions=500)
    assert -0.5 < low0 < task0 < high0 < 0.5
    # The interval of the mean of 50 runs is about 1.96 x 1/sqrt(100) wide on each side.
    assert 0.25 < high - low < 0.55
