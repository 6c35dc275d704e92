"""The statistics a stock-firmware robot is fitted on, and the spread of fits over its runs."""

import numpy as np

from xgo_gym.calibration.fitting import _intervals, rough_columns
from xgo_gym.calibration.statistics import WINDOW, motion_statistics, realized_covariance, spread_floor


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


def test_a_jacobian_column_the_means_roughness_makes_up_gives_its_parameter_the_whole_range():
    # A linear mean that is rough: each parameter set's mean is off by noise of its own (as the
    # stock firmware's ensemble mean is at every scale), whose change between two nearby sets has
    # a mean square of `roughness` per statistic.
    rng = np.random.default_rng(4)
    size, steps, roughness = 480, np.array([0.05, 0.05, 0.15]), 0.15**2
    slopes = np.zeros((size, 3))
    slopes[:, 0] = rng.standard_normal(size) * 4.0  # moves the mean 0.2 a step: a third is noise
    slopes[:, 1] = rng.standard_normal(size) * 1.0  # 0.05 a step against 0.15 of roughness
    points = rng.standard_normal((4, size)) * np.sqrt(roughness / 2)  # base, then each shifted one
    j = slopes + (points[1:] - points[0]).T / steps  # the third moves nothing: roughness alone
    measured = float(np.mean((points[1] - points[0]) ** 2))  # what the fit measures at its point
    assert rough_columns(j, steps, measured).tolist() == [False, True, True]
    x, low, high = np.array([1.0, 1.0, 1.0]), np.zeros(3), np.full(3, 5.0)
    covariance = np.linalg.pinv(j.T @ j)
    plain, _ = _intervals(x, covariance, j, low, high, np.zeros(3))
    intervals, correlation = _intervals(
        x, covariance, j, low, high, np.zeros(3), rough_columns(j, steps, measured)
    )
    assert intervals[0] == plain[0] and intervals[1] == intervals[2] == (0.0, 5.0)
    assert (correlation == np.eye(3)).all()  # so a verdict says the recordings barely move them
    assert plain[2][1] - plain[2][0] < 0.3  # 0.20 of 5: roughness alone looked like a narrow interval
