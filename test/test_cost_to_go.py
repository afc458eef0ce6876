"""The minimax cost-to-go (core/cost_to_go.py) and the MPPI term that uses it.

Analytic values on a straight path: a vehicle on the line, heading along it, flies straight at no
distance, so its value is the distance weight times the ground distance to the final circle; one
off the line, heading along it, can only come back, so its value is its own distance (the charge
per metre is hidden below it: J = max_k (d_k + epsilon s_k)), within a step of the grid. The lookup
interpolates and caps; the provider hands a grid out only after its modelled delay, asks for a new
one when the path changes or the wind estimate moves and holds, and says why there is none. The term itself is ``w N max(peak, J(x_N))`` per rollout.
"""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.cost_to_go import (PEAK_ONLY, CostToGoSettings, ValueGrid, final_circle, minimax_value,
                                               value_grid)
from mppi_guidance_ros.core.value_provider import ValueProvider
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState

V, A, R_LA = 10.0, 30.0, 5.0
LINE = Path([[0.0, 0.0], [40.0, 0.0]])
EPS = 0.02
FAST = CostToGoSettings(cell=0.5, heading_cell=10.0, margin=4.0, distance_weight=EPS, delay=1.0, settle=0.25)


@pytest.fixture(scope="module")
def line_grid():
    return value_grid(LINE, (0.0, 0.0), V, A, R_LA, FAST)


def test_on_the_line_heading_along_it_the_value_is_the_distance_charge_to_the_final_circle(line_grid):
    g = line_grid
    assert g.converged and g.shape == (36, 97, 17)
    step = V * 2 * math.radians(10.0) * V / A   # the ground distance of one step
    for x in (5.0, 10.0, 20.0):
        j = float(g.lookup(np.array([x]), np.array([0.0]), np.array([0.0]))[0])
        assert j == pytest.approx(EPS * (40.0 - R_LA - x), abs=EPS * step + 1e-6)
    # heading the other way it must turn round first, at least a turning radius off the line
    back = float(g.lookup(np.array([10.0]), np.array([0.0]), np.array([math.pi]))[0])
    assert back > 0.9 * V * V / A


def test_off_the_line_the_value_is_at_least_the_distance_and_about_it(line_grid):
    for y in (1.0, -2.0, 3.0):
        j = float(line_grid.lookup(np.array([10.0]), np.array([y]), np.array([0.0]))[0])
        assert j >= abs(y) - 0.05                       # the peak is at least where it is now
        assert j <= abs(y) + 0.15                       # turning back costs nothing above it


def test_lookup_interpolates_in_heading_and_caps_outside_the_grid(line_grid):
    g = line_grid
    x, y = np.array([12.0]), np.array([1.5])
    a = g.lookup(x, y, np.array([math.radians(10.0)]))
    b = g.lookup(x, y, np.array([math.radians(20.0)]))
    mid = g.lookup(x, y, np.array([math.radians(15.0)]))
    assert float(mid[0]) == pytest.approx(0.5 * float(a[0] + b[0]), rel=1e-6)
    # a full turn of heading is the same state
    np.testing.assert_allclose(g.lookup(x, y, np.array([math.radians(15.0) + 4 * math.pi])), mid, rtol=1e-9)
    far = g.lookup(np.array([-50.0, 12.0]), np.array([0.0, 40.0]), np.array([0.0, 0.0]))
    assert np.all(far == g.cap) and g.cap == FAST.margin


def test_distance_weight_zero_is_the_pure_minimax_bound():
    """Without the distance weight, a state on the line heading along it is worth 0 (nothing ever goes
    above the distance it has); with the weight it is worth the ground distance to the exit."""
    ex = final_circle(LINE, R_LA)
    pure = minimax_value(LINE, (0.0, 0.0), V, A, ex, 0.5, 10.0, 4.0, distance_weight=0.0, max_time=20.0)
    charged = minimax_value(LINE, (0.0, 0.0), V, A, ex, 0.5, 10.0, 4.0, distance_weight=EPS, max_time=20.0)
    i, j = int(round((10.0 - pure.xs[0]) / 0.5)), int(round((0.0 - pure.ys[0]) / 0.5))
    assert float(pure.J[0, i, j]) == pytest.approx(0.0, abs=1e-9)
    assert float(charged.J[0, i, j]) == pytest.approx(EPS * 25.0, abs=0.03)


@pytest.mark.parametrize("wind, eps, watch", [((3.0, -2.0), 0.04, None), ((0.0, 0.0), 0.0, None),
                                              ((-6.0, 4.0), 0.04, (5.0, 1.0, 0.0))])
def test_the_fused_sweep_computes_the_numpy_sweeps_grid_to_the_last_bit(monkeypatch, wind, eps, watch):
    """core/jit/value_sweep.py against the NumPy sweep of core/value_iteration.py: the same J, the same
    iteration at which every value last fell, the same number of iterations (also with a watched state)."""
    pytest.importorskip("numba")
    from mppi_guidance_ros.core import value_iteration as vi  # noqa: PLC0415

    path = Path([[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]])
    args = (path, wind, V, A, final_circle(path, R_LA), 0.5, 15.0, 6.0)
    kw = dict(distance_weight=eps, max_time=30.0, watch=watch, settle_time=1.0 if watch else None)
    assert vi._fused_sweep() is not None
    fused = vi.minimax_value(*args, **kw)
    monkeypatch.setattr(vi, "FUSED", False)
    plain = vi.minimax_value(*args, **kw)
    assert fused.iterations == plain.iterations > 10
    np.testing.assert_array_equal(fused.J, plain.J)
    np.testing.assert_array_equal(fused.T, plain.T)
    assert fused.converged == plain.converged


def test_the_term_is_w_n_times_the_larger_of_the_peak_and_the_value_at_the_end():
    """A grid of constant value c: rollouts whose peak distance is below c pay w N c; above it,
    their peak."""
    P, nx, ny = 36, 121, 31
    grid = ValueGrid(np.full((P, nx, ny), 0.7, dtype=np.float32), -10.0, -7.5, 0.5, P, 5.0, (0.0, 0.0),
                     LINE.waypoints.copy(), 1, 0.0, True)
    cfg = MPPIConfig(samples=5, horizon=4, control_dt=0.05, lambda_=1.0)
    cm = cost_from_config({"cost": "weights", "control_effort": 0.0, "path_distance": 1e-9,
                           "cost_to_go": {"weight": 2.0}}, V, R_LA, 1.0)
    m = MPPI(cfg, cm, LINE, V, R_LA, backend="array")
    m.value_grid = grid
    state, tgt = (10.0, 0.3, 0.0), TargetState(0, 15.0)
    noise = np.zeros((4, 5))
    noise[:, 1] = 30.0   # turns left, away from the line: the peak exceeds 0.7
    S, _ = m.rollout_costs(state, tgt, (0.0, 0.0), np.zeros(4), noise)
    m.value_grid = PEAK_ONLY
    Sp, _ = m.rollout_costs(state, tgt, (0.0, 0.0), np.zeros(4), noise)
    m.value_grid = None
    S0, _ = m.rollout_costs(state, tgt, (0.0, 0.0), np.zeros(4), noise)
    extra = S - S0
    assert extra[0] == pytest.approx(2.0 * 4 * 0.7, rel=1e-6)            # straight at 0.3 m: the value
    from mppi_guidance_ros.core.dynamics import rollout
    px, py, _ = rollout(10.0, 0.3, 0.0, noise[:, 1:2], 0.0, 0.0, V, 0.05)
    assert float(py.max()) > 0.7
    assert extra[1] == pytest.approx(2.0 * 4 * float(np.abs(py).max()), rel=1e-6)  # its peak
    # before a grid (PEAK_ONLY, J = 0): the peak alone, 0.3 m for the straight rollout
    assert (Sp - S0)[0] == pytest.approx(2.0 * 4 * 0.3, rel=1e-6)
    assert (Sp - S0)[1] == pytest.approx(extra[1], rel=1e-9)


def test_the_provider_hands_a_grid_out_after_its_delay_and_follows_the_wind():
    p = ValueProvider(FAST, V, A, R_LA, mode="lockstep")
    wp = LINE.waypoints
    # until the path's first grid is ready: the peak alone
    assert p.update(wp, (0.0, 0.0), 0.0) is PEAK_ONLY and p.status()[0] == "computing"
    assert "peak" in p.status()[1]
    # the estimate has held since t = 0: requested at 0.25 s, ready at 1.25 s
    assert p.update(wp, (0.0, 0.0), 0.25) is PEAK_ONLY and p.requests == 1
    assert p.update(wp, (0.0, 0.0), 1.2) is PEAK_ONLY
    g = p.update(wp, (0.0, 0.0), 1.25)
    assert g is not None and g.wind == (0.0, 0.0) and p.status()[0] == "ok"
    # a small change of the estimate asks for nothing; a large one, once it has held, does
    assert p.update(wp, (0.3, 0.0), 1.3) is g and p.requests == 1
    p.update(wp, (3.0, 0.0), 1.4)
    assert p.requests == 1                       # not held yet
    p.update(wp, (3.0, 0.0), 1.65)
    assert p.requests == 2 and p.update(wp, (3.0, 0.0), 2.0) is g   # the old grid until the new one
    g2 = p.update(wp, (3.0, 0.0), 2.7)
    assert g2 is not g and g2.wind == (3.0, 0.0)
    # another path: the old grid is not used for it (the peak alone until its own grid is ready)
    other = np.array([[0.0, 0.0], [0.0, 30.0]])
    assert p.update(other, (3.0, 0.0), 2.8) is PEAK_ONLY and p.requests == 3
    assert p.status()[0] == "computing"


def test_a_gusty_estimate_that_never_holds_still_gets_a_grid_after_four_settle_times():
    p = ValueProvider(FAST, V, A, R_LA, mode="lockstep")
    rng = np.random.default_rng(0)
    t = 0.0
    while p.requests == 0 and t < 5.0:
        w = (3.0 + 2.0 * rng.standard_normal(), 2.0 * rng.standard_normal())
        p.update(LINE.waypoints, w, t)
        t += 0.05
    assert p.requests == 1 and t <= 4 * FAST.settle + 0.11


def test_a_path_too_large_for_the_grid_is_refused_with_the_numbers_and_the_term_stays_off():
    big = CostToGoSettings(cell=0.5, heading_cell=10.0, margin=4.0, max_cells=10_000, delay=0.0)
    with pytest.raises(ConfigError, match="max_cells 10000"):
        value_grid(LINE, (0.0, 0.0), V, A, R_LA, big)
    p = ValueProvider(big, V, A, R_LA)
    assert p.update(LINE.waypoints, (0.0, 0.0), 1.0) is PEAK_ONLY    # not refused yet
    assert p.update(LINE.waypoints, (0.0, 0.0), 1.3) is None and p.requests == 1
    level, msg = p.status()
    assert level == "off" and "max_cells" in msg and "97 x 17 x 36" in msg
    # it does not ask again for the same path and wind
    p.update(LINE.waypoints, (0.0, 0.0), 2.0)
    p.update(LINE.waypoints, (0.0, 0.0), 3.0)
    assert p.requests == 1
    # another path (settings that let its grid through, after a delay): the peak alone while its own grid
    # is on the way -- the refusal was the other path's
    import dataclasses  # noqa: PLC0415

    p.settings = dataclasses.replace(big, max_cells=1_000_000, delay=1.0)
    small = np.array([[0.0, 0.0], [8.0, 0.0]])
    assert p.update(small, (0.0, 0.0), 3.1) is PEAK_ONLY and p.requests == 2 and p.status()[0] == "computing"
    assert p.update(small, (0.0, 0.0), 4.2) is not None and p.status()[0] == "ok"


@pytest.mark.parametrize("bad, field", [({"heading_cell": 7.0}, "heading_cell"), ({"cell": 0.0}, "cell"),
                                        ({"weight": -1.0}, "weight"), ({"max_cells": 12.5}, "max_cells"),
                                        ({"delay": float("nan")}, "delay"), ({"bogus": 1}, "bogus")])
def test_bad_settings_are_refused_naming_the_field(bad, field):
    with pytest.raises(ConfigError, match=f"cost.cost_to_go.*{field}|{field}.*cost.cost_to_go"):
        cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 1.0, **bad}}, V, R_LA, 1.0)


def test_cost_to_go_through_the_robust_preset_keeps_the_presets_other_terms():
    cm = cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0, "cell": 0.5}}, V, R_LA, 1.0)
    assert cm.cost_to_go == 3.0 and cm.cost_to_go_settings.cell == 0.5 and cm.progress == 2.0
    assert "cost_to_go" in cm.features() and cm.describe()["cost_to_go"]["weight"] == 3.0


def test_the_term_is_suspended_while_the_target_makes_no_progress_and_comes_back():
    st = CostToGoSettings(cell=0.5, heading_cell=10.0, margin=4.0, delay=0.0, stall_window=3.0, stall_rate=0.3,
                          stall_hold=5.0)
    p = ValueProvider(st, V, A, R_LA)
    wp, t, arc = LINE.waypoints, 0.0, 0.0
    while t < 2.0:                       # flying on at 5 m/s: the grid is in use
        g = p.update(wp, (0.0, 0.0), t, arc)
        t, arc = t + 0.05, arc + 0.25
    assert g is not None and p.stall.suspensions == 0
    hover_from = t
    while p.stall.suspensions == 0 and t < 10.0:   # the target waits
        g = p.update(wp, (0.0, 0.0), t, arc)
        t += 0.05
    # suspended once the last 3 s hold less than 0.9 m of progress (the 3 s before the hover had
    # 5 m/s, so it takes a little longer than the hover's first 3 s)
    assert g is None and p.stall.suspensions == 1 and hover_from + 2.0 < t < hover_from + 3.2
    # the path's grid is ready: its policy flies the first stall_policy (2) s of the hold, then MPPI without the term
    t_susp = t - 0.05
    assert p.status()[0] == "policy" and "0.3 m/s over 3 s" in p.status()[1] and p.stall.policy_flights == 1
    while t < t_susp + 4.9:               # moving again does not end the hold early
        assert p.update(wp, (0.0, 0.0), t, arc) is None
        a = p.policy((10.0, 0.0, 0.0), (0.0, 0.0), t)
        if t < t_susp + 1.99:
            assert a == 0.0 and p.status()[0] == "policy"   # on the line, heading along it: straight on
        elif t > t_susp + 2.01:
            assert a is None and p.status()[0] == "suspended" and "1 with the grid's policy" in p.status()[1]
        t, arc = t + 0.05, arc + 0.25
    t += 0.2
    assert p.update(wp, (0.0, 0.0), t, arc) is g or p.update(wp, (0.0, 0.0), t, arc) is not None
    assert p.status()[0] == "ok"


def test_a_clock_gap_or_a_reset_is_not_a_stall():
    """The real-time controller measures its iteration time at start with four commands on a count of control
    steps (now = 0, 0.05, ...) and then flies on the node's clock (now ~ 1.8e9 s). Read as 1.8e9 s without
    progress, that jump would suspend the term for the first 5 s of every real-time flight (the wind envelope's
    0.7 V crosswind: 6-10 m off where lockstep flies 2.1 m; CHANGELOG.md, 2026-12-18). A gap longer than the
    stall window starts the history again, and MPPI.reset restarts it; a real stall is still one."""
    st = CostToGoSettings(cell=0.5, heading_cell=10.0, margin=4.0, delay=0.0, stall_window=3.0, stall_rate=0.3,
                          stall_hold=5.0)
    wp = LINE.waypoints
    p = ValueProvider(st, V, A, R_LA)
    for t in (0.0, 0.05, 0.1):
        p.update(wp, (0.0, 0.0), t, 0.0)
    t0 = 1.8e9
    assert p.update(wp, (0.0, 0.0), t0, 0.0) is not None and p.stall.suspensions == 0
    t, arc = t0, 0.0
    while t < t0 + 2.9:            # flying on: no suspension
        assert p.update(wp, (0.0, 0.0), t, arc) is not None
        t, arc = t + 0.05, arc + 0.5
    while p.stall.suspensions == 0 and t < t0 + 10.0:   # then hovering: a stall
        p.update(wp, (0.0, 0.0), t, arc)
        t += 0.05
    assert p.stall.suspensions == 1 and p.term is None
    p.restart()                     # a reset ends the suspension and forgets the history
    assert p.update(wp, (0.0, 0.0), t, arc) is not None and p.stall.suspended_until is None
    # MPPI: the node's start-up measurement (MPPI.command without ``now``, then reset), then the node's clock
    cost = cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0, "delay": 0.0, "cell": 0.5,
                                                              "margin": 4.0}}, V, R_LA, 1.0)
    m = MPPI(MPPIConfig(samples=64, horizon=10, lambda_=1.0), cost, LINE, V, R_LA)
    for _ in range(4):
        m.reset()
        m.command((0.0, 0.0, 0.0), TargetState(0, 0.0))
    m.reset()
    for k in range(3):
        m.command((0.5 * k, 0.0, 0.0), TargetState(0, 5.0 + 0.5 * k), now=t0 + 0.05 * k)
    assert m.cost_to_go.stall.suspensions == 0 and m.cost_to_go.term is not None


def test_the_grids_policy_turns_back_towards_the_path_and_flies_straight_on_it(line_grid):
    """ValueGrid.policy (REP 103: a positive lateral acceleration turns left, CCW): on the line heading
    along it, straight on; left of it (y > 0), heading along it, a right turn; right of it, a left turn;
    heading back along it, nothing (see below). Its commands are the value iteration's controls."""
    g = line_grid
    assert g.policy(10.0, 0.0, 0.0, (0.0, 0.0), V, A) == 0.0
    assert g.policy(10.0, 2.0, 0.0, (0.0, 0.0), V, A) < 0.0
    assert g.policy(10.0, -2.0, 0.0, (0.0, 0.0), V, A) > 0.0
    # heading back along it: a turn-around sweeps two turning radii (6.7 m) across, beyond this grid's 4-m
    # margin, so no flight from there stays inside it: the grid knows nothing (the cap) and gives no command
    assert g.policy(10.0, 0.0, math.pi, (0.0, 0.0), V, A) is None
    for y, psi in ((1.0, 0.5), (-1.5, -0.5), (0.3, 1.0)):
        assert g.policy(12.0, y, psi, (0.0, 0.0), V, A) in (-A, -A / 2, 0.0, A / 2, A)
    # flown from 1 m off the line at 30 deg away from it, the policy comes back and stays within a cell
    from mppi_guidance_ros.core.dynamics import step  # noqa: PLC0415

    x, y, psi, ys = 5.0, 1.0, math.radians(30.0), []
    while x < 30.0:
        a = g.policy(x, y, psi, (0.0, 0.0), V, A)
        x, y, psi = (float(v) for v in step(x, y, psi, a, 0.0, 0.0, V, 0.05))
        ys.append(y)
    r = V * V / A
    assert max(ys) < 1.0 + r * (1 - math.cos(math.radians(30.0))) + 0.05 and max(abs(v) for v in ys[-10:]) < FAST.cell
    # where every step leaves the grid (or reaches only capped values) it knows nothing
    assert g.policy(10.0, 3.9, math.pi / 2, (0.0, 0.0), V, A) is None
    assert g.policy(100.0, 0.0, 0.0, (0.0, 0.0), V, A) is None


def test_the_policy_flies_only_with_the_paths_grid_and_never_with_stall_policy_zero():
    """Before the path's first grid (the peak alone) a stall suspends the term without a policy; with
    stall_policy 0 a stall with the grid ready does too; stall_policy above stall_hold is refused."""
    base = dict(cell=0.5, heading_cell=10.0, margin=4.0, stall_window=3.0, stall_rate=0.3, stall_hold=5.0)
    for st in (CostToGoSettings(delay=20.0, **base), CostToGoSettings(delay=0.0, stall_policy=0.0, **base)):
        p = ValueProvider(st, V, A, R_LA)
        t = 0.0
        while p.stall.suspensions == 0 and t < 10.0:
            p.update(LINE.waypoints, (0.0, 0.0), t, 0.0)
            t += 0.05
        assert p.stall.suspensions == 1 and p.stall.policy_flights == 0 and p.status()[0] == "suspended"
        assert p.policy((10.0, 2.0, 0.0), (0.0, 0.0), t) is None
    with pytest.raises(ConfigError, match=r"cost_to_go.stall_policy: must be <= stall_hold \(3.0 s.*got 4"):
        CostToGoSettings.from_dict({"stall_policy": 4, "stall_hold": 3}, "cost_to_go")
    with pytest.raises(ConfigError, match=r"cost_to_go.stall_policy: 6.0 is outside \[0, 5\] s"):
        CostToGoSettings.from_dict({"stall_policy": 6}, "cost_to_go")
    with pytest.raises(ConfigError, match="cost_to_go.stall_policy"):
        CostToGoSettings.from_dict({"stall_policy": -1}, "cost_to_go")


def test_mppi_commands_the_grids_policy_while_it_flies():
    cm = cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0, "cell": 0.5, "heading_cell": 10.0,
                                                            "margin": 4.0, "delay": 0.0}}, V, R_LA, 1.0)
    m = MPPI(MPPIConfig(samples=64, horizon=10, lambda_=1.0), cm, LINE, V, R_LA, backend="array")
    state = (10.0, 2.0, 0.0)

    def command(now):   # the target moves on at 5 m/s: no stall of its own
        return m.command(state, TargetState(0, 10.0 + 5.0 * now), (0.0, 0.0), now=now)

    command(0.0)
    res = command(0.3)   # the estimate has held for settle (0.25 s): the grid is ready
    assert res.override is None and isinstance(m.value_grid, ValueGrid)
    m.cost_to_go.stall.start_policy(0.5)            # as a stall at t = 0.5 s would: (0.5, 2.5) s
    res = command(1.0)
    assert res.override == "cost_to_go policy" and res.accel == m.cost_to_go.grid.policy(*state, (0.0, 0.0), V, A)
    assert res.accel < 0.0                          # left of the line: turn right
    assert command(3.0).override is None and m.cost_to_go.stall.policy_flights == 1   # over; no stall of its own


def test_the_stalled_corner_completes_with_the_grids_policy():
    """The wind envelope's trapezoid at 0.9 V towards 180 deg, seed 3 (the study's MPPI robust, jit):
    without the policy it holds into the wind at the last corner until the study's watchdog ends it;
    with it (the shipped stall_policy, 2 s) one policy flight turns it round and it completes (1.80 m off at
    worst, 35.9 s; NPFG 3.32 m, 31.3 s). Without the policy seeds 3 and 14 of 0-15 stall there, and seeds 4, 7, 8
    and 15 complete 5 m off."""
    import os  # noqa: PLC0415
    import sys  # noqa: PLC0415

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import wind_envelope as we  # noqa: PLC0415

    scn = we.case_scenario(we.find_case("trapezoid", 0.9, 180), ["mppi_robust"])
    run = scn.runs[0]
    assert run.cost.cost_to_go_settings.stall_policy == 2.0
    out = {policy: we.fly(scn, we.with_cost_to_go(run, stall_policy=policy), seed=3)[0] for policy in (2.0, 0.0)}
    assert out[2.0].completed and out[2.0].cost_to_go["policy_flights"] == 1 and out[2.0].max_cross_track_error < 2.0
    assert not out[0.0].completed and out[0.0].cost_to_go["policy_flights"] == 0


def test_the_peak_alone_is_suspended_too_when_the_target_waits():
    """Before the path's first grid (a 20-s delay here) the term is the peak alone; a target that
    does not move for the stall window switches it off like a grid."""
    st = CostToGoSettings(cell=0.5, heading_cell=10.0, margin=4.0, delay=20.0, stall_window=3.0, stall_rate=0.3,
                          stall_hold=5.0)
    p = ValueProvider(st, V, A, R_LA)
    t, terms = 0.0, []
    while t < 4.0:
        terms.append((t, p.update(LINE.waypoints, (0.0, 0.0), t, 0.0)))
        t += 0.05
    assert all(g is PEAK_ONLY for tt, g in terms if tt < 2.9)
    assert terms[-1][1] is None and p.stall.suspensions == 1 and p.status()[0] == "suspended"


def test_the_runner_reports_what_the_provider_did():
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415

    scn = load_scenario("trapezoid_strong_wind", "fast")
    run = scn.run("mppi_robust")
    assert run.cost.cost_to_go > 0   # the strong-wind demo flies it
    res = run_closed_loop(scn, run, device="cpu", backend="array", keep_predictions=0)
    rep = res.cost_to_go
    assert res.completed and rep["requests"] >= 1 and len(rep["seconds"]) == len(rep["iterations"]) >= 1
    assert all(0.0 < t < 60.0 for t in rep["seconds"]) and isinstance(rep["suspensions"], int)


def test_the_batched_campaign_engines_fly_the_term():
    from mppi_guidance_ros.core.campaign.planner import run_solvers  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.spec import parse_campaign  # noqa: PLC0415

    spec = parse_campaign({"scenario": "trapezoid_strong_wind", "flights": 1, "master_seed": 1, "duration": 1.0,
                           "runs": ["mppi_wind_track", "mppi_robust"], "baseline": "mppi_wind_track"})
    assert spec.runs[1].cost.cost_to_go
    for solver in ("cpu", "cuda"):
        assert run_solvers(spec, solver, solver) == ({"mppi_wind_track": solver, "mppi_robust": solver}, {})
        assert run_solvers(spec, "auto", solver)[0] == {"mppi_wind_track": solver, "mppi_robust": solver}


def test_auto_on_cuda_flies_the_term_in_the_kernel():
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

    ok, why = cuda_status()
    if not ok:
        pytest.skip(f"needs CUDA: {why}")
    cm = cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0}}, V, R_LA, 1.0)
    m = MPPI(MPPIConfig(samples=256, horizon=20, lambda_=1.0), cm, LINE, V, R_LA, device="cuda", backend="auto")
    assert (m.backend, m.device) == ("kernel", "cuda") and m.fallback_reason is None
    plain = MPPI(MPPIConfig(samples=256, horizon=20, lambda_=1.0), cost_from_config("wind_track", V, R_LA, 1.0), LINE, V,
                 R_LA, device="cuda", backend="auto")
    assert plain.backend == "kernel" and plain.fallback_reason is None


def test_the_worker_computes_the_grid_out_of_process_and_close_stops_it():
    import time  # noqa: PLC0415

    p = ValueProvider(FAST, V, A, R_LA, mode="worker")
    try:
        procs = [p._worker.process]
        assert procs[0].pid and procs[0].poll() is None
        t0, t, g = time.monotonic(), 0.0, None
        while (g is None or g is PEAK_ONLY) and time.monotonic() - t0 < 30.0:
            g = p.update(LINE.waypoints, (1.0, 0.0), t)   # the caller's clock: it never waits
            t += 0.05
            time.sleep(0.02)
        assert g is not None and g is not PEAK_ONLY and g.wind == (1.0, 0.0) and p.status()[0] == "ok"
        ref = value_grid(LINE, (1.0, 0.0), V, A, R_LA, FAST)
        np.testing.assert_array_equal(g.J, ref.J)
    finally:
        p.close()
    # Whether the process is gone, from the OS (close() has joined it: it is reaped, not a zombie).
    def gone(pid):
        try:
            with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
                return fh.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
        except (FileNotFoundError, ProcessLookupError):   # reaped (also between the open and the read)
            return True

    deadline = time.monotonic() + 5.0
    while not all(gone(pr.pid) for pr in procs) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert all(gone(pr.pid) for pr in procs)


def test_the_grid_worker_reports_a_failing_job_and_a_dead_worker_as_errors_and_stops_a_busy_one():
    import os  # noqa: PLC0415
    import time  # noqa: PLC0415

    from mppi_guidance_ros.core.value_worker import GridWorker  # noqa: PLC0415

    def wait(w):
        t0 = time.monotonic()
        while not w.done():
            assert time.monotonic() - t0 < 30.0, "the job never finished"
            time.sleep(0.01)

    w = GridWorker()
    try:
        # its own session: a Ctrl-C, or a SIGINT to the node's process group, does not reach it
        assert os.getsid(w.process.pid) == w.process.pid != os.getsid(0)
        assert w.wait_ready(30.0)
        w.submit(math.hypot, 3.0, 4.0)
        wait(w)
        assert w.result() == 5.0
        w.submit(math.sqrt, -1.0)            # a job that raises: the worker says so and lives on
        wait(w)
        with pytest.raises(ConfigError, match="worker failed .*ValueError: math domain error"):
            w.result()
        w.submit(math.hypot, 6.0, 8.0)
        wait(w)
        assert w.result() == 10.0
        w.submit(os._exit, 3)                 # the worker dies mid-job
        wait(w)
        with pytest.raises(ConfigError, match=r"worker process exited \(code 3\)"):
            w.result()
    finally:
        w.close()
    w = GridWorker()
    w.submit(time.sleep, 60.0)                # close() does not wait for a job
    t0 = time.monotonic()
    w.close()
    assert time.monotonic() - t0 < 15.0 and w.process.returncode is not None


def test_a_process_that_exits_with_a_worker_running_prints_no_traceback():
    """A node's process ends (after close(), or without it) while its worker computes a grid: nothing is
    printed, and the worker does not outlive it (the ProcessPoolExecutor this replaced printed
    ``OSError: Bad file descriptor`` from its exit hook in a fresh-clone CI run)."""
    import os  # noqa: PLC0415
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415
    import time  # noqa: PLC0415

    code = (
        "import sys, time\n"
        "from mppi_guidance_ros.core.cost_to_go import CostToGoSettings\n"
        "from mppi_guidance_ros.core.value_provider import ValueProvider\n"
        "from mppi_guidance_ros.core.path import Path\n"
        "p = ValueProvider(CostToGoSettings(), 15.0, 9.81, 3.0, mode='worker')\n"
        "p._worker.wait_ready(30.0)\n"
        "p.update(Path([[0, 0], [60, 0], [60, 40]]).waypoints, (1.0, 0.0), 0.0)\n"
        "print(p._worker.process.pid, flush=True)\n"
        "if sys.argv[1] == 'close':\n"
        "    p.close()\n"
    )
    for how in ("close", "exit"):
        r = subprocess.run([sys.executable, "-c", code, how], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and r.stderr == "", (how, r.stderr)
        pid = int(r.stdout.split()[0])
        deadline = time.monotonic() + 5.0
        while os.path.exists(f"/proc/{pid}") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not os.path.exists(f"/proc/{pid}"), (how, "the worker outlived its parent")


def test_a_number_overriding_a_robust_term_is_its_weight_and_keeps_the_presets_reference():
    a = cost_from_config({"cost": "wind_track", "progress": 1.0}, V, R_LA, 1.0)
    b = cost_from_config({"cost": "wind_track", "progress": {"weight": 1.0}}, V, R_LA, 1.0)
    assert (a.progress, a.progress_reference) == (b.progress, b.progress_reference) == (1.0, "target")
    h = cost_from_config({"cost": "wind_track", "heading_error": 2.0}, V, R_LA, 1.0)
    assert (h.heading_error, h.heading_reference, h.heading_form) == (2.0, "track", "abs")
