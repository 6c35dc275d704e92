"""The real robot's trace: the shipped file, its replay through the simulated plant, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from xgo_gym.calibration.traces import TRACE_PERIOD, integrator, load_trace, replay
from xgo_gym.errors import CalibrationError


def test_the_shipped_trace_is_the_documented_subset_and_holds_together():
    trace = load_trace()
    assert len(trace) == 161  # seq 0-160 of trace-run1.jsonl
    # The firmware's pitch rate is minus its pitch's derivative: a mistyped row would break this.
    derivative = -np.diff(trace.pitch) / TRACE_PERIOD
    rate = (trace.rate[1:] + trace.rate[:-1]) / 2
    assert np.corrcoef(derivative, rate)[0, 1] > 0.95  # 0.970 measured
    assert -10.5 < np.degrees(np.median(trace.pitch)) < -10.0  # the firmware's pitch offset: -10.26 deg
    assert trace.command[8] == (261 + 301) / 2 and trace.wheel[16] == pytest.approx((183 + 319) / 2 / 27.5)


def test_one_sample_ahead_the_simulated_plant_predicts_better_than_the_integrator_or_no_change():
    (row,) = replay(horizons=(TRACE_PERIOD,)).values()
    rate = row["rate"]
    # Measured (nominal robot): simulation 0.356, integrator 0.864, no change 0.543 rad/s.
    assert 0.25 < rate["simulation"] < 0.45 < rate["hold"] < rate["integrator"]
    assert rate["integrator"] == pytest.approx(0.864, abs=1e-3)  # no simulation in it
    assert row["wheel"]["simulation"] < row["wheel"]["hold"] < row["wheel"]["integrator"]
    assert row["windows"] == 159


def test_the_integrator_integrates_the_command_it_was_given_late():
    trace = load_trace()
    flat = type(trace)(
        pitch=trace.pitch, rate=np.zeros(len(trace)), command=np.full(len(trace), 10.0),
        commands=trace.commands, wheel=np.zeros(len(trace)),
    )  # fmt: skip
    prediction = integrator(flat, 50, 5)
    assert np.allclose(np.diff(prediction[:, 0]), prediction[0, 0])  # a constant command: a ramp
    assert 0.08 < prediction[0, 0] < 0.1  # 10 units x about 0.51 rad/s^2 per unit x 18 ms


@pytest.mark.parametrize(
    "text, message",
    [
        ("seq,pitch\n0,1\n", "name the columns"),
        ("seq,pitch,pitch_rate,cmd11,cmd21,sp11,sp21\n0,1,2,3,4,5,6\n2,1,2,3,4,5,6\n", "samples are missing"),
        ("seq,pitch,pitch_rate,cmd11,cmd21,sp11,sp21\n0,1,2,3,4,5,x\n1,1,2,3,4,5,6\n", "integer"),
        ("seq,pitch,pitch_rate,cmd11,cmd21,sp11,sp21\n0,1,2,3,4,5,6\n", "two or more rows"),
    ],
)
def test_a_malformed_trace_is_refused(tmp_path, text, message):
    path = tmp_path / "trace.csv"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=message):
        load_trace(path)
    with pytest.raises(CalibrationError, match="cannot read"):
        load_trace(tmp_path / "missing.csv")
