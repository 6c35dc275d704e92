"""Designed excitation plans: the candidates' caps, the design's choice, plans on file and on the robot."""

from __future__ import annotations

import json

import numpy as np
import pytest

from xgo_gym.calibration import design as design_module
from xgo_gym.calibration.design import CANDIDATES, Plan, check_caps, design, load_plan
from xgo_gym.calibration.excitation import MAX_SPEED, MAX_YAW_RATE, Segment, run_excitation
from xgo_gym.calibration.recordings import load_excitation
from xgo_gym.errors import CalibrationError, RecordingError
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import DEFAULT_PROFILE
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider


def test_every_candidate_motion_keeps_the_caps_and_starts_from_a_held_stand():
    assert len(CANDIDATES) == 27
    for candidate in CANDIDATES:
        check_caps(candidate, "candidate")
        assert candidate[0].name.startswith("hold") and candidate[0].speed == candidate[0].yaw_rate == 0.0
    assert max(abs(s.speed) for c in CANDIDATES for s in c) == MAX_SPEED
    assert max(abs(s.yaw_rate) for c in CANDIDATES for s in c) == MAX_YAW_RATE


def test_the_design_takes_the_motion_that_tells_the_parameters_apart(monkeypatch):
    hold = Segment("hold at middle", 1.0)
    still = (hold, Segment("still", 1.5), Segment("still again", 1.0))
    step = (hold, Segment("speed step", 1.5, speed=0.3), Segment("stop", 1.0))
    monkeypatch.setattr(design_module, "CANDIDATES", (still, step))
    names = ("payload_mass", "motor_strength_scale")
    plan = design(DEFAULT_PROFILE, names, [{}], seconds=4.0, base=())
    assert [s.name for s in plan.segments] == ["hold at middle", "speed step", "stop"]  # one fits in 4 s
    assert set(plan.expected) == set(plan.fixed_expected) == set(names)
    with pytest.raises(CalibrationError, match="no candidate motion fits in 2.0 s"):
        design(DEFAULT_PROFILE, ("payload_mass",), [{}], seconds=2.0, base=())
    # After the fixed sequence, a plan only adds information: every half-width narrows.
    extended = design(DEFAULT_PROFILE, names, [{}], seconds=4.0)
    assert extended.segments[-2].name == "speed step" and len(extended.segments) == 14
    assert all(extended.expected[n] < extended.fixed_expected[n] < 0.1 for n in names)


def test_a_plan_round_trips_and_a_damaged_or_reckless_one_is_refused(tmp_path):
    plan = Plan(
        CANDIDATES[0], ("latency",), "stock", {"latency": 0.004}, {"latency": 0.005}, firmware="stock"
    )
    path = plan.save(tmp_path / "plan.json")
    assert load_plan(path) == plan and plan.seconds == 3.5 and len(plan.setpoints()) == 176
    data = json.loads(path.read_text())
    del data["firmware"]  # a plan written before plans said their firmware: designed on the LQR's
    path.write_text(json.dumps(data))
    assert load_plan(path).firmware == "lqr"
    data["segments"][1]["speed"] = 0.5
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="exceeds the excitation's caps"):
        load_plan(path)
    (tmp_path / "other.json").write_text(json.dumps({"kind": "something else"}))
    with pytest.raises(CalibrationError, match="not an excitation plan"):
        load_plan(tmp_path / "other.json")
    with pytest.raises(CalibrationError, match="excitation plan"):
        load_plan(tmp_path / "missing.json")


def test_a_plan_runs_on_the_robot_and_its_recording_is_fitted_like_any(tmp_path):
    segments = (Segment("hold at middle", 1.0), Segment("turn", 2.0, yaw_rate=1.0), Segment("stop", 1.0))
    board = VirtualRider("flat", seed=0)
    rider = Rider(SimLink(board), profile=board.profile)
    path = run_excitation(rider, tmp_path / "rec", feedback="stream", watchdog=None, segments=segments)
    recording = load_excitation(path)
    assert recording.metadata["sequence"] == "designed" and len(recording.metadata["segments"]) == 3
    assert recording.setpoints[:, 1].max() == 1.0 and recording.setpoints[-1] == pytest.approx((0, 0, 0.09))
    board.run(0.2)  # past the line's latency
    assert board.yaw_rate_setpoint == 0.0 and board.speed_setpoint == 0.0  # neutral on the way out
    # A recording whose set-points went beyond the caps is not replayed.
    data = np.load(path)
    arrays = {k: data[k] for k in data.files}
    arrays["action"][5, 0] = 0.5
    np.savez(path, **arrays)
    with pytest.raises(RecordingError, match="exceed the excitation's caps"):
        load_excitation(path)


def test_design_excitation_writes_a_plan_that_excite_reads(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "train" / "design_excitation.py"
    out = tmp_path / "plan.json"

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(script), *args], capture_output=True, text=True, timeout=300
        )

    made = run("--out", str(out), "--seconds", "3.5", "--robots", "1", "--parameters", "latency")
    assert made.returncode == 0, made.stderr
    plan = load_plan(out)
    assert plan.seconds == 23.5 and plan.names == ("latency",) and "| `latency` | ±0.008 |" in made.stdout
    refused = run("--out", str(tmp_path / "x.json"), "--seconds", "1")
    assert refused.returncode != 0 and "--seconds takes 3 to 100" in refused.stderr
    assert not (tmp_path / "x.json").exists()


@pytest.mark.slow
def test_a_design_for_the_stock_firmware_ranks_motions_by_the_statistics_its_fit_compares(monkeypatch):
    from xgo_gym.protocol.profile import named_profile

    hold = Segment("hold at middle", 1.0)
    still = (hold, Segment("still", 1.5), Segment("still again", 1.0))
    turn = (hold, Segment("turn", 1.5, yaw_rate=1.0), Segment("turn stop", 1.0))
    monkeypatch.setattr(design_module, "CANDIDATES", (still, turn))
    names = ("servo_delay", "latency")
    plan = design(named_profile("stock"), names, [{}], seconds=4.0, base=(), firmware="stock")
    assert plan.firmware == "stock" and [s.name for s in plan.segments] == [
        "hold at middle",
        "turn",
        "turn stop",
    ]
    # The turn narrows latency against the fixed sequence's 20 s (measured: 9.1 ms against 10.6)
    # and says little of the legs (servo delay: 71 ms against 12).
    assert plan.expected["latency"] < plan.fixed_expected["latency"] < 0.02
    assert plan.expected["servo_delay"] > 3 * plan.fixed_expected["servo_delay"]
