"""The batched solvers' per-step rules as arrays (core/mppi_steps.py FlightSteps, core/value_provider.py ProviderBatch,
core/stall_policy.py ProgressLog): the warm-up rule over flights equals the rule flight by flight, at the tolerance
too; a stall detector whose progress lives in a shared log equals one with its own list; the log's array step equals
the detector's own; and a batch whose quiet steps skip ValueProvider.update flies exactly as one that runs every
update (random missions with the cost-to-go term, its grids, windows, stalls and policy flights)."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from mppi_guidance_ros.core import value_provider
from mppi_guidance_ros.core.campaign import engine
from mppi_guidance_ros.core.campaign.planner import plan
from mppi_guidance_ros.core.campaign.spec import load_campaign
from mppi_guidance_ros.core.cost_to_go import CostToGoSettings
from mppi_guidance_ros.core.mppi_steps import WarmUpRule, WarmUpRules
from mppi_guidance_ros.core.stall_policy import ProgressLog, StallPolicy


def _scalar_rule(state, steps, w, rewarm):
    """The warm-up rule of one flight as it was written for one flight (math.hypot)."""
    w = (float(w[0]), float(w[1]))
    if state["wind"] is None and steps > 0:
        state["wind"] = w
    if steps == 0:
        warm = True
    elif rewarm > 0 and math.hypot(w[0] - state["wind"][0], w[1] - state["wind"][1]) > rewarm:
        warm = True
        state["rewarms"] += 1
    else:
        warm = False
    if warm:
        state["wind"] = w
    return warm


@pytest.mark.parametrize("rewarm", [0.0, 0.5])
def test_the_warm_up_rule_over_flights_is_the_rule_of_each_flight_at_its_tolerance_too(rewarm):
    rng = np.random.default_rng(3)
    n = 7
    rules, one = WarmUpRules(n), [WarmUpRule() for _ in range(n)]
    ref = [{"wind": None, "rewarms": 0} for _ in range(n)]
    steps = np.zeros(n, dtype=np.int64)
    steps[2] = 5   # handed over: no warm-up wind yet
    for k in range(300):
        idx = np.sort(rng.choice(n, size=rng.integers(1, n + 1), replace=False))
        w = rng.normal(0.0, 0.4, (idx.size, 2))
        if k % 5 == 0:   # exactly rewarm_wind (0.3, 0.4 -> 0.5) from the last warm-up, and a hair beyond
            for j, f in enumerate(idx):
                base = ref[f]["wind"] or (0.0, 0.0)
                w[j] = (base[0] + 0.3, base[1] + 0.4 + (1e-17 if j % 2 else 0.0))
        if k == 150:
            rules.reset(idx[:1])
            one[idx[0]].reset()
            ref[idx[0]] = {"wind": None, "rewarms": 0}
            steps[idx[0]] = 0
        got = rules.decide(idx, steps[idx], w, rewarm)
        for j, f in enumerate(idx):
            want = _scalar_rule(ref[f], int(steps[f]), w[j], rewarm)
            assert bool(got[j]) == want == one[f].decide(int(steps[f]), w[j], rewarm), (k, f)
            assert one[f].wind == ref[f]["wind"] and one[f].rewarms == ref[f]["rewarms"]
        steps[idx] += 1
    assert [r["rewarms"] for r in ref] == list(rules.rewarms)
    assert rewarm == 0 or sum(r["rewarms"] for r in ref) > 10


def _sequence(rng, n=400, dt=0.05):
    """(now, arc) of a target that advances, stalls, goes back and whose clock jumps."""
    t, a, out = 0.0, 0.0, []
    for k in range(n):
        r = rng.random()
        t += dt if r > 0.02 else (-0.3 if r > 0.01 else 5.0)
        a += (rng.choice([0.0, 0.0, 0.01]) if (k // 80) % 2 else 0.5) if rng.random() > 0.01 else -1.0
        out.append((t, a))
    return out


def test_a_stall_detector_keeps_the_same_history_in_a_shared_log_as_in_its_own_list():
    st = CostToGoSettings()
    rng = np.random.default_rng(1)
    log = ProgressLog(3, capacity=4)   # small: the log grows on the way
    total = 0
    for f in range(3):
        own, shared = StallPolicy(st), StallPolicy(st, log.row(f))
        for k, (t, a) in enumerate(_sequence(rng)):
            g = k % 7 != 0
            assert own.suspended(t, a, g) == shared.suspended(t, a, g), (f, k)
            assert list(own._progress) == list(shared._progress)
            assert (own.suspended_until, own.policy_span, own.suspensions) == \
                (shared.suspended_until, shared.policy_span, shared.suspensions)
            if k == 200:
                own.restart()
                shared.restart()
            if k == 300:
                own.forget_progress()
                shared.forget_progress()
        total += own.suspensions
    assert total >= 3


def test_the_logs_array_step_is_the_detectors_own_where_it_changes_nothing_else():
    st = CostToGoSettings()
    rng = np.random.default_rng(2)
    n = 5
    seqs = [_sequence(rng) for _ in range(n)]
    log = ProgressLog(n, capacity=2)
    own = [StallPolicy(st) for _ in range(n)]
    shared = [StallPolicy(st, log.row(f)) for f in range(n)]
    used = 0
    for k in range(len(seqs[0])):
        rows = np.flatnonzero(np.array([s.suspended_until is None for s in shared]))
        now = np.array([seqs[f][k][0] for f in rows])
        arc = np.array([seqs[f][k][1] for f in rows])
        ok = log.record(rows, now, arc, st.stall_window, st.stall_rate)
        done = set(rows[ok].tolist())
        used += len(done)
        for f in range(n):
            t, a = seqs[f][k]
            want = own[f].suspended(t, a, True)
            if f in done:   # recorded by the log: no stall, the same history
                assert not want and own[f].suspended_until is None
            else:
                assert shared[f].suspended(t, a, True) == want
            assert list(own[f]._progress) == list(shared[f]._progress), (k, f)
            assert own[f].suspended_until == shared[f].suspended_until
    assert used > n * len(seqs[0]) // 2


def _cases(flights=6, duration=12.0, stall_rate=None):
    spec = load_campaign("missions", preset="fast", flights=flights)
    out, cost = [], None
    for c in plan(spec):
        if c.run.name != "mppi_shipped":
            continue
        if cost is None:
            st = replace(c.run.cost.cost_to_go_settings, cell=2.0, heading_cell=30.0, delay=0.3,
                         **({} if stall_rate is None else {"stall_rate": stall_rate}))
            cost = replace(c.run.cost, cost_to_go_settings=st)
        mp = replace(c.run.mppi, samples=16, horizon=5, control_dt=0.02).validated("mppi")
        out.append(replace(c, run=replace(c.run, mppi=mp, cost=cost),
                           scenario=replace(c.scenario, duration=min(c.scenario.duration, duration))))
    return out


def _fly(cases, quiet: bool, monkeypatch, seen=None):
    orig = value_provider.ProviderBatch.quiet

    def q(self, rows, *a):
        v = orig(self, rows, *a) if quiet else np.zeros(len(rows), dtype=bool)
        if seen is not None:
            seen.append((int(v.sum()), len(rows)))
        return v

    monkeypatch.setattr(value_provider.ProviderBatch, "quiet", q)
    try:
        return engine.fly_batch(cases)
    finally:
        monkeypatch.setattr(value_provider.ProviderBatch, "quiet", orig)


@pytest.mark.parametrize("stall_rate", [None, 2.0])
def test_a_batch_that_skips_its_quiet_updates_flies_as_one_that_runs_them_all(monkeypatch, stall_rate):
    cases = _cases(stall_rate=stall_rate)
    seen = []
    fast = _fly(cases, True, monkeypatch, seen)
    full = _fly(cases, False, monkeypatch)
    assert fast == full
    quiet, steps = map(sum, zip(*seen))
    assert quiet > 0.8 * steps, (quiet, steps)


def test_the_batch_notes_each_flights_term_and_where_the_grids_policy_flies(monkeypatch):
    cases = _cases(flights=4, stall_rate=2.0)
    seen = {}
    orig = engine.CpuBatchedMPPI.close

    def close(self):
        h = self.steps.held
        seen["terms"] = [p.term for p in self.steps.providers] == list(h.term)
        seen["span"] = [p.stall.policy_span is not None for p in self.steps.providers] == list(h.span)
        seen["flights"] = sum(p.stall.policy_flights for p in self.steps.providers)
        seen["gen"] = int(h.gen.min())
        orig(self)

    monkeypatch.setattr(engine.CpuBatchedMPPI, "close", close)
    engine.fly_batch(cases)
    assert seen["terms"] and seen["span"] and seen["gen"] >= 2
    assert seen["flights"] > 0


if os.environ.get("MPPI_QUIET_SOAK"):   # a longer comparison, more flights (not in the default run)
    def test_soak_quiet_equals_full(monkeypatch):
        cases = _cases(flights=40, duration=40.0)
        assert _fly(cases, True, monkeypatch) == _fly(cases, False, monkeypatch)


class _NumpyAsCupy:
    """What GridPool asks of CuPy, on NumPy (the pool's host logic on a machine without a GPU)."""

    float32 = np.float32

    @staticmethod
    def zeros(n, dtype=None):
        return np.zeros(n, dtype=dtype)

    @staticmethod
    def asarray(a):
        return np.asarray(a)


class _Stream:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def test_the_cuda_solvers_grid_descriptors_are_written_where_a_term_changed_and_equal_writing_them_all():
    from types import SimpleNamespace

    from mppi_guidance_ros.core.campaign import batched_cuda as bc
    from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, ValueGrid
    from mppi_guidance_ros.core.value_provider import ProviderBatch

    rng = np.random.default_rng(5)
    F = 12

    def grid(i):
        P, nx, ny = 8, 3 + i % 4, 4 + i % 3
        return ValueGrid(np.full((P, nx, ny), float(i), dtype=np.float32), float(i), -float(i), 0.5 + i, P,
                         6.0, (0.0, 0.0), np.zeros((2, 2)), 1, 0.0, True)

    def solver():
        s = bc.CudaBatchedMPPI.__new__(bc.CudaBatchedMPPI)
        s.cost = SimpleNamespace(cost_to_go=3.0)
        s._fg_host = np.zeros(F, bc.FGRID_DTYPE)
        s._fg_gen, s._fg_idx, s._fg_held = np.full(F, -1, dtype=np.int64), None, None
        s._pool = bc.GridPool(_NumpyAsCupy, _Stream())
        return s

    held = ProviderBatch(F, CostToGoSettings())
    fast, ref = solver(), solver()
    fast.steps = ref.steps = SimpleNamespace(held=held)
    pool = [None, PEAK_ONLY] + [grid(i) for i in range(40)]
    terms = [None] * F
    idx = np.arange(F)
    for k in range(300):
        for f in rng.choice(F, size=rng.integers(0, 4), replace=False):
            t = pool[rng.integers(len(pool))] if rng.random() < 0.7 else pool[2 + (k % 40)]
            if t is not terms[f]:
                held.gen[f] += 1
            terms[f] = t
        if k % 50 == 49 and idx.size > 2:
            idx = np.sort(rng.choice(idx, size=idx.size - 1, replace=False))   # a flight completed
        grids = [terms[f] for f in idx]
        fast._write_grids(idx, grids)
        ref._fg_gen[:] = -2   # the reference writes every descriptor every step
        ref._write_grids(idx, grids)
        for f, g in zip(idx, grids):
            a, b = fast._fg_host[f], ref._fg_host[f]
            assert a.tolist()[:8] == b.tolist()[:8]
            if g is not None and g is not PEAK_ONLY:   # the offsets of the same values in each pool
                assert fast._pool.buffer[a["off"]] == g.J.flat[0] == ref._pool.buffer[b["off"]]
    assert fast._pool.compactions > 0


def test_grid_descriptors_of_flights_outside_a_batch_stay_valid_when_the_pool_compacts():
    """A real-time fleet's batch holds the vehicles whose poses came: a vehicle left out of a batch in which the pool
    compacted still reads its own grid when it comes back (its values, whole, inside the pool), never a moved
    offset (another vehicle's grid, or past the buffer's end: an illegal address on the device)."""
    from types import SimpleNamespace

    from mppi_guidance_ros.core.campaign import batched_cuda as bc
    from mppi_guidance_ros.core.cost_to_go import ValueGrid
    from mppi_guidance_ros.core.value_provider import ProviderBatch

    rng = np.random.default_rng(11)
    F = 8

    def grid(i):
        P, nx, ny = 4, 3 + i % 5, 5 + i % 4
        return ValueGrid(np.arange(P * nx * ny, dtype=np.float32).reshape(P, nx, ny) + 1000.0 * i, float(i),
                         -float(i), 0.5 + i, P, 6.0, (0.0, 0.0), np.zeros((2, 2)), 1, 0.0, True)

    s = bc.CudaBatchedMPPI.__new__(bc.CudaBatchedMPPI)
    s.cost = SimpleNamespace(cost_to_go=3.0)
    s._fg_host = np.zeros(F, bc.FGRID_DTYPE)
    s._fg_gen, s._fg_idx, s._fg_held = np.full(F, -1, dtype=np.int64), None, None
    s._pool = bc.GridPool(_NumpyAsCupy, _Stream())
    held = ProviderBatch(F, CostToGoSettings())
    s.steps = SimpleNamespace(held=held)
    terms = [grid(f) for f in range(F)]
    n_grids = F
    for k in range(400):
        for f in rng.choice(F, size=rng.integers(0, 3), replace=False):   # new windows of some vehicles
            terms[f] = grid(n_grids)
            n_grids += 1
            held.gen[f] += 1
        idx = np.sort(rng.choice(F, size=rng.integers(1, F + 1), replace=False))   # the vehicles whose poses came
        grids = [terms[f] for f in idx]
        s._write_grids(idx, grids)
        for f, g in zip(idx, grids):
            d = s._fg_host[f]
            n = g.J.size
            assert (d["g_P"], d["g_nx"], d["g_ny"]) == g.shape
            assert d["off"] + n <= s._pool.used <= s._pool.buffer.size, (k, f)
            np.testing.assert_array_equal(s._pool.buffer[d["off"]:d["off"] + n], g.flat(np, np.float32))
    assert s._pool.compactions > 3
