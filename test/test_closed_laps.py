"""Paths that come back to themselves (closed laps, out-and-backs, lawnmower surveys) and the cost-to-go grid.

The grid's value depends on the state alone, so a grid of a whole closed lap, whose exit is next to its start,
is lowest behind the vehicle along the first legs: the shipped controller turned back there. A grid covers a
window of the path ahead of the target that never comes back to itself (core/path_window.py); a path within
the reach that does not come back is covered whole, as before. The flight: a closed 60 m square in a 6 m/s
wind, the shipped controller against NPFG (benchmarks/closed_laps.py; docs/results/closed_laps.md).
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import pytest

from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, value_grid
from mppi_guidance_ros.core.value_provider import ValueProvider
from mppi_guidance_ros.core.path import Path
from mppi_guidance_ros.core.path_window import come_back, path_window

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import closed_laps as cl  # noqa: E402

V, A, R_LA, EPS, REACH = 10.0, 30.0, 5.0, 0.04, 100.0
SQUARE = Path(cl.SHAPES["square60"])
SMALL = CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0, delay=1.0, settle=0.0)


def window(wp, arc, reach=REACH):
    return path_window(wp if isinstance(wp, Path) else Path(wp), arc, reach, R_LA, EPS)


def far_from_start(w, path):
    """The distance of the window's end from the path's part between the window's start and its middle."""
    s = np.linspace(w.start, w.start + 0.5 * w.length, 200)
    seg = np.clip(np.searchsorted(path.arc_start, s, side="right") - 1, 0, path.n_segments - 1)
    px, py = path.point(seg, s - path.arc_start[seg])
    return float(np.min(np.hypot(px - w.waypoints[-1][0], py - w.waypoints[-1][1])))


# ------------------------------------------------------------------------------------------- the windows
@pytest.mark.parametrize("wp", [[[0, 0], [20, 0], [30, 20], [0, 20]], [[0, 0], [40, 0]], [[0, 0], [50, 50]],
                                [[0, 0], [10, 0], [10, 10]], [[0, 0], [60, 0], [60, 40]]])
def test_a_path_within_the_reach_that_does_not_come_back_is_its_own_window_wherever_the_target_is(wp):
    p = Path(wp)
    for arc in (0.0, 5.0, 0.5 * p.total_length, p.total_length):
        w = window(p, arc)
        assert w.whole and w.final and w.waypoints is p.waypoints
        assert (w.start, w.end) == (0.0, p.total_length) and not w.due(arc) and w.covers(arc)


def test_a_closed_lap_is_covered_by_windows_whose_exit_is_never_next_to_the_vehicles_part_of_them():
    lap = Path(cl.SHAPES["triangle40"])   # 120 m: within the reach, but it comes back to its start
    for p in (SQUARE, lap):
        assert come_back(p, 0.0, p.total_length, R_LA, EPS)[0] is not None
        w, n = window(p, 5.0), 0
        while True:   # the windows the provider asks for: the next once the target is past the middle
            assert not w.whole and w.start <= w.end
            assert come_back(p, w.start, w.end, R_LA, EPS)[0] is None      # a window never comes back
            if w.final:
                break
            assert far_from_start(w, p) >= 2 * R_LA    # its exit is away from where the target is meanwhile
            nxt, n = window(p, w.start + 0.5 * w.length), n + 1
            assert w.start < nxt.start < w.end and nxt.end > w.end   # the next overlaps it and goes further
            w = nxt
        assert np.array_equal(w.waypoints[-1], p.waypoints[-1]) and n >= 1
    w = window(SQUARE, 5.0)
    assert w.start == 0.0 and w.end == pytest.approx(REACH) and w.waypoints[-1].tolist() == [60.0, 40.0]


def test_an_out_and_back_window_ends_at_the_turn_until_the_target_is_past_it():
    p = Path(cl.SHAPES["out_and_back"])   # 60 m out along y = 0 and back to (0, 0.5)
    w = window(p, 5.0)
    assert (w.start, w.end) == (0.0, pytest.approx(60.0)) and w.waypoints[-1].tolist() == [60.0, 0.0]
    back = window(p, 75.0)
    assert back.final and back.start == pytest.approx(65.0) and back.waypoints[0][0] == pytest.approx(55.0, abs=0.01)


HAIRPIN = Path([[0, 0], [40, 0], [0, 12]])   # a 163 deg turn at arc 40: the second leg comes back along the first


def test_the_window_after_a_hairpin_starts_at_its_vertex_once_the_target_is_within_2_r_la_of_it():
    """Before the vertex a window ends there (beyond it the path comes back); from 2 R_la before it the window is
    the second leg's from the vertex on, not the one that would start only 2 R_la past it."""
    for arc in (5.0, 20.0, 29.9):
        w = window(HAIRPIN, arc)
        assert not w.final and w.end == pytest.approx(40.0, abs=0.5) and w.start == max(0.0, arc - 2 * R_LA)
    for arc in (30.5, 40.0, 48.0):
        w = window(HAIRPIN, arc)
        assert w.final and w.start == pytest.approx(40.0, abs=0.5) and np.hypot(*(w.waypoints[0] - [40, 0])) < 0.5
        assert come_back(HAIRPIN, w.start, w.end, R_LA, EPS)[0] is None
        assert w.covers(arc)
    assert window(HAIRPIN, 55.0).start == pytest.approx(45.0)   # 2 R_la past the vertex: as everywhere


def test_a_target_stalled_just_past_a_hairpin_gets_the_grid_of_the_leg_after_it():
    """The target approaches at 10 m/s and stops 8 m past the vertex, short of the 2 R_la at which a window would
    start past it: it flies on the grid of the second leg."""
    p = ValueProvider(SMALL, V, A, R_LA)
    t, terms = 0.0, []
    for arc in [*np.arange(0.0, 48.0, 1.0), *([48.0] * 30)]:
        terms.append(p.update(HAIRPIN.waypoints, (0.0, 0.0), t, float(arc)))
        t += 0.1
    g = terms[-1]
    assert g is p.grid and g.window.start == pytest.approx(40.0, abs=0.5) and g.window.final and p.next is None


def test_the_grid_of_the_leg_after_a_hairpin_is_computed_at_once_and_takes_over_2_r_la_before_the_vertex():
    """The first leg's window ends at the vertex (a turn): the window after it starts there whatever the target
    does, so its grid is requested as soon as the first one is in (one delay after the start) and held until the
    target is 2 R_la before the vertex. Only the path's first grid is awaited on the peak alone; before, the second
    leg's grid was asked for only once the target was 2 R_la before the vertex, and the hairpin was flown on the
    peak alone for the delay (1 s here, the lockstep runner's; a GPU fleet's grid takes about as long)."""
    p = ValueProvider(SMALL, V, A, R_LA)
    terms, held = [], []
    for i, arc in enumerate(np.arange(0.0, 60.0, 0.5)):   # 5 m/s: the first grid at 5 m, the next at 10, the vertex at 40
        terms.append(p.update(HAIRPIN.waypoints, (0.0, 0.0), 0.1 * i, float(arc)))
        held.append(p.next)
    first = terms[10]
    assert all(x is PEAK_ONLY for x in terms[:10]) and first is not PEAK_ONLY
    assert first.window.turn and first.window.handover == pytest.approx(first.window.end - 2 * R_LA)
    assert first.window.end == pytest.approx(40.0, abs=0.5)
    nxt = held[20]
    assert nxt is not None and nxt.window.start == pytest.approx(40.0, abs=0.5) and nxt.window.final
    assert p.requests == 2 and all(x is not PEAK_ONLY for x in terms[10:])   # no step on the peak alone
    switch = next(i for i, x in enumerate(terms) if x is nxt)
    assert 0.5 * switch == pytest.approx(first.window.handover, abs=0.5)   # the arc at which it took over
    assert all(x is first for x in terms[10:switch]) and all(x is nxt for x in terms[switch:])


@pytest.mark.parametrize("spacing, end", [(10.0, 84.0), (15.0, 98.0), (30.0, REACH)])
def test_a_lawnmower_window_ends_before_the_next_leg_has_run_alongside_the_first_for_long(spacing, end):
    """Legs 60 m long: 10 m apart the window ends 14 m into the second leg (38 m of path from the first leg's
    point beside it), 15 m apart 23 m into it; 30 m apart the legs are far enough apart for the reach."""
    p = Path(cl.lawnmower(legs=4, length=60.0, spacing=spacing))
    w = window(p, 5.0)
    assert not w.final and w.end == pytest.approx(end)
    assert come_back(p, w.start, w.end, R_LA, EPS)[0] is None
    assert far_from_start(w, p) >= min(spacing, 2 * R_LA)


def test_a_long_path_gets_grids_of_its_windows_where_its_whole_grid_exceeds_max_cells():
    p = Path([[0, 0], [150, 0], [150, 150]])
    st = CostToGoSettings()
    wp = window(p, 120.0)
    assert (wp.start, wp.end) == (pytest.approx(110.0), pytest.approx(210.0))
    assert [list(map(float, q)) for q in wp.waypoints] == [[110.0, 0.0], [150.0, 0.0], [150.0, 60.0]]
    from mppi_guidance_ros.core.cost_to_go import grid_shape  # noqa: PLC0415

    P, nx, ny = grid_shape(p, st)
    assert P * nx * ny > st.max_cells           # the whole path's grid is refused
    P, nx, ny = grid_shape(Path(wp.waypoints), st)
    assert P * nx * ny < st.max_cells


# ------------------------------------------------------------------------------------------- the provider
def test_the_provider_prices_a_closed_lap_with_windows_and_asks_for_the_next_past_the_middle():
    p = ValueProvider(SMALL, V, A, R_LA)
    wp = SQUARE.waypoints
    assert p.update(wp, (0.0, 0.0), 0.0, 5.0) is PEAK_ONLY and p.requests == 1
    g = p.update(wp, (0.0, 0.0), 1.0, 10.0)
    assert g is p.grid and np.array_equal(g.path, wp) and g.window.end == pytest.approx(REACH)
    assert g.waypoints[-1].tolist() == [60.0, 40.0]        # not the lap's end, next to its start
    # the whole lap's grid is lowest behind the vehicle on the first leg: turning back looks cheaper there
    whole = value_grid(SQUARE, (0.0, 0.0), V, A, R_LA, SMALL)
    look = (np.array([20.0, 20.0]), np.array([0.0, 0.0]), np.array([0.0, math.pi]))
    ahead, behind = whole.lookup(*look)
    assert behind < ahead
    ahead, behind = g.lookup(*look)
    assert ahead < behind
    # past the middle of the window the next is requested; the old one prices the rollouts meanwhile
    assert p.update(wp, (0.0, 0.0), 2.0, 49.0) is g and p.requests == 1
    assert "of the path from 0 to 100 m" in p.status()[1]
    assert p.update(wp, (0.0, 0.0), 3.0, 51.0) is g and p.requests == 2
    assert p.update(wp, (0.0, 0.0), 3.5, 76.0) is PEAK_ONLY   # three quarters of it: the peak alone
    g2 = p.update(wp, (0.0, 0.0), 4.0, 77.0)
    assert g2 is p.grid and g2 is not g and g2.window.start == pytest.approx(41.0)
    assert g2.window.end == pytest.approx(141.0) and p.requests == 2
    # a new wind estimate before the middle is priced on the same window
    p.update(wp, (3.0, 0.0), 4.5, 80.0)
    g3 = p.update(wp, (3.0, 0.0), 5.6, 81.0)
    assert p.requests == 3 and g3.wind == (3.0, 0.0) and g3.window == g2.window


def test_a_path_within_the_reach_keeps_the_whole_paths_grid_as_before():
    trap = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
    p = ValueProvider(SMALL, V, A, R_LA)
    for t, arc in ((0.0, 5.0), (1.0, 30.0), (2.0, 60.0), (3.0, 70.0)):
        g = p.update(trap.waypoints, (0.0, 4.0), t, arc)
    assert p.requests == 1 and g.window.whole and np.array_equal(g.waypoints, trap.waypoints)
    ref = value_grid(trap, (0.0, 4.0), V, A, R_LA, SMALL)
    assert np.array_equal(np.asarray(g.J), np.asarray(ref.J)) and (g.x0, g.y0) == (ref.x0, ref.y0)


def test_the_worker_computes_a_windows_grid():
    p = ValueProvider(SMALL, V, A, R_LA, mode="worker")
    try:
        t0 = time.monotonic()
        g = p.update(SQUARE.waypoints, (0.0, 0.0), 0.0, 5.0)
        while g is PEAK_ONLY and time.monotonic() - t0 < 60.0:
            time.sleep(0.05)
            g = p.update(SQUARE.waypoints, (0.0, 0.0), time.monotonic() - t0, 5.0)
        assert g is p.grid and g.window.end == pytest.approx(REACH) and np.array_equal(g.path, SQUARE.waypoints)
        assert g.waypoints[-1].tolist() == [60.0, 40.0]
    finally:
        p.close()


# ------------------------------------------------------------------------------------------- the flight
def test_the_shipped_controller_flies_a_closed_lap_in_wind_without_a_loop_and_as_fast_as_npfg():
    from mppi_guidance_ros.core import mppi_jit  # noqa: PLC0415

    ok, why = mppi_jit.numba_status()
    if not ok:
        pytest.skip(f"the jit backend is unavailable: {why}")
    mppi = cl.fly("square60", 6.0, 120.0, "mppi", seed=2)
    npfg = cl.fly("square60", 6.0, 120.0, "npfg", seed=2)
    assert npfg["completed"] and mppi["completed"], mppi
    assert abs(mppi["extra_turn"]) < 180.0 and mppi["backwards"] < 1.0, mppi
    assert mppi["time"] <= 1.1 * npfg["time"], (mppi, npfg)
    assert mppi["grids"] >= 3      # a window after another round the lap


def test_the_benchmark_flies_the_shipped_cost():
    """benchmarks/closed_laps.py's ``mppi`` is the robust preset (the controller config/mppi_controller.yaml ships:
    test_shipped_controller.py) and its ``mppi_ctg0`` the same without the cost-to-go term."""
    assert cl.SHIPPED_COST == {"cost": "robust"}
    assert cl.CONTROLLERS["mppi_ctg0"]["mppi"] == {"cost": {"cost": "robust", "cost_to_go": 0.0}}
    assert cl.CONTROLLERS["mppi"]["mppi"] == {"cost": {"cost": "robust"}}   # and with it the sampling settings


def test_a_window_before_the_paths_end_exits_at_a_small_circle_about_its_end():
    """The look-ahead circle is the mission's exit (the completion rule); a window that ends before the path's end
    exits at a circle of 0.3 R_la about its end, at least a cell (a circle smaller than a cell may hold no point of
    the grid)."""
    from mppi_guidance_ros.core.path_window import exit_radius   # noqa: PLC0415

    w = window(Path([[0, 0], [20, 0], [20, 6.7], [0, 6.7]]), 1.0)
    assert w.turn and not w.final
    assert exit_radius(w, R_LA, 0.5) == pytest.approx(0.3 * R_LA)
    assert exit_radius(w, R_LA, 2.0) == 2.0 and exit_radius(w, R_LA, 8.0) == R_LA
    last = window(Path([[0, 0], [40, 0]]), 1.0)
    assert last.final and exit_radius(last, R_LA, 0.5) == R_LA


def _fly_mission(flight: int, distance_weight: float | None = None):
    """A flight of the shipped missions campaign (the fast preset, 200 missions) alone, with its detectors;
    ``distance_weight``: the cost-to-go's, where not the shipped one."""
    from dataclasses import replace   # noqa: PLC0415

    from mppi_guidance_ros.core.campaign.perflight import fly_case   # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.replay import case_of_flight   # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.spec import load_campaign   # noqa: PLC0415

    spec = load_campaign("missions", preset="fast", flights=200)
    case = case_of_flight(spec, flight)
    if distance_weight is not None:
        cost = case.run.cost
        case = replace(case, run=replace(case.run, cost=replace(cost, cost_to_go_settings=replace(
            cost.cost_to_go_settings, distance_weight=distance_weight))))
    return case, fly_case(case, "auto", spec.detectors)


def test_an_out_and_back_with_a_close_return_leg_is_flown_round_its_turn_not_back_along_its_first_leg(monkeypatch):
    """Mission 40: 19.5 m out, 6.7 m across, 19.5 m back, a 3.5 m/s wind across the first leg. The first window ends
    10 m into the return leg; with the look-ahead circle about that end as its exit, the circle reached to 1.7 m
    from the first leg, and the value flew back along the first leg and stepped into it: the shipped MPPI turned
    round before the turn (fast preset: a loop and 4.1 m; the node's sizes: it turned round and stalled, 12 s). With
    the small exit it flies round the turn (2.1 m, no detector fired). Measured with the distance weight 0.04 (the
    shipped 0.015 flies it either way: "a calm lap's sharp corner" below)."""
    from mppi_guidance_ros.core import path_window as pw   # noqa: PLC0415

    for eps in (None, 0.04):
        case, row = _fly_mission(40, eps)
        assert case.run.name == "mppi_shipped" and case.scenario.path.total_length == pytest.approx(45.8, abs=0.1)
        assert row["completed"] and row["loops"] == 0 and not row["turned_around"] and not row["stalled"]
        assert row["time_to_complete"] < 6.0 and row["max_tracking_error"] < 3.0
    monkeypatch.setattr(pw, "INNER_EXIT", 1.0)   # the look-ahead circle about every window's end
    _, wide = _fly_mission(40, 0.04)
    assert wide["loops"] >= 1 or wide["turned_around"] or wide["stalled"]
    assert wide["max_tracking_error"] > row["max_tracking_error"] + 1.0


def test_a_long_window_that_ends_at_a_hairpin_prices_the_rollouts_up_to_its_handover():
    """Three quarters of an 80 m window is 60 m; one that ends at a hairpin's vertex is used up to 2 R_la before the
    vertex, where the grid of the leg after it takes over (a window that ends at the reach: three quarters)."""
    w = window(Path([[0, 0], [80, 0], [0, 20]]), 1.0)
    assert w.turn and w.end == pytest.approx(80.0, abs=0.5) and w.handover == pytest.approx(w.end - 2 * R_LA)
    assert w.cover == pytest.approx(w.handover) and w.covers(w.handover - 0.1) and not w.covers(w.handover + 0.1)
    reach = window(Path([[0, 0], [150, 0]]), 1.0)
    assert not reach.turn and not reach.final and reach.cover == pytest.approx(0.75 * REACH)


@pytest.mark.parametrize("flight", [144, 20])
def test_a_calm_laps_sharp_corner_is_flown_within_npfgs_error_where_a_larger_distance_charge_cut_it(flight):
    """Missions 36 and 5: closed laps in under 1 m/s of wind with turns of up to 115 and 126 deg. The value charges
    epsilon per metre flown to the window's end: unrolled, ``J = max_k (d_k + epsilon s_k)``, so over a 100 m window
    0.04 puts up to 4 m on the way to the exit and a 1.5 m corner 40 m or more before it is hidden below that
    charge: the term priced the distance to go, and the shipped MPPI cut the corner 0.2-0.4 m deeper than NPFG's
    turn. At the shipped 0.015 (1.5 m over the window) it swings out before the corner and flies closer than NPFG."""
    case, row = _fly_mission(flight)
    assert case.scenario.path.waypoints[0].tolist() == case.scenario.path.waypoints[-1].tolist()   # a lap
    assert case.run.cost.cost_to_go_settings.distance_weight == 0.015
    _, npfg = _fly_mission(flight + 1)
    assert row["completed"] and row["loops"] == 0 and not row["stalled"], row
    assert row["max_tracking_error"] <= npfg["max_tracking_error"] - 0.1, (row, npfg)
    _, cut = _fly_mission(flight, 0.04)
    assert cut["max_tracking_error"] > npfg["max_tracking_error"] + 0.1, (cut, npfg)
