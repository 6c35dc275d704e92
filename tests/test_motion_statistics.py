"""The statistics a stock-firmware robot is fitted on, and the spread of fits over its runs."""

import numpy as np

from xgo_gym.calibration.statistics import (
    WINDOW,
    limited_jacobian,
    motion_statistics,
    realized_covariance,
    spread_floor,
    winsorized,
)


def test_the_statistics_are_each_windows_mean_and_the_size_of_its_oscillation():
    t = np.arange(10 * WINDOW) * 0.02
    lean = np.where(t < 5.0, 0.05, 0.10)  # a step of lean halfway
    oscillation = 0.02 * np.sin(2 * np.pi * 4.0 * t)  # 4 Hz, above the split
    series = np.stack([lean + oscillation, np.full(t.size, np.nan)], axis=1)
    series[123:130, 0] = np.nan  # missed packets are bridged
    stats = motion_statistics(series)
    assert stats.shape == (2 * 10 * 2,) and np.isfinite(stats).all()
    means, rms = stats[:20].reshape(10, 2), stats[20:].reshape(10, 2)
    # Away from the step the windows hold the lean and the oscillation's RMS (0.02 / sqrt 2).
    assert np.allclose(means[[0, 1, 2, 7, 8, 9], 0], [0.05] * 3 + [0.10] * 3, atol=0.002)
    assert np.allclose(rms[[0, 1, 2, 7, 8, 9], 0], 0.02 / np.sqrt(2), rtol=0.08)
    assert (means[:, 1] == 0).all() and (rms[:, 1] == 0).all()  # a signal never reported
    # The step itself shows as a larger RMS in its window, not as a lean outside it.
    assert rms[4:6, 0].max() > 1.1 * rms[0, 0]  # 1.22 measured


def test_a_statistic_the_runs_hardly_differ_in_gets_a_floor_from_its_recorded_spread():
    rng = np.random.default_rng(0)
    # Two recordings of 10 windows and 3 signals: means spread by 1, oscillation sizes by 0.1.
    recorded = [(rng.standard_normal((2, 30)) * [[1.0], [0.1]]).ravel() for _ in range(2)]
    floor = spread_floor(recorded, 3)
    assert floor.shape == (120,)
    means_floor, rms_floor = floor[:30], floor[30:60]
    assert 0.03 < means_floor.mean() < 0.07 and 0.003 < rms_floor.mean() < 0.007
    assert np.array_equal(floor[:60], floor[60:])  # one floor per kind and signal


def test_the_spread_of_fits_over_runs_is_what_least_squares_gives_for_that_noise():
    # A linear model with correlated noise: the covariance of the least-squares estimate over runs
    # is A C A^T (A = (J^T J)^-1 J^T), which white-noise intervals (J^T J)^-1 get wrong.
    rng = np.random.default_rng(1)
    j = rng.standard_normal((60, 2))
    mixing = np.eye(60) + 0.9 * np.eye(60, k=1) + 0.9 * np.eye(60, k=-1)
    deviations = rng.standard_normal((4000, 60)) @ mixing.T
    a = np.linalg.pinv(j.T @ j) @ j.T
    expected = a @ mixing @ mixing.T @ a.T
    estimated = realized_covariance(j, deviations)
    assert np.allclose(estimated, expected, rtol=0.08, atol=0.08 * np.abs(expected).max())
    assert not np.allclose(np.linalg.pinv(j.T @ j), expected, rtol=0.3)


def test_a_replay_that_falls_moves_the_ensembles_mean_no_more_than_a_run_at_the_edge_of_the_rest():
    rng = np.random.default_rng(2)
    runs = rng.standard_normal((16, 200))
    floor = np.full(200, 0.05)
    fallen = runs.copy()
    fallen[3, :50] = 90.0  # one run's statistics read gravity: 90 spreads off
    plain_shift = np.abs(fallen.mean(axis=0) - runs.mean(axis=0))[:50]
    tamed_shift = np.abs(winsorized(fallen, floor).mean(axis=0) - winsorized(runs, floor).mean(axis=0))[:50]
    assert plain_shift.min() > 5.0  # 90 / 16, at least
    # Clipped at the median's reach (a few robust spreads of a unit spread): 0.41 measured.
    assert tamed_shift.max() < 0.8
    # Normal runs are hardly touched: 0.13 of a spread at most over 200 statistics (measured), the
    # robust spread of 16 runs being uncertain itself.
    assert np.abs(winsorized(runs, floor).mean(axis=0) - runs.mean(axis=0)).max() < 0.25
    # ... and the clipped mean moves continuously with a run's value (no jump where clipping starts).
    edges = [
        winsorized(np.vstack([runs[:15], runs[15:] + d]), floor).mean(axis=0)[0]
        for d in np.linspace(0, 20, 401)
    ]
    assert np.abs(np.diff(edges)).max() <= 0.05 / 16 + 1e-12
    # A statistic no run moves (the legs held still) stays itself.
    still = np.zeros((16, 3))
    assert np.array_equal(winsorized(still, np.zeros(3)), still)


def test_the_intervals_jacobian_claims_no_more_slope_than_both_sides_show():
    centre = np.zeros(4)
    spread = np.full(4, 2.0)
    # Statistic 0 moves linearly, 1 past a threshold on one side only, 2 by noise alone (the two
    # sides disagree), 3 not at all.
    below = [np.array([-1.0, -0.1, 0.3, 0.0])]
    above = [np.array([1.0, 3.0, 0.2, 0.0])]
    j = limited_jacobian(centre, below, above, [0.5], [0.5], spread)
    assert j.shape == (4, 1)
    assert np.allclose(j[:, 0], [1.0, 0.1, 0.0, 0.0])  # slopes over the step, over the spread
    # At a bound the one side there is stands alone.
    at_bound = limited_jacobian(centre, below, above, [0.0], [0.5], spread)
    assert np.allclose(at_bound[:, 0], [1.0, 3.0, 0.2, 0.0])
