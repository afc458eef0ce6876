"""The cost-to-go grids' lookups and policies for many flights at once (core/cost_to_go.py: lookup_grids,
grid_policies; core/array_engine.py: peak_to_go with one grid per flight) equal the per-grid ones bit for bit."""

import copy
import math

import numpy as np
import pytest

from mppi_guidance_ros.core import array_engine as ae
from mppi_guidance_ros.core.cost_to_go import (PEAK_ONLY, CostToGoSettings, grid_policies, lookup_grids,
                                               value_grid)
from mppi_guidance_ros.core.path import Path
from test_flight_steps_quiet import _cases   # (random missions of the shipped MPPI at small sizes)

V, A, R_LA = 10.0, 30.0, 5.0
COARSE = CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0, distance_weight=0.02)
PATHS = ([[0.0, 0.0], [40.0, 0.0]], [[0.0, 0.0], [20.0, 0.0], [20.0, 25.0]],
         [[-10.0, 5.0], [15.0, -5.0], [30.0, 20.0], [0.0, 30.0]])
WINDS = ((0.0, 0.0), (4.0, -2.0), (-6.0, 3.0))


@pytest.fixture(scope="module")
def grids():
    gs = [value_grid(Path(p), w, V, A, R_LA, COARSE) for p, w in zip(PATHS, WINDS)]
    assert len({g.shape for g in gs}) == 3   # three shapes and origins
    twin = copy.copy(gs[1])                  # a shallow copy shares the grid's array (the memo's copies)
    return [gs[0], gs[1], gs[2], twin, gs[0]]


def _states(rng, g, n):
    """States over the grid and a margin past it (outside: the cap), headings beyond [0, 2 pi) too."""
    P, nx, ny = g.shape
    x = g.x0 + rng.uniform(-3.0, (nx - 1) * g.cell + 3.0, n)
    y = g.y0 + rng.uniform(-3.0, (ny - 1) * g.cell + 3.0, n)
    psi = rng.uniform(-3 * math.pi, 3 * math.pi, n)
    x[:3], y[:3] = g.x0, g.y0                                   # on the grid's edges
    x[3], y[3] = g.x0 + (nx - 1) * g.cell, g.y0 + (ny - 1) * g.cell
    psi[4:6] = (0.0, 2 * math.pi)
    return x, y, psi


def test_lookup_grids_rows_equal_each_grids_lookup_bit_for_bit(grids):
    rng = np.random.default_rng(3)
    k = 257
    pts = [_states(rng, g, k) for g in grids]
    px, py, psi = (np.stack([p[i] for p in pts]) for i in range(3))
    got = lookup_grids(grids, px, py, psi)
    assert got.shape == (len(grids), k)
    for f, g in enumerate(grids):
        want = g.lookup(px[f], py[f], psi[f])
        assert np.array_equal(got[f], want)
    assert (got == np.array([g.cap for g in grids])[:, None]).any()   # some states off the grids
    assert (got != np.array([g.cap for g in grids])[:, None]).mean() > 0.2   # and many on them


def test_grid_policies_equal_each_grids_policy(grids):
    rng = np.random.default_rng(5)
    n = 60
    gs = [grids[i % len(grids)] for i in range(n)]
    state = np.empty((n, 3))
    for f, g in enumerate(gs):
        x, y, psi = _states(rng, g, 8)
        state[f] = x[6], y[6], psi[6]
    state[0] = (-500.0, -500.0, 0.0)   # far off: no policy
    wind = rng.uniform(-7.0, 7.0, (n, 2))
    got = grid_policies(gs, state, wind, V, A)
    want = [g.policy(state[f, 0], state[f, 1], state[f, 2], wind[f], V, A) for f, g in enumerate(gs)]
    assert got == want
    assert got[0] is None and sum(a is not None for a in got) >= 15
    assert len({a for a in got if a is not None}) >= 3   # several of the controls
    assert grid_policies([], np.zeros((0, 3)), np.zeros((0, 2)), V, A) == []


def test_peak_to_go_with_a_grid_per_flight_equals_each_flight_alone(grids):
    rng = np.random.default_rng(11)
    path = Path(PATHS[2])
    per = [grids[0], None, grids[2], PEAK_ONLY, grids[3], grids[4]]
    k, n = 33, 7
    pa = path.arrays(np, np.float64)
    px = rng.uniform(-15.0, 45.0, (n, len(per) * k))
    py = rng.uniform(-15.0, 40.0, (n, len(per) * k))
    psi = rng.uniform(-math.pi, 3 * math.pi, (n, len(per) * k))
    done = np.zeros((n, len(per) * k), dtype=bool)
    done[4, ::5] = True
    got = ae.peak_to_go(pa, (1.0, -2.0), px, py, psi, done, 2, per)
    for f, g in enumerate(per):
        sl = slice(f * k, (f + 1) * k)
        if g is None:
            assert np.array_equal(got[sl], np.zeros(k))
            continue
        want = ae.peak_to_go(pa, (1.0, -2.0), px[:, sl], py[:, sl], psi[:, sl], done[:, sl], 2, g)
        assert np.array_equal(got[sl], want)
    assert not np.array_equal(got[:k], ae.rollout_peak(pa, (1.0, -2.0), px[:, :k], py[:, :k], done[:, :k], 2))


@pytest.mark.parametrize("k", [7, 64, 1000, 4096])
def test_the_update_and_the_ess_of_all_flights_equal_each_flights_alone(k):
    rng = np.random.default_rng(k)
    a, n = 9, 6
    U = rng.standard_normal((a, n))
    du = rng.standard_normal((n, a, k))
    S = rng.standard_normal((a, k)) * rng.uniform(1.0, 1e3, (a, 1))
    S[0, :] = S[0, 0]                          # equal costs: uniform weights
    lam = rng.uniform(0.05, 20.0, (a, 1))
    for lm in (lam, 0.7):
        got_u, got_w = ae.update(U, du, S, lm)
        got_ess = ae.effective_sample_sizes(got_w)
        for f in range(a):
            w = ae.weights(S[f], ae._of_flight(lm, f))
            assert np.array_equal(got_w[f], w)
            assert np.array_equal(got_u[f], U[f] + du[:, f, :] @ w)
            assert got_ess[f] == ae.effective_sample_size(w)
        assert got_ess[0] == pytest.approx(k)
    got_u, got_w = ae.update(U, du, np.asfortranarray(S), lam)   # another layout of the costs: the same numbers
    assert np.array_equal(got_w, ae.update(U, du, S, lam)[1])


def _finish_flight_by_flight(self, idx, accel, state, wind, a0, now=None):
    """FlightSteps.finish with each flight's ValueProvider.policy, one flight at a time."""
    accel = np.array(accel, dtype=float)
    if self.providers is not None:
        idx = np.asarray(idx, dtype=np.int64)
        span = self.held.span
        for j in np.flatnonzero(span[idx]):
            f = int(idx[j])
            p = self.providers[f]
            a = p.policy(state[j], wind[j], self.now(j, f, now))
            span[f] = p.stall.policy_span is not None
            if a is not None:
                accel[j] = a
    return self.move_on(idx, accel, a0)


def test_a_batch_flies_the_grids_policies_as_each_flights_provider_does(monkeypatch):
    from mppi_guidance_ros.core import mppi_steps
    from mppi_guidance_ros.core.campaign import engine

    cases = _cases(flights=4, stall_rate=2.0)   # coarse grids, a stall detector that fires often
    flown = []
    orig = mppi_steps.grid_policies

    def counted(*a, **kw):
        out = orig(*a, **kw)
        flown.extend(x for x in out if x is not None)
        return out

    monkeypatch.setattr(mppi_steps, "grid_policies", counted)
    batched = engine.fly_batch(cases)
    monkeypatch.setattr(mppi_steps.FlightSteps, "finish", _finish_flight_by_flight)
    alone = engine.fly_batch(cases)
    assert batched == alone
    assert len(flown) > 20 and len(set(flown)) >= 2   # the policies flew, several of their controls
