"""Statistics of a robot's motion, what a stock-firmware robot is fitted on (a synthetic likelihood).

The stock firmware's cascade turns the IMU's noise into an oscillation whose phase no replay
reproduces: two runs of one robot differ about as much as two robots do, and a time-series
residual is rough in the parameters (along gain scale, a nominal recording's low-passed residual
went 0.15, 0.35, 0.22 at 1.00, 1.01, 1.02 of it; averaged over eight runs no smoother). What the
runs of one robot share is their statistics. So a recording is summed up by
:func:`motion_statistics` -- for each window of about a second and each compared signal, its
low-passed mean (the lean, the legs, the heading: payload, centre of mass, servos, turns) and the
RMS of what lies above that band (the oscillation's size: gains, latency, tick period) -- and the
fit compares them with the mean over :data:`ENSEMBLE` noisy replays of the same set-points (the
same seeds for every parameter set, so that two candidates differ by their parameters, not by
their noise), each statistic divided by its spread over those runs (as in Wood's synthetic
likelihood, *Nature* 466, 2010).

The intervals come from the runs too (:func:`realized_covariance`): each run's statistics minus
the ensemble's mean move a least-squares fit by a step the Jacobian gives, and the spread of those
steps is the spread of fits over runs of that robot. This holds the statistics' correlations
(neighbouring windows, one signal's mean and its RMS) without estimating them one by one.

The ensemble's mean is still rough at every scale: a change of a thousandth of a tolerance moves
it about as much as half a tolerance of a weak parameter does. A parameter whose finite difference
is mostly that roughness (measured at the fit:
:func:`~xgo_gym.calibration.fitting.rough_columns`) gets the whole range as its interval, since
its local slope says nothing of where it lies (a sliding friction above what the motions demand
leaves the mean as it is: fits of it landed at 2.0-2.4 for robots of 0.77-1.36, intervals far from
the truth).
"""

from __future__ import annotations

import numpy as np

from xgo_gym.rider import FEEDBACK_PERIOD

#: How many noisy replays of each recording a parameter set's statistics are the mean of.
ENSEMBLE = 16
#: Their noise seeds: the same for every parameter set (common random numbers).
ENSEMBLE_SEEDS = tuple(range(101, 101 + ENSEMBLE))
#: The packets of one window of :func:`motion_statistics` (a second at 50 Hz).
WINDOW = round(1.0 / FEEDBACK_PERIOD)
#: Where a signal's mean ends and its oscillation begins, Hz (the stock firmware's low-pass).
SPLIT_HZ = 1.0
#: The least a statistic's spread can be, as a share of its recorded spread over the windows: a
#: statistic the runs hardly differ in (the legs' mean) does not outweigh all the others.
SPREAD_FLOOR = 0.05
#: ... and at least this (in the signals' units): a statistic that no run and no window moves (the
#: legs held still) is not divided by zero.
SPREAD_MINIMUM = 1e-9


def motion_statistics(series: np.ndarray) -> np.ndarray:
    """The statistics of a recording's compared signals (samples x signals, 50 Hz): for each
    whole :data:`WINDOW` and signal, the mean of the signal low-passed at :data:`SPLIT_HZ`, then
    the RMS of the rest; as one vector (means of every window and signal first, then the RMS).
    NaN samples are bridged; a signal that is NaN throughout counts as zero."""
    from scipy.signal import butter, filtfilt

    bridged = _bridged(series)
    low_b, low_a = butter(2, SPLIT_HZ * 2.0 * FEEDBACK_PERIOD)
    low = filtfilt(low_b, low_a, bridged, axis=0)
    windows = len(series) // WINDOW
    shape = (windows, WINDOW, series.shape[1])
    means = low[: windows * WINDOW].reshape(shape).mean(axis=1)
    oscillation = np.sqrt(((bridged - low)[: windows * WINDOW].reshape(shape) ** 2).mean(axis=1))
    return np.concatenate([means.ravel(), oscillation.ravel()])


def ensemble_statistics(runs: list[list[np.ndarray]]) -> np.ndarray:
    """The statistics of an ensemble's ``runs`` (each a list of recordings' series), one row per
    run: its recordings' :func:`motion_statistics`, concatenated."""
    return np.stack([np.concatenate([motion_statistics(series) for series in run]) for run in runs])


def spread_floor(
    recorded: list[np.ndarray], n_signals: int, reference: list[np.ndarray] | None = None
) -> np.ndarray:
    """:data:`SPREAD_FLOOR` of each statistic's spread over the windows (of every recording: the
    same kind and signal), for the concatenated statistics of ``recorded``; the spread is that of
    the ``reference`` statistics' windows if given (a motion too short or too still to spread)."""
    source = np.concatenate([r.reshape(2, -1, n_signals) for r in (reference or recorded)], axis=1)
    spread = SPREAD_FLOOR * np.std(source, axis=1, keepdims=True)
    return np.concatenate(
        [np.broadcast_to(spread, (2, r.size // (2 * n_signals), n_signals)).ravel() for r in recorded]
    )


def comparison_spread(
    runs: np.ndarray, recorded: list[np.ndarray], n_signals: int, reference: list[np.ndarray] | None = None
) -> np.ndarray:
    """What each statistic's error is divided by: its spread over the ``runs`` of an ensemble
    (runs x statistics), at least :func:`spread_floor` of the ``recorded`` statistics (or of the
    ``reference``) and :data:`SPREAD_MINIMUM`, widened for the ensemble's mean being uncertain
    too (the recorded run's own spread, and that of a mean of :data:`ENSEMBLE` runs)."""
    floor = np.maximum(spread_floor(recorded, n_signals, reference), SPREAD_MINIMUM)
    return np.maximum(runs.std(axis=0, ddof=1), floor) * np.sqrt(1.0 + 1.0 / ENSEMBLE)


def realized_covariance(j: np.ndarray, deviations: np.ndarray) -> np.ndarray:
    """The estimates' covariance over runs of one robot. ``j``: the Jacobian of the weighted
    residuals; ``deviations`` (runs x statistics): each run's weighted statistics minus the
    ensemble's mean. A run's deviation ``e`` moves a least-squares fit by ``A e``,
    ``A = (J^T J)^-1 J^T``; the recorded run is one more, and the ensemble's mean it is compared
    with is uncertain by the spread over ``1/runs`` of them."""
    runs = deviations.shape[0]
    steps = np.linalg.pinv(j.T @ j) @ j.T @ deviations.T
    return steps @ steps.T / (runs - 1) * (1.0 + 1.0 / runs)


def _bridged(series: np.ndarray) -> np.ndarray:
    out = np.zeros(series.shape)
    samples = np.arange(len(series))
    for k, column in enumerate(series.T):
        finite = np.isfinite(column)
        if finite.any():
            out[:, k] = np.interp(samples, samples[finite], column[finite])
    return out
