"""The minimax bound of benchmarks/minimax_bound.py against the analytic start-up of the line.

The line starts with the vehicle on its first waypoint, heading east, 45 deg right of the path.
The best a vehicle can do is to turn left at the largest rate at once: any delay lets it run
further from the path. In still air that flight is a circle of radius R = V^2 / a_max and its
largest distance from the path is R (1 - cos 45 deg) = 0.976 m; in a constant wind it is the
same turn in the moving air, flown here with a fine step. The grid's value must match it to
about a grid cell, and the flight that follows the value function must be flyable.
"""

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

import minimax_bound as mb  # noqa: E402

V, A = mb.V, mb.A_MAX
R = V * V / A
full_left_turn_peak = mb.full_left_turn_peak


def test_line_start_up_in_still_air_is_the_turning_circle():
    exact = R * (1.0 - math.cos(math.radians(45.0)))
    assert full_left_turn_peak(0.0, 0.0) == pytest.approx(exact, abs=2e-3)
    j, it, _ = mb.solve("line", 0.0, 0, cell=0.2, dpsi_deg=5.0)
    assert j == pytest.approx(exact, abs=0.03)  # 0.964 m at this grid, 0.976 m at 0.1 m x 2.5 deg
    assert it < 200  # converged long before the time limit


def test_line_start_up_in_a_wind_pushing_off_the_path_is_the_full_turn_in_the_moving_air():
    """0.5 V towards 315 deg, across the line to its right: the vehicle starts to the path's right, so
    the wind blows it further off, and the full left turn from the first instant is the best flight."""
    th = math.radians(315)
    expect = full_left_turn_peak(0.5 * V * math.cos(th), 0.5 * V * math.sin(th))
    assert expect > R * (1.0 - math.cos(math.radians(45.0))) + 0.5
    j, _, _, flight = mb.solve("line", 0.5, 315, cell=0.2, dpsi_deg=5.0, trajectory=True)
    assert j == pytest.approx(expect, abs=0.05)
    # The greedy flight is flown exactly, so it can only be as good as the bound, up to the grid.
    assert j - 0.05 <= flight[:, 5].max() <= expect + 0.1
    along = (flight[-1, 1] + flight[-1, 2]) / math.sqrt(2.0)
    assert along >= mb.MISSIONS["line"][2] - 1.0  # it reached the exit
    assert np.all(np.abs(flight[:, 4]) <= A + 1e-9)


def test_line_start_up_in_a_wind_pushing_onto_the_path_is_bracketed():
    """0.5 V towards 135 deg blows the vehicle onto the path and across it: the full left turn keeps
    the first excursion (to the right) the smallest any flight can have, a lower bound; then the
    wind carries it over to the left. The greedy flight is flown exactly, so it cannot beat that
    first excursion; the grid's value, interpolated on 0.2-m cells where the values are a few
    centimetres, errs by up to about a cell (here upwards: 0.18 against the flight's 0.08 m)."""
    th = math.radians(135)
    first = full_left_turn_peak(0.5 * V * math.cos(th), 0.5 * V * math.sin(th))
    j, _, _, flight = mb.solve("line", 0.5, 135, cell=0.2, dpsi_deg=5.0, trajectory=True)
    assert flight[:, 5].max() >= first - 0.01
    assert abs(j - flight[:, 5].max()) <= 0.2
    assert j < 0.5 * R * (1.0 - math.cos(math.radians(45.0)))  # the wind helps: under half the still-air peak
