"""The statistics a stock-firmware robot is fitted on, and the spread of fits over its runs."""

import numpy as np

from xgo_gym.calibration.statistics import (
    WINDOW,
    difference_noise_gram,
    motion_statistics,
    realized_covariance,
    spread_floor,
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


def _rough_jacobian(rng, j_true, steps, roughness):
    """Forward differences of a linear mean ``j_true x`` that is rough: each parameter set's mean
    is off by its own noise, whose difference between two sets has mean square ``roughness``."""
    points = rng.standard_normal((len(steps) + 1, j_true.shape[0])) * np.sqrt(roughness / 2)
    return j_true + (points[1:] - points[0]).T / steps


def test_the_noise_a_rough_mean_puts_in_a_forward_difference_jacobian_is_what_its_gram_says():
    rng = np.random.default_rng(2)
    steps, roughness = np.array([0.5, -0.2, 0.1]), 0.02
    zero = np.zeros((400, 3))
    grams = [(lambda n: n.T @ n)(_rough_jacobian(rng, zero, steps, roughness)) for _ in range(3000)]
    expected = difference_noise_gram(roughness, steps, 400)
    assert np.allclose(np.mean(grams, axis=0), expected, rtol=0.03, atol=0.03 * np.abs(expected).max())
    assert expected[0, 1] < 0 < expected[0, 2]  # the shared base point, through the steps' signs


def test_a_parameter_the_mean_does_not_move_gets_its_priors_width_not_one_from_the_roughness():
    rng = np.random.default_rng(3)
    j_true = np.zeros((480, 3))
    j_true[:, 0] = rng.standard_normal(480) * 20.0  # well identified
    j_true[:, 1] = rng.standard_normal(480) * 4.0  # weakly: its column's noise (3) is about as large
    steps, roughness = np.array([0.05, 0.05, 0.15]), 0.15**2  # the third moves nothing
    prior = np.diag([1.0 / 0.5**2] * 3)
    deviations = rng.standard_normal((16, 480))
    expected = np.linalg.pinv(j_true[:, :2].T @ j_true[:, :2])  # white noise of unit spread
    plain, corrected = [], []
    for _ in range(20):
        j = _rough_jacobian(rng, j_true, steps, roughness)
        plain.append(np.sqrt(np.diag(realized_covariance(j, deviations))))
        noise = difference_noise_gram(roughness, steps, 480)
        corrected.append(np.sqrt(np.diag(realized_covariance(j, deviations, noise, prior))))
    plain, corrected = np.median(plain, axis=0), np.median(corrected, axis=0)
    sigma = np.sqrt(np.diag(expected))
    # The roughness looks like information: without the correction the unmoved parameter gets a
    # tenth of its prior's sigma (0.048 measured), the weak one two thirds of its own (0.67).
    assert plain[2] < 0.2 * 0.5 and plain[1] < 0.8 * sigma[1]
    assert 0.8 * 0.5 < corrected[2] < 1.2 * 0.5  # 0.500
    assert 0.8 < corrected[1] / sigma[1] < 1.25  # 0.95
    assert abs(corrected[0] / sigma[0] - 1.0) < 0.15  # 0.93: the well-identified one as it was
