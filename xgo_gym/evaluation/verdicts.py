"""Whether a trained policy is worth deploying: each task's criteria against its tuned reference controller, judged on
the suite's results (:func:`xgo_gym.evaluation.suite.evaluate`), and where a policy wins."""

from __future__ import annotations

from dataclasses import dataclass

from xgo_gym.evaluation.statistics import paired_difference
from xgo_gym.evaluation.suite import LOWER_IS_BETTER, METRICS, WAYPOINT_FAMILIES

__all__ = ["DEPLOYMENT_CRITERIA", "DeploymentCriteria", "judge", "paired_metric", "verdict", "wins"]


@dataclass(frozen=True)
class DeploymentCriteria:
    """What a trained policy must show against its task's reference controller to be worth
    deploying: no worse where the reference does well, better where a learner should win."""

    hold: tuple[str, ...]
    """Families where the policy may be worse than the reference by at most :attr:`tolerances`."""
    tolerances: dict[str, float]
    """metric -> how much the policy's mean may exceed the reference's there, in the metric's units."""
    better: dict[str, str]
    """family -> the metric the policy must win there: with non-overlapping 95 % intervals, or,
    if :attr:`paired`, with the 95 % interval of its paired difference wholly on the better side of 0."""
    paired: bool = False
    """Judge :attr:`better` on the same episodes (:func:`paired_metric`): the spread between episodes
    cancels (a hard push against a soft one), which two separate intervals of 20 episodes keep."""


#: Deployment criteria by env id, against the task's tuned reference controller
#: (:func:`~xgo_gym.evaluation.suite.reference_policy`). An id without any is judged by
#: :func:`wins` alone (better somewhere). Balance: the reference (a tuned position hold) keeps
#: place, tilt and heading on flat ground near perfectly; a policy must do as well there, and drift
#: less under pushes and on slopes, where the reference is carried off. Velocity: as safe and as
#: level as the reference everywhere, and a smaller speed error on flat ground and on slopes.
DEPLOYMENT_CRITERIA: dict[str, DeploymentCriteria] = {
    "XGO/RiderBalance-v1": DeploymentCriteria(
        hold=("nominal", "payload", "latency"),
        tolerances={"fell": 0.0, "tilt_rms_deg": 0.05, "drift_m": 0.005, "yaw_rate_rmse": 0.02},
        better={"pushes": "drift_m", "slopes": "drift_m"},
        paired=True,
    ),
    "XGO/RiderVelocity-v1": DeploymentCriteria(
        hold=("nominal", "pushes", "payload", "slopes", "latency"),
        tolerances={"fell": 0.0, "tilt_rms_deg": 0.25},
        better={"nominal": "speed_rmse", "slopes": "speed_rmse"},
        paired=True,
    ),
    # Waypoints: at least the tuned pursuit's success, and faster.
    "XGO/RiderWaypoints-v1": DeploymentCriteria(
        hold=WAYPOINT_FAMILIES,
        tolerances={"success": 0.0, "fell": 0.0},
        better={"waypoints": "time_to_goal_s"},
    ),
}


def judge(results: dict, candidate: str, reference: str = "reference") -> tuple[bool, list[str]]:
    """Whether ``candidate`` is worth deploying instead of ``reference`` by its env id's
    :data:`DEPLOYMENT_CRITERIA`, with one line per criterion (``PASS``/``FAIL`` and the figures)."""
    summary = results["summary"]
    criteria = DEPLOYMENT_CRITERIA.get(results["env_id"])
    if criteria is None:
        found = wins(results, candidate, reference)
        return bool(found), [("PASS " if found else "FAIL ") + verdict(results, candidate, reference)]
    lines, passed = [], True
    for family in criteria.hold:
        for metric, tolerance in criteria.tolerances.items():
            a, b = summary[family][candidate][metric]["mean"], summary[family][reference][metric]["mean"]
            if metric in LOWER_IS_BETTER:
                ok, claim = a <= b + tolerance, f"{a:.4g} <= {reference} {b:.4g} + {tolerance:g}"
            else:
                ok, claim = a >= b - tolerance, f"{a:.4g} >= {reference} {b:.4g} - {tolerance:g}"
            passed &= ok
            lines.append(f"{'PASS' if ok else 'FAIL'} {family} {metric}: {claim}")
    for family, metric in criteria.better.items():
        a, b = summary[family][candidate][metric], summary[family][reference][metric]
        side = "below" if metric in LOWER_IS_BETTER else "above"
        ours, theirs = f"[{a['low']:.4g}, {a['high']:.4g}]", f"{reference} [{b['low']:.4g}, {b['high']:.4g}]"
        if criteria.paired:
            d = paired_metric(results, family, metric, candidate, reference)
            ok = d["n"] >= 2 and (d["high"] < 0 if metric in LOWER_IS_BETTER else d["low"] > 0)
            claim = (
                f"paired difference {d['mean']:+.4g} [{d['low']:+.4g}, {d['high']:+.4g}] (n {d['n']}) "
                f"{side} 0 (separate intervals {ours} and {theirs})"
            )
        else:
            ok, claim = _better(a, b, metric), f"{ours} {side} {theirs}"
        passed &= ok
        lines.append(f"{'PASS' if ok else 'FAIL'} {family} {metric}: {claim}")
    return passed, lines


def paired_metric(results: dict, family: str, metric: str, candidate: str, reference: str) -> dict:
    """``candidate`` minus ``reference`` on ``metric`` over the family's episodes, paired by seed
    (:func:`~xgo_gym.evaluation.statistics.paired_difference`)."""
    detail = results["episodes_detail"][family]
    by_seed = {name: {e.seed: e.metrics[metric] for e in detail[name]} for name in (candidate, reference)}
    seeds = sorted(by_seed[reference])
    return paired_difference([by_seed[candidate][s] for s in seeds], [by_seed[reference][s] for s in seeds])


def verdict(results: dict, candidate: str, reference: str = "reference") -> str:
    """One line: where ``candidate`` beats ``reference`` (:func:`wins`), or that it beats it nowhere."""
    found = wins(results, candidate, reference)
    where = ", ".join(f"{metric} ({family})" for family, metric in found) if found else "nothing"
    return f"{candidate} beats the {reference}, with non-overlapping 95 % intervals, on: {where}"


def wins(results: dict, candidate: str, reference: str) -> list[tuple[str, str]]:
    """(family, metric) where ``candidate`` beats ``reference`` with non-overlapping 95 % intervals."""
    found = []
    for family, by_policy in results["summary"].items():
        for metric in (m for m in METRICS if m in by_policy[candidate]):
            if _better(by_policy[candidate][metric], by_policy[reference][metric], metric):
                found.append((family, metric))
    return found


def _better(a: dict, b: dict, metric: str) -> bool:
    """Whether summary ``a`` (:func:`~xgo_gym.evaluation.statistics.summarize`) is better than
    ``b``: its interval wholly below (above, for a metric where higher is better)."""
    low, high = (a, b) if metric in LOWER_IS_BETTER else (b, a)
    return bool(a["n"] and b["n"] and low["high"] < high["low"])
