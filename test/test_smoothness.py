"""The command's smoothness metrics (core/smoothness.py): analytic values, the online accumulator against the
whole-series function, and the metrics in run results and campaign rows."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.smoothness import (G0, SMOOTHNESS_METRICS, SmoothnessAccumulator,
                                               command_smoothness)

DT = 0.01


def test_a_held_command_is_smooth_and_its_bank_angle_is_that_of_a_coordinated_turn():
    m = command_smoothness(np.full(500, -12.0), DT)
    assert m["rms_command"] == pytest.approx(12.0) and m["mean_abs_command"] == pytest.approx(12.0)
    assert m["rms_command_rate"] == 0.0 and m["sign_changes_per_s"] == 0.0
    assert m["peak_bank_deg"] == pytest.approx(math.degrees(math.atan(12.0 / G0)))
    assert m["peak_bank_deg"] == pytest.approx(50.74, abs=0.01)


def test_a_command_that_reverses_every_step():
    a = 3.0 * (-1.0) ** np.arange(100)          # +3, -3, +3, ... for 1 s
    m = command_smoothness(a, DT)
    assert m["sign_changes_per_s"] == pytest.approx(99.0)
    assert m["rms_command_rate"] == pytest.approx(6.0 / DT)   # every step jumps by 6 m/s^2
    assert m["rms_command"] == pytest.approx(3.0)


def test_zero_commands_carry_no_sign():
    assert command_smoothness([1.0, 0.0, 0.0, 2.0], DT)["sign_changes_per_s"] == 0.0
    assert command_smoothness([1.0, 0.0, -2.0, 0.0], DT)["sign_changes_per_s"] == pytest.approx(1.0 / (4 * DT))
    assert command_smoothness([], DT) == {k: 0.0 for k in SMOOTHNESS_METRICS}


def test_the_accumulator_of_interleaved_flights_equals_each_flights_series():
    rng = np.random.default_rng(3)
    series = [np.round(rng.normal(0.0, 10.0, n), 1) * (rng.random(n) > 0.2) for n in (40, 75, 1)]
    acc = SmoothnessAccumulator(3, DT)
    for k in range(75):   # the flights still flying at step k, as the campaign engine adds them
        idx = np.array([i for i, s in enumerate(series) if k < s.size])
        acc.add(idx, np.array([series[i][k] for i in idx]))
    for i, s in enumerate(series):
        want, got = command_smoothness(s, DT), acc.metrics(i)
        assert got.keys() == want.keys()
        for k in want:
            assert got[k] == pytest.approx(want[k], rel=1e-12, abs=1e-12), (i, k)


def test_run_results_and_campaign_rows_carry_the_metrics():
    from mppi_guidance_ros.core.campaign.engine import FLIGHT_METRICS  # noqa: PLC0415
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415

    assert set(SMOOTHNESS_METRICS) <= set(FLIGHT_METRICS)
    scn = load_scenario("trapezoid_pursuit", "fast")
    res = run_closed_loop(scn, scn.run("pursuit"))
    assert res.smoothness == command_smoothness(res.series["accel_cmd"], scn.sim_dt)
    assert set(SMOOTHNESS_METRICS) <= set(res.summary())
    # pursuit (eq. 9) turns left round the trapezoid: a smooth command that never reverses for long
    assert res.smoothness["sign_changes_per_s"] < 1.0 and res.smoothness["peak_bank_deg"] <= 72.0
