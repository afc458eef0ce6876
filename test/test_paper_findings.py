"""The paper's findings (section 4) on seeded closed-loop runs, fast preset, core engine.

Each scenario is flown once per module (about 2 s each on the 2-core machine).
"""

import numpy as np
import pytest

from mppi_guidance_ros.core import load_scenario, run_scenario

SEED = 0


@pytest.fixture(scope="module")
def results():
    cache = {}

    def get(name):
        if name not in cache:
            scn = load_scenario(name, preset="fast")
            cache[name] = {r.name: r for r in run_scenario(scn, seed=SEED)}
        return cache[name]

    return get


def test_every_run_completes_the_path(results):
    for name in ("line_pursuit", "trapezoid_pursuit", "trapezoid_complex", "line_wind", "trapezoid_wind"):
        for r in results(name).values():
            assert r.completed, (name, r.name)
            assert r.max_abs_accel <= 30.0 + 1e-9


def test_table2_mppi_lambda_1000_lowest_and_gap_largest_on_trapezoid(results):
    line, trap = results("line_pursuit"), results("trapezoid_pursuit")
    for tab in (line, trap):
        assert tab["mppi_lambda_1000"].cost_sum < tab["pursuit"].cost_sum
        assert tab["mppi_lambda_1000"].cost_sum < tab["mppi_lambda_10000"].cost_sum
    gap_line = line["pursuit"].cost_sum / line["mppi_lambda_1000"].cost_sum
    gap_trap = trap["pursuit"].cost_sum / trap["mppi_lambda_1000"].cost_sum
    assert gap_trap > 2.0 * gap_line


def test_table4_both_mppi_below_pursuit_on_the_complex_cost(results):
    tab = results("trapezoid_complex")
    assert tab["mppi_lambda_1"].cost_sum < tab["pursuit"].cost_sum
    assert tab["mppi_lambda_10"].cost_sum < tab["pursuit"].cost_sum
    # Smaller temperature: closer to the cost minimiser.
    assert tab["mppi_lambda_1"].cost_sum < tab["mppi_lambda_10"].cost_sum


@pytest.mark.parametrize("name", ["line_wind", "trapezoid_wind"])
def test_table6_wind_without_ndo_worst_with_ndo_above_no_wind(results, name):
    tab = results(name)
    no_ndo, ndo, calm = (tab[k].cost_sum for k in ("mppi_without_ndo", "mppi_with_ndo", "mppi_no_wind"))
    assert no_ndo > ndo > calm


@pytest.mark.parametrize("name", ["line_wind", "trapezoid_wind"])
def test_fig7_ndo_keeps_the_uav_on_the_path(results, name):
    tab = results(name)
    assert tab["mppi_with_ndo"].mean_cross_track_error < 0.5 * tab["mppi_without_ndo"].mean_cross_track_error


def test_fig8_ndo_estimate_tracks_the_sinusoidal_wind(results):
    s = results("trapezoid_wind")["mppi_with_ndo"].series
    late = s["t"] > 0.5
    assert np.max(np.abs(s["wind_est_x"][late] - s["wind_x"][late])) < 0.15
    assert np.max(np.abs(s["wind_est_y"][late])) < 0.05
