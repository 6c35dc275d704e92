"""Calibration: excitation runs, ``serve --set``, the fit, fit files, Minari export.

Hidden robots are served in-process (the same ``check_parameters`` + ``apply_parameters`` path
as ``xgo-gym serve --set``) on simulated time; one test runs the whole chain over a real pty.
"""

import cmath
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from xgo_gym.calibration import excitation, fitting
from xgo_gym.calibration.excitation import SEGMENTS, run_excitation, sequence
from xgo_gym.calibration.fit_file import load_calibration
from xgo_gym.calibration.fitting import STEPS, TOLERANCES, FitResult, _uncertainty, fit, smooth
from xgo_gym.calibration.hidden_robots import (
    HIDDEN_ROBOTS,
    draw_robots,
    fit_hidden,
    record_hidden,
    summary,
    table_row,
)
from xgo_gym.calibration.recordings import load_excitation
from xgo_gym.calibration.replay import CALIBRATION_FIRMWARE, SIGNALS
from xgo_gym.errors import CalibrationError, ParameterError, RecordingError, XgoError
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import RICH_PROFILE, named_profile
from xgo_gym.rider import Rider
from xgo_gym.sim.parameters import PARAMETERS, apply_parameters, check_parameters, parse_assignments
from xgo_gym.sim.virtual_rider import VirtualRider

ROOT = Path(__file__).resolve().parents[1]


def run_script(name: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """One of ``train/``'s scripts, as a user runs it."""
    return subprocess.run(
        [sys.executable, str(ROOT / "train" / name), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **(env or {})},
    )


def test_the_sequence_keeps_its_caps_and_its_documented_table():
    setpoints = sequence()
    assert np.abs(setpoints[:, 0]).max() <= excitation.MAX_SPEED
    assert np.abs(setpoints[:, 1]).max() <= excitation.MAX_YAW_RATE
    assert len(setpoints) == round(sum(s.seconds for s in SEGMENTS) / 0.02) + 1
    assert tuple(setpoints[-1]) == (0.0, 0.0, excitation.MIDDLE_HEIGHT)
    rows = re.findall(r"^\| (\d+\.\d) \| ([^|]+) \|", excitation.__doc__, re.M)
    starts = np.cumsum([0.0] + [s.seconds for s in SEGMENTS[:-1]])
    assert [(float(t), name.strip()) for t, name in rows] == [
        (round(float(t), 1), s.name) for t, s in zip(starts, SEGMENTS)
    ]


def test_parameter_assignments_are_checked():
    assert parse_assignments(["payload_mass=0.1", "latency=0.03"]) == {"payload_mass": 0.1, "latency": 0.03}
    for bad, message in (
        (["payload_mass"], "KEY=VALUE"),
        (["payload_mass=heavy"], "not a number"),
        (["gravity=3"], "unknown parameter 'gravity'"),
        (["payload_mass=-0.1"], r"within \[0, 0.5\] kg"),
        (["latency=nan"], "latency must be a number"),
    ):
        with pytest.raises(ParameterError, match=message):
            parse_assignments(bad)
    with pytest.raises(ParameterError, match="table"):
        check_parameters(["payload_mass"])


def test_a_served_robot_has_the_physics_it_was_set_to():
    board = VirtualRider("flat", seed=0)
    apply_parameters(board, parse_assignments(["latency=0.03", "servo_delay=0.1", "payload_mass=0.2"]))
    board.reset()
    assert board.latency == 0.03 and board.servo_delay == pytest.approx(0.1)
    chassis = board.physics.chassis_id
    assert board.physics.model.body_mass[chassis] == pytest.approx(
        board.physics.nominal_body_mass[chassis] + 0.2
    )
    # The centre of mass's height, never measured, is a parameter: 10 mm up on the chassis moves
    # the body's above the axle 5.7 mm up (the chassis is 57 % of the mass above it).
    apply_parameters(board, {})
    board.reset()
    nominal = board.physics.pendulum_parameters().body_com_height
    apply_parameters(board, {"com_offset_z": 0.01})
    board.reset()
    raised = board.physics.pendulum_parameters().body_com_height
    assert 0.005 < raised - nominal < 0.0065


# One hidden robot in the suite, the one furthest from nominal: its fit took 82 s alone on a 2-core
# machine (calibration_check.md, 2026-12-25). `python train/calibration_check.py` measures all three.
@pytest.fixture(scope="module", params=["heavy_slow"])
def fitted(request, tmp_path_factory):
    """Three recordings fitted, one held out, of a hidden robot (train/calibration_check.py)."""
    name = request.param
    return (
        name,
        parse_assignments(HIDDEN_ROBOTS[name]),
        fit_hidden(tmp_path_factory.mktemp(name), HIDDEN_ROBOTS[name]),
    )


@pytest.mark.slow
def test_a_fit_recovers_the_hidden_robot_well_enough_to_replay_it(fitted):
    name, hidden, result = fitted
    assert result.converged, result.message
    truth = {n: hidden.get(n, PARAMETERS[n].nominal) for n in result.names}
    error = {n: result.values[n] - truth[n] for n in result.names}
    # Bounds from the figures of `python train/calibration_check.py` (docs/calibration.md, "Calibrating the
    # simulator"): the issue's targets where they are met, about twice the worst error seen else.
    assert abs(error["latency"]) <= 0.010
    assert abs(error["com_offset_x"]) <= 0.0002
    assert abs(error["servo_delay"]) <= 0.015
    assert abs(error["motor_strength_scale"]) <= 0.10 * truth["motor_strength_scale"]
    assert abs(error["gain_scale"]) <= 0.10 * truth["gain_scale"]
    assert abs(error["payload_mass"]) <= 0.015  # the target; 4-9 g measured
    for n in result.names:  # each parameter within its tolerance, or reported as not identified
        assert abs(error[n]) <= TOLERANCES[n] or not result.identified(n), (n, error[n], result.verdict(n))
    held_out = result.rmse[result.holdout[0]]
    assert held_out["before"]["normalized"] >= 5.0 * held_out["after"]["normalized"]  # 8.5-15x measured
    # As close as the truth replays it: 0.057 and 0.057 measured (calibration_check.md, 2026-12-25).
    assert held_out["after"]["normalized"] <= 1.1 * held_out["reference"]["normalized"]


def test_a_parameter_the_data_cannot_pin_down_is_reported_with_what_it_trades_against():
    # Three parameters: payload and motor strength move the residuals almost oppositely (a heavier
    # robot is a weaker motor's twin), so their estimates rise and fall together; latency moves
    # them its own way.
    rng = np.random.default_rng(0)
    shape = rng.standard_normal((400, 2))
    j = np.column_stack([shape[:, 0], -shape[:, 0] + 0.002 * rng.standard_normal(400), shape[:, 1]])
    r = 0.01 * rng.standard_normal(400)
    names = ("payload_mass", "motor_strength_scale", "latency")
    x = np.array([0.1, 1.0, 0.02])
    bounds = np.array([[0.0, 0.1, 0.0], [0.5, 3.0, 0.5]])
    intervals, correlation = _uncertainty(x, j, r, *bounds, 1, np.zeros(3))
    assert correlation[0, 1] > 0.99 and abs(correlation[0, 2]) < 0.2 and correlation[2, 2] == 1.0
    result = FitResult(
        names=names,
        values=dict(zip(names, x.tolist())),
        intervals=dict(zip(names, intervals)),
        converged=True,
        message="",
        evaluations=1,
        seconds=0.0,
        signals=("pitch",),
        scales={"pitch": 1.0},
        correlations={
            a: {b: float(correlation[i, k]) for k, b in enumerate(names) if k != i}
            for i, a in enumerate(names)
        },
    )
    low, high = result.intervals["payload_mass"]
    assert high - low > 2 * TOLERANCES["payload_mass"]  # wide: the pair trade freely
    assert result.verdict("payload_mass").startswith(
        "not identified (correlated with motor_strength_scale, r = +"
    )
    assert result.verdict("motor_strength_scale").startswith("not identified (correlated with payload_mass")
    assert result.verdict("latency") == "identified" and result.identified("latency")
    entry = result.to_dict()["parameters"]["payload_mass"]
    assert entry["identified"] is False and entry["correlations"]["motor_strength_scale"] > 0.99
    # A parameter the residuals do not move at all: the whole range, and no partner to blame.
    j[:, 2] = 0.0
    intervals, correlation = _uncertainty(x, j, r, *bounds, 1, np.zeros(3))
    assert intervals[2] == (0.0, 0.5) and correlation[2, 0] == 0.0
    result.intervals["latency"] = intervals[2]
    result.correlations["latency"] = {"payload_mass": 0.0, "motor_strength_scale": 0.0}
    assert result.verdict("latency") == "not identified (the recordings barely move it)"


def test_robots_drawn_at_random_and_the_summary_over_their_fits():
    ranges = {"payload_mass": (0.0, 0.15), "latency": (0.0, 0.04)}
    robots = draw_robots(ranges, 3, seed=7)
    assert robots == draw_robots(ranges, 3, seed=7) and robots != draw_robots(ranges, 3, seed=8)
    values = [parse_assignments(a) for a in robots]
    assert all(0.0 <= v["payload_mass"] <= 0.15 and 0.0 <= v["latency"] <= 0.04 for v in values)
    names = ("payload_mass", "latency")

    def result(payload, interval):  # a fit that landed ``payload`` off the truth, latency exact
        truth = values[len(fits)]
        return FitResult(
            names=names,
            values={"payload_mass": truth["payload_mass"] + payload, "latency": truth["latency"]},
            intervals={
                "payload_mass": (truth["payload_mass"] + payload - interval, truth["payload_mass"] + payload + interval),
                "latency": (truth["latency"] - 0.001, truth["latency"] + 0.001),
            },
            converged=True, message="", evaluations=1, seconds=0.0, signals=("pitch",), scales={"pitch": 1.0},
        )  # fmt: skip

    fits = []
    for payload, interval in ((0.005, 0.01), (0.02, 0.01), (0.03, 0.05)):  # in; out of its interval; wide
        fits.append((robots[len(fits)], result(payload, interval)))
    # The last stopped at its evaluations' limit: its row and the summary say so.
    stopped = fits[-1][1]
    stopped.converged, stopped.evaluations, stopped.seconds = False, 40, 12.0
    stopped.holdout, stopped.rmse = (
        ("held",),
        {"held": {"before": {"normalized": 2.0}, "after": {"normalized": 1.0}}},
    )
    assert table_row("random_7_2", fits[-1][0], stopped).endswith(
        " | 2.000 → 1.000 (2.0×) |  | 12 s, 40 evaluations, not converged |"
    )
    assert any("1 of 3 fits stopped before they converged" in row for row in summary(fits))
    rows = {row.split(" | ")[0]: row.split(" | ") for row in summary(fits)[2:]}
    payload = rows["| `payload_mass`"]
    assert payload[2:] == [
        "0.02",
        "0.03",
        "2/3",
        "2/3",
        "1/2 |",
    ]  # median, largest, coverage, identified, within
    assert rows["| `latency`"][4:] == ["3/3", "3/3", "3/3 |"]


def test_the_compared_signals_keep_the_dynamics_and_lose_the_white_noise():
    t = np.arange(1000) * 0.02
    motion = np.sin(2 * np.pi * 1.0 * t)  # 1 Hz, inside the excitation's band
    noise = 0.1 * np.random.default_rng(0).standard_normal(t.size)
    recorded = np.stack([motion + noise, motion], axis=1)
    recorded[100:110, 0] = np.nan  # missed packets
    smoothed = smooth(recorded)
    assert np.isnan(smoothed[100:110, 0]).all() and np.isfinite(smoothed[:100]).all()
    kept = np.isfinite(smoothed[:, 0])
    # The 1 Hz motion passes without lag or loss (0.002 off at most); of the noise (0.1 rms) 0.041
    # is left.
    assert np.abs(smoothed[:, 1] - motion).max() < 0.004
    assert np.sqrt(np.mean((smoothed[kept, 0] - motion[kept]) ** 2)) < 0.05


def test_a_stock_robot_is_compared_on_stand_ins_for_what_its_stream_lacks():
    from xgo_gym.calibration.replay import STAND_INS, Replayer, signals
    from xgo_gym.protocol.profile import DEFAULT_PROFILE
    from xgo_gym.sim.parameters import NOMINAL

    setpoints = np.array([(0.0, 0.0, 0.09)] * 25 + [(0.2, 1.0, 0.066)] * 75)
    stock = signals(Replayer(DEFAULT_PROFILE, firmware=CALIBRATION_FIRMWARE).run(setpoints, NOMINAL))
    rich = signals(Replayer(RICH_PROFILE, firmware=CALIBRATION_FIRMWARE).run(setpoints, NOMINAL))
    compared = lambda s: {n for n, v in s.items() if np.isfinite(v).any()}  # noqa: E731
    assert compared(stock) == {"pitch", *STAND_INS} and not compared(rich) & set(STAND_INS)
    assert compared(rich) == {"pitch", "pitch_rate", "wheel_speed", "odometer", "yaw_rate"}
    # The turn shows in the stock robot's heading, the crouch in its legs, the step in its lean.
    # 1 rad/s for 75 packets of 1/47 s: 1.52 rad measured; the lean's acceleration peaks at 0.67 m/s^2.
    assert stock["heading"][0] == 0.0 and 1.3 < stock["heading"][-1] < 1.6
    assert stock["legs"][-1] < 0.5 * stock["legs"][20] and np.abs(stock["forward_accel"][25:]).max() > 0.35


def test_calibration_check_refuses_a_profile_or_plan_it_cannot_read(tmp_path):
    refused = run_script("calibration_check.py", "--robot-profile", str(tmp_path / "missing.json"))
    assert refused.returncode == 1 and "robot profile not found" in refused.stderr
    refused = run_script("calibration_check.py", "--plan", str(tmp_path / "plan.json"))
    assert refused.returncode == 1 and "excitation plan" in refused.stderr


def test_recordings_that_do_not_belong_together_or_are_damaged_are_refused(tmp_path):
    good = record_hidden(tmp_path / "good", [], seeds=[0])[0]
    reversed_profile = json.loads((ROOT / "xgo_gym/profiles/rider_rich.json").read_text())
    reversed_profile["speed_sign"] = -reversed_profile["speed_sign"]
    other = record_hidden(tmp_path / "other", [], seeds=[1], profile=reversed_profile)[0]
    with pytest.raises(RecordingError, match="another robot profile"):
        fit([load_excitation(good), load_excitation(other)], workers=1)
    board = VirtualRider(
        "flat", seed=2, profile=RICH_PROFILE, firmware=CALIBRATION_FIRMWARE
    )  # good's firmware
    polled = run_excitation(
        Rider(SimLink(board), profile=RICH_PROFILE), tmp_path / "polled", feedback="polled", watchdog=None
    )
    with pytest.raises(RecordingError, match=r"observes pitch, pitch_rate, yaw_rate \(polled feedback\)"):
        fit([load_excitation(good), load_excitation(polled)], workers=1)
    with pytest.raises(RecordingError, match="no such recording"):
        load_excitation(tmp_path / "missing.npz")
    with pytest.raises(RecordingError, match="is a folder"):
        load_excitation(tmp_path)
    truncated = tmp_path / "cut" / "episode_000.npz"
    truncated.parent.mkdir()
    truncated.write_bytes(good.read_bytes()[:5000])
    truncated.with_suffix(".json").write_text(good.with_suffix(".json").read_text())
    with pytest.raises(RecordingError, match="not a readable recording"):
        load_excitation(truncated)
    meta = json.loads(good.with_suffix(".json").read_text())
    meta["kind"] = "evaluation"
    good.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="not an excitation recording"):
        load_excitation(good)
    with pytest.raises(CalibrationError, match="cannot fit 'gravity'"):
        fit([load_excitation(other)], names=["gravity"], workers=1)


@pytest.mark.slow
def test_a_stock_firmware_robot_is_fitted_on_its_motions_statistics_with_intervals_that_hold(tmp_path):
    # Two runs of one stock-firmware robot differ about as much as two robots do, so it is fitted on
    # statistics of its motion (xgo_gym/calibration/statistics.py), here three parameters of a robot
    # of calibration_check.py's random draws (random_7100_1: gain 1.22, tick 5.4 ms).
    hidden = ["payload_mass=0.0064", "gain_scale=1.224", "tick_period=0.005414"]
    names = ("payload_mass", "gain_scale", "tick_period")
    result = fit_hidden(tmp_path, hidden, names=names, profile=named_profile("stock"), firmware="stock")
    assert result.converged, result.message  # measured: xtol reached
    truth = parse_assignments(hidden)
    for name in names:  # within its tolerance or reported not identified, its interval holding the truth
        low, high = result.intervals[name]
        error = abs(result.values[name] - truth[name])
        assert error <= TOLERANCES[name] or not result.identified(name), (name, error)
        assert low <= truth[name] <= high, (name, low, high)
    # Measured: payload 6.7 g [4.1, 9.2], tick 5.47 ms [5.33, 5.60], gain 1.24 [1.15, 1.34] (its
    # half-width 0.096, within its tolerance of 0.1 by little: either verdict is right).
    assert result.identified("payload_mass") and result.identified("tick_period")
    held_out = result.rmse[result.holdout[0]]
    # On the statistics the fit replays the held-out run as the truth does (0.668 against 0.634)
    # and better than nominal (1.730).
    assert held_out["after"]["normalized"] <= 1.2 * held_out["reference"]["normalized"]
    assert held_out["after"]["normalized"] < 0.6 * held_out["before"]["normalized"]


def test_a_fit_replays_no_trial_step_within_a_hundredth_of_a_difference_step(tmp_path, monkeypatch):
    # Replays that are the recording plus each parameter's own pattern times its distance from the
    # truth, plus a roughness at fine scales (as latency's ticks and the stock firmware's ensemble
    # make the replay's): least squares ends each stage by shrinking its trust region over it.
    recording = load_excitation(record_hidden(tmp_path, [], seeds=[0])[0])
    recorded = np.stack([recording.signals[name] for name in SIGNALS], axis=1)
    names, truth = ("payload_mass", "gain_scale"), np.array([0.08, 1.15])
    steps, resolved = np.array([STEPS[n] for n in names]), fitting.RESOLVED_STEP
    patterns = np.cumsum(np.random.default_rng(0).standard_normal((2, *recorded.shape)), axis=1) / 3000.0
    calls = []

    class Replays:
        def __init__(self, recordings, workers):
            pass

        def __call__(self, parameter_sets, which):
            points = [np.array([p[n] for n in names]) for p in parameter_sets]
            calls.append(points)
            rough = [1e-3 * np.sin(1e5 * (x @ [7.3, 3.1])) for x in points]
            shifts = [np.tensordot((x - truth) / steps, patterns, axes=1) for x in points]
            return [[recorded + shift + r for _ in which] for shift, r in zip(shifts, rough)]

        def close(self):
            pass

    monkeypatch.setattr(fitting, "_Replays", Replays)

    def fitted(resolved_step):
        """The fit, its trials within ``resolved`` steps of the point of its last Jacobian, and its replays."""
        monkeypatch.setattr(fitting, "RESOLVED_STEP", resolved_step)
        calls.clear()
        result = fit([recording], names=names, workers=1)
        unresolved, jacobian_point = 0, None
        for points in calls[:-1]:  # the last: the report's replays of the nominal and fitted robots
            if len(points) == 1 and jacobian_point is not None:
                unresolved += np.max(np.abs(points[0] - jacobian_point) / steps) < resolved
            elif len(points) > 1:  # the shifted points (the base point replayed before them)
                shifted = points[-len(names) :]
                jacobian_point = np.array([shifted[(i + 1) % len(names)][i] for i in range(len(names))])
        return result, unresolved, sum(len(points) for points in calls)

    result, unresolved, replays = fitted(resolved)
    every_trial, every_unresolved, every_replays = fitted(0.0)
    # Measured: 17 of 78 replays were such trials, and with the rule 0 of 59, for the same fit (its
    # values 5e-5 of a gain step apart, the truth 8e-4 of one away).
    assert every_unresolved > 0 and unresolved == 0 and replays < every_replays
    for name, value in zip(names, truth):
        assert abs(result.values[name] - value) < 0.1 * STEPS[name]
        assert abs(result.values[name] - every_trial.values[name]) < 0.01 * STEPS[name]


@pytest.mark.slow
def test_a_fit_that_runs_out_of_evaluations_says_so_with_its_best_values(tmp_path):
    path = record_hidden(tmp_path, ["latency=0.03"], seeds=[0])[0]
    result = fit([load_excitation(path)], names=["latency", "gain_scale"], workers=1, max_evaluations=1)
    assert not result.converged and "maximum number" in result.message
    assert set(result.values) == {"latency", "gain_scale"}
    fit_file = tmp_path / "fit.json"
    fit_file.write_text(json.dumps(result.to_dict()))
    with pytest.raises(CalibrationError, match="did not converge"):
        load_calibration(fit_file)
    args = [str(path), "--parameters", "latency", "--workers", "1", "--max-evaluations", "1"]
    assert run_script("calibrate.py", *args, "--out", str(fit_file)).returncode == 3  # not converged
    written = json.loads(fit_file.read_text())
    assert written["converged"] is False and "before" in next(iter(written["rmse"].values()))
    refused = run_script("calibrate.py", str(path), "--parameters", "gravity", "--out", str(fit_file))
    assert refused.returncode == 1 and re.search("unknown parameter|cannot fit 'gravity'", refused.stderr)
    assert "Traceback" not in refused.stderr


@pytest.mark.slow
def test_a_fit_file_runs_the_fitted_robot_and_centres_the_randomization(tmp_path):
    fit_file = tmp_path / "fit.json"
    fit_file.write_text(
        json.dumps(
            {
                "parameters": {
                    "payload_mass": {"value": 0.1, "low": 0.09, "high": 0.11},
                    "gain_scale": {"value": 1.2, "low": 1.1, "high": 1.3},
                },
                "converged": True,
            }
        )
    )
    env = gym.make("XGO/RiderBalance-v1", calibration=str(fit_file), randomize=False)
    env.reset(seed=0)
    assert env.unwrapped.backend.board.gain_scale == 1.2
    env = gym.make("XGO/RiderBalance-v1", calibration=str(fit_file))
    assert env.unwrapped.randomization.payload_mass == (0.09, 0.11)  # the task randomizes it
    env.reset(seed=0)
    assert 1.1 <= env.unwrapped.backend.board.gain_scale <= 1.3
    for content, message in (
        ({"parameters": {}}, "non-empty"),
        ({"parameters": {"gravity": {"value": 1, "low": 0, "high": 2}}}, "unknown parameter"),
        ({"parameters": {"latency": {"value": 0.3, "low": 0.0, "high": 0.1}}}, "does not hold"),
        ({"parameters": {"latency": {"value": 0.03}}}, "value, low and high"),
    ):
        with pytest.raises(CalibrationError, match=message):
            gym.make("XGO/RiderBalance-v1", calibration=content)
    with pytest.raises(CalibrationError, match="no such fit file"):
        gym.make("XGO/RiderBalance-v1", calibration=str(tmp_path / "nope.json"))
    with pytest.raises(XgoError, match="simulated robot"):
        gym.make("XGO/RiderBalance-v1", backend="serial", port="loop://", calibration=str(fit_file))


@pytest.mark.realtime
@pytest.mark.slow
def test_excite_and_calibrate_over_a_served_pty(tmp_path):
    """The chain a user runs: `xgo-gym serve --set`, `train/excite.py`, `train/calibrate.py`."""
    from test_serve import served

    # On the firmware calibration is built on: a served robot is a stock one unless told otherwise,
    # and on a stock-firmware robot's motion statistics latency, the parameter fitted here, is not
    # identified (docs/results/calibration_random_stock_firmware.md).
    with served("--set", "latency=0.05", "--firmware", CALIBRATION_FIRMWARE) as (device, _):
        out = subprocess.run(
            [
                sys.executable,
                str(ROOT / "train/excite.py"),
                "--port",
                device,
                "--out",
                str(tmp_path),
                "--yes",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert out.returncode == 0, out.stderr
    recording = tmp_path / "episode_000.npz"
    fit_file = tmp_path / "fit.json"
    out = subprocess.run(
        [sys.executable, str(ROOT / "train/calibrate.py"), str(recording), "--out", str(fit_file)]
        + ["--parameters", "latency", "--workers", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(fit_file.read_text())
    # The pty adds the line's time and the server's pacing to the set 50 ms.
    assert 0.045 <= result["parameters"]["latency"]["value"] <= 0.065
    assert (tmp_path / "fit.md").read_text().count("![") == 1
    assert load_calibration(fit_file).values["latency"] == result["parameters"]["latency"]["value"]


def test_episodes_export_to_a_minari_dataset_that_loads_back(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    datasets = {"MINARI_DATASETS_PATH": str(tmp_path / "datasets")}
    made = run_script(
        "export_dataset.py",
        "--sim-episodes",
        "2",
        "--steps",
        "30",
        "--dataset-id",
        "xgo/test-sim-v0",
        env=datasets,
    )
    assert made.returncode == 0, made.stderr
    dataset = minari.load_dataset("xgo/test-sim-v0")
    episode = next(dataset.iterate_episodes())
    assert dataset.total_episodes == 2 and episode.observations.shape == (31, 15)  # the stock set
    assert episode.actions.shape == (30, 3) and episode.truncations[-1]

    from xgo_gym.hardware import EpisodeRecorder

    recorder = EpisodeRecorder(tmp_path / "hw", {"env_id": "XGO/RiderBalance-v1", "observation_set": "stock"})
    env = gym.make("XGO/RiderBalance-v1", max_episode_steps=20)
    env.reset(seed=0)
    recorder.start()
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(np.zeros(3))
        recorder.step(obs, info["applied_action"], reward, None)
    path = recorder.finish({"end_reason": "time limit"})
    made = run_script(
        "export_dataset.py", "--recordings", str(path), "--dataset-id", "xgo/test-hardware-v0", env=datasets
    )
    assert made.returncode == 0, made.stderr
    episode = next(minari.load_dataset("xgo/test-hardware-v0").iterate_episodes())
    assert episode.observations.shape == (20, 15) and episode.actions.shape == (19, 3)
    excitation_run = str(record_hidden(tmp_path, [], seeds=[0])[0])
    refused = run_script(
        "export_dataset.py", "--recordings", excitation_run, "--dataset-id", "xgo/x-v0", env=datasets
    )
    assert refused.returncode == 1 and "not a hardware-evaluation episode" in refused.stderr


def test_a_measured_frequency_response_in_other_units_or_shapes_is_refused(tmp_path):
    from xgo_gym.calibration.frequency_response import load_frequency_response, measured_frequency_response

    real = measured_frequency_response()
    assert len(real["freqs_hz"]) == 8 and round(real["rate_phase_deg"][-1], 1) == -153.0
    good = {k: real[k] for k in ("freqs_hz", "rate_mag", "rate_phase_deg", "wheel_mag", "wheel_phase_deg")}
    cases = (
        ({k: v for k, v in good.items() if k != "wheel_mag"}, "missing wheel_mag"),
        ({**good, "rate_mag": good["rate_mag"][:-1]}, "one value per frequency"),
        ({**good, "freqs_hz": good["freqs_hz"][::-1]}, "must rise"),
        ({**good, "rate_mag": [m * 57.3 * 1023 for m in good["rate_mag"]]}, "rad/s per unit"),
        (
            {**good, "wheel_phase_deg": [math.radians(p) for p in good["wheel_phase_deg"]]},
            "looks like radians",
        ),
        ({**good, "rate_mag": [float("nan")] * 8}, "finite numbers"),
        ([1, 2, 3], "a table of"),
    )
    for data, message in cases:
        with pytest.raises(CalibrationError, match=message):
            load_frequency_response(data)
    with pytest.raises(CalibrationError, match="frequency-response file not found"):
        load_frequency_response(tmp_path / "absent.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(CalibrationError, match="is not valid JSON"):
        load_frequency_response(tmp_path / "bad.json")
    out = subprocess.run(
        [sys.executable, str(ROOT / "train/calibrate.py"), "--frf", str(tmp_path / "bad.json")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode != 0 and "frequency-response file" in out.stderr and "not valid JSON" in out.stderr
    assert not (tmp_path / "fit.json").exists()


@pytest.mark.slow
def test_a_fit_to_a_frequency_response_recovers_the_drive_it_was_probed_from(tmp_path):
    from xgo_gym.calibration.frequency_response import fit_frequency_response, frequency_response

    # A robot nobody chose, probed at three of the real robot's frequencies: the fit finds it.
    truth = {"motor_strength_scale": 0.9, "drive_lag": 0.0095, "imu_delay": 0.004}
    hz = [4.92, 8.68, 13.89]
    probed = [
        frequency_response(f, parameters=truth, firmware=CALIBRATION_FIRMWARE) for f in hz
    ]  # as the fit
    measured = {"freqs_hz": hz}
    for output in ("rate", "wheel"):
        measured[f"{output}_mag"] = [abs(p[output]) for p in probed]
        measured[f"{output}_phase_deg"] = [math.degrees(cmath.phase(p[output])) for p in probed]
    result = fit_frequency_response(measured)
    assert result.converged and result.after["worst_phase_difference_deg"] < 0.5
    assert result.before["worst_phase_difference_deg"] > 3.0  # the nominal robot is off
    for name, value in truth.items():
        low, high = result.intervals[name]
        assert abs(result.values[name] - value) <= 0.1 * value and low <= result.values[name] <= high
    fit_file = tmp_path / "fit.json"
    fit_file.write_text(json.dumps(result.to_dict()))
    assert load_calibration(fit_file).values == result.values


def test_the_calibration_docs_quote_the_stock_firmware_fit_over_robots_drawn_at_random_as_measured():
    """docs/calibration.md's table of the stock-firmware fit is the measurement file's summary."""
    measured = (ROOT / "docs" / "results" / "calibration_random_stock_firmware.md").read_text()
    docs = (ROOT / "docs" / "calibration.md").read_text()
    rows = re.findall(
        r"^\| (`\w+`) \| ±[^|]+ \| [^|]+ \| [^|]+ \| (\d+/\d+) \| (\d+/\d+) \| ([^|]+) \|$", measured, re.M
    )
    assert len(rows) == 8, "the measurement file has no summary of the eight parameters"
    for name, coverage, identified, within in rows:
        assert f"| {name} | {identified} | {within.strip()} | {coverage} |" in docs, name
    ratios = re.findall(r"\| \d+\.\d+ → \d+\.\d+ \((\d+\.\d)×\) \|", measured)
    assert len(ratios) == 10
    low, high = min(ratios, key=float), max(ratios, key=float)
    assert f"fell {low}–{high}× below the nominal model's" in " ".join(docs.split())


def test_the_calibration_docs_quote_the_stock_firmware_excitation_plan_as_designed():
    """docs/calibration.md's table of the stock-firmware plan is the plan file's."""
    from xgo_gym.calibration.design import load_plan

    plan = load_plan(ROOT / "docs" / "results" / "excitation_plan_stock_firmware.json")
    docs = (ROOT / "docs" / "calibration.md").read_text()
    assert plan.firmware == "stock"
    for name in plan.names:
        assert f"| `{name}` | ±{plan.fixed_expected[name]:.3g} | ±{plan.expected[name]:.3g} |" in docs, name
    added = plan.seconds - sum(s.seconds for s in SEGMENTS)
    assert f"it adds {added:g} s (" in " ".join(docs.split())
