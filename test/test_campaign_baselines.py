"""The guidance laws of the batched campaign engine (core/campaign/baselines.py): pursuit, L1 and NPFG.

The batched laws command what the scalar controllers (core/pursuit.py, core/l1_guidance.py, core/npfg.py)
command for the same pose, target and wind, to 2e-13 m/s^2 (a few ulps of the 30 m/s^2 limit: NumPy's
``arctan2`` / ``hypot`` against ``math``'s), over every branch of the laws; flight i of ``fly_batch`` flies
the commands of ``run_closed_loop`` of the same scenario, run and seed step for step to 1e-11 m/s^2 (the
observer's gain amplifies the last bits of the positions), with the same rows.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mppi_guidance_ros.core import load_scenario
from mppi_guidance_ros.core.campaign import engine as eng
from mppi_guidance_ros.core.campaign import planner
from mppi_guidance_ros.core.campaign.baselines import BASELINES, batched_baseline
from mppi_guidance_ros.core.campaign.planner import run_campaign, run_solvers
from mppi_guidance_ros.core.campaign.spec import BATCHED_CONTROLLERS, batched_refusal, flight_case, parse_campaign
from mppi_guidance_ros.core.npfg import NPFG, bearing_is_feasible, track_geometry
from mppi_guidance_ros.core.path import TargetState
from mppi_guidance_ros.core.runner import compute_command, make_controller, run_closed_loop
from mppi_guidance_ros.core.scenario import CONTROLLERS
from mppi_guidance_ros.core.validation import ConfigError

# V = 10 m/s, a_max = 30 m/s^2, R_la = 5 m, a three-leg trapezoid; npfg and l1 fly the NDO's estimate
SCENARIO = "trapezoid_strong_wind"
WINDS = {   # up to 1.3 V: NPFG's infeasible bearings (the run-away mitigation) as well as the feasible ones
    "constant": {"model": "constant", "speed": [0.0, 14.0], "direction_deg": [0, 360]},
    "gust": {"model": "gust", "speed": [2.0, 11.0], "direction_deg": [0, 360], "intensity": [0.5, 1.5]},
}
LAW_TOL = 2e-13       # [m/s^2] one call, the same inputs
LOOP_TOL = 1e-11      # [m/s^2] step by step in the closed loop
ROW_METRICS = ("cost_sum", "max_cross_track_error", "mean_cross_track_error", "max_abs_accel")


def _campaign(wind: str, flights: int = 6, **extra):
    return parse_campaign({"scenario": SCENARIO, "flights": flights, "master_seed": 3, "duration": 14.0,
                           "runs": ["npfg", "l1", "pursuit"],
                           "vary": {"wind": WINDS[wind],
                                    "initial_state": {"x": [-3, 3], "y": [-3, 3], "heading_deg": [-90, 90]}},
                           **extra})


def _fly(cases, monkeypatch):
    """``fly_batch(cases)`` and the commands ``(A,)`` its law gave at every step."""
    trace = []
    build = eng.batched_baseline

    def recording(scn, run):
        law = build(scn, run)
        command = law.command

        def recorded(*args):
            out = command(*args)
            trace.append(np.array(out, copy=True))
            return out

        law.command = recorded
        return law

    monkeypatch.setattr(eng, "batched_baseline", recording)
    return eng.fly_batch(cases), trace


def _assert_flights_equal_the_runner(cases, rows, trace):
    refs = [run_closed_loop(c.scenario, c.run, seed=c.seed, keep_predictions=0) for c in cases]
    steps = [len(r.series["t"]) for r in refs]
    assert len(trace) == max(steps)
    worst = 0.0
    for k, cmd in enumerate(trace):   # the active flights in order: those the runner still flies at step k
        active = [i for i, n in enumerate(steps) if n > k]
        assert cmd.shape == (len(active),), k
        ref = np.array([refs[i].series["accel_cmd"][k] for i in active])
        worst = max(worst, float(np.max(np.abs(cmd - ref))))
    assert worst <= LOOP_TOL, worst
    for i, (row, ref) in enumerate(zip(rows, refs)):
        assert row["completed"] == ref.completed, i
        if ref.completed:
            assert row["time_to_complete"] == pytest.approx(ref.time_to_complete, rel=0, abs=1e-9), i
        else:
            assert row["time_to_complete"] is None, i
        for m in ROW_METRICS:
            assert row[m] == pytest.approx(getattr(ref, m), rel=1e-12, abs=1e-12), (i, m)
    return refs


def _random_inputs(scn, n: int, seed: int = 1):
    """Poses all around the path, targets anywhere on it (waiting or not), winds from 0 to 1.5 V."""
    rng = np.random.default_rng(seed)
    path = scn.path
    seg = rng.integers(0, path.n_segments, n)
    s = rng.uniform(0.0, 1.0, n) * path.length[seg]
    x, y = rng.uniform(-10.0, 40.0, n), rng.uniform(-10.0, 30.0, n)
    psi = rng.uniform(-4.0, 4.0, n)
    speed, ang = rng.uniform(0.0, 1.5 * scn.airspeed, n), rng.uniform(-math.pi, math.pi, n)
    speed[:50] = 0.0
    wind = np.stack([speed * np.cos(ang), speed * np.sin(ang)], axis=1)
    tx, ty = path.point(seg, s)
    return x, y, psi, seg, s, tx, ty, wind


@pytest.mark.parametrize("controller", ["pursuit", "l1", "npfg"])
def test_the_batched_laws_command_what_the_scalar_laws_command(controller):
    scn = load_scenario(SCENARIO, preset="fast")
    run = scn.run(controller)
    x, y, psi, seg, s, tx, ty, wind = _random_inputs(scn, 3000)
    law = batched_baseline(scn, run)
    assert type(law) is BASELINES[controller]
    got = law.command(x, y, psi, seg, s, tx, ty, wind)
    scalar = make_controller(scn, run)
    want = np.array([compute_command(scalar, (x[i], y[i], psi[i]), TargetState(int(seg[i]), float(s[i])),
                                     (float(tx[i]), float(ty[i])), (float(wind[i, 0]), float(wind[i, 1])))[0]
                     for i in range(len(x))])
    assert got.shape == want.shape and np.all(np.isfinite(got))
    assert np.max(np.abs(got - want)) <= LAW_TOL
    # the inputs cover the laws' cases: saturated and unsaturated commands of both signs
    assert np.any(want == scn.a_max) and np.any(want == -scn.a_max) and np.sum(np.abs(want) < scn.a_max) > 300
    if controller == "npfg":   # feasible and infeasible bearings, the closest point held at a waiting target
        infeasible = held = 0
        for i in range(len(x)):
            wx, wy = wind[i]
            vg = math.hypot(scn.airspeed * math.cos(psi[i]) + wx, scn.airspeed * math.sin(psi[i]) + wy)
            (bx, by), _, _ = scalar.bearing(int(seg[i]), x[i], y[i], vg, float(s[i]))
            infeasible += not bearing_is_feasible(bx * wy - by * wx, wx * bx + wy * by, math.hypot(wx, wy),
                                                  scn.airspeed)
            waits = math.hypot(tx[i] - x[i], ty[i] - y[i]) > scn.look_ahead
            e_held, _, _ = track_geometry(scn.path, int(seg[i]), x[i], y[i], float(s[i]) if waits else None)
            held += e_held != track_geometry(scn.path, int(seg[i]), x[i], y[i])[0]
        assert infeasible > 100 and held > 100, (infeasible, held)


def test_the_batched_npfg_reads_the_runs_config():
    """A run's npfg settings (period, damping, approach time, ground-speed floor) reach the batched law: it
    commands what the scalar NPFG of that config commands, and not what the default config commands."""
    scn = load_scenario(SCENARIO, preset="fast")
    base = scn.run("npfg")
    cfg = dataclasses.replace(base.npfg, period=3.0, damping=0.9, approach_time=0.8, ground_speed_floor=4.0)
    run = dataclasses.replace(base, npfg=cfg)
    x, y, psi, seg, s, tx, ty, wind = _random_inputs(scn, 400, seed=3)
    got = batched_baseline(scn, run).command(x, y, psi, seg, s, tx, ty, wind)
    scalar = NPFG(scn.path, scn.airspeed, scn.a_max, cfg, look_ahead=scn.look_ahead)
    want = np.array([scalar.command(x[i], y[i], psi[i], int(seg[i]), tuple(wind[i]), float(s[i]))
                     for i in range(len(x))])
    assert np.max(np.abs(got - want)) <= LAW_TOL
    default = batched_baseline(scn, base).command(x, y, psi, seg, s, tx, ty, wind)
    assert np.max(np.abs(default - want)) > 1.0


@pytest.mark.parametrize("controller, wind, estimate", [
    ("npfg", "constant", None), ("npfg", "gust", None), ("npfg", "gust", "none"), ("npfg", "constant", "truth"),
    ("l1", "constant", None), ("l1", "gust", None), ("l1", "gust", "none"),
    ("pursuit", "constant", None), ("pursuit", "gust", None),
])
def test_fly_batch_flies_the_guidance_laws_as_run_closed_loop(controller, wind, estimate, monkeypatch):
    spec = _campaign(wind)
    cases = [flight_case(spec, i, controller) for i in range(spec.flights)]
    if estimate is not None:   # the run's estimate replaced (the NDO is the scenario's for npfg and l1)
        cases = [dataclasses.replace(c, run=dataclasses.replace(c.run, wind_estimate=estimate)) for c in cases]
    assert len({c.scenario.initial_state for c in cases}) == spec.flights
    assert len({round(c.variation.wind_params["speed"], 9) for c in cases}) == spec.flights
    rows, trace = _fly(cases, monkeypatch)
    refs = _assert_flights_equal_the_runner(cases, rows, trace)
    assert any(r.completed for r in refs)
    if wind == "constant":   # some flights in a wind above the airspeed
        assert any(c.variation.wind_params["speed"] > c.scenario.airspeed for c in cases)


@pytest.mark.parametrize("controller", ["npfg", "l1"])
def test_fly_batch_flies_npfg_and_l1_on_a_four_leg_path_through_the_roll_loop(controller, monkeypatch):
    spec = _campaign("gust", flights=4, paths={"zigzag": [[0, 0], [20, 0], [20, 15], [5, 15], [5, 30]]},
                     vehicle={"roll_time_constant": 0.4, "roll_rate_max_deg": 80.0})
    cases = [flight_case(spec, i, controller, path="zigzag") for i in range(spec.flights)]
    assert cases[0].scenario.path.n_segments == 4 and cases[0].scenario.vehicle.active
    rows, trace = _fly(cases, monkeypatch)
    _assert_flights_equal_the_runner(cases, rows, trace)


def test_a_campaign_with_npfg_and_l1_runs_is_flown_by_the_batched_engine(monkeypatch):
    spec = _campaign("constant", flights=2, duration=3.0)
    assert all(batched_refusal(r) is None for r in spec.runs)
    for solver in ("auto", "cpu"):
        assert run_solvers(spec, solver, "cpu") == ({"npfg": "cpu", "l1": "cpu", "pursuit": "cpu"}, {})

    def no_per_flight(*a, **kw):
        raise AssertionError("a guidance-law run went to the per-flight engine")

    monkeypatch.setattr(planner, "fly_cases", no_per_flight)
    res = run_campaign(spec, solver="auto")
    rows = res["rows"]
    assert res["meta"]["run_solvers"] == {"npfg": "cpu", "l1": "cpu", "pursuit": "cpu"}
    assert [(r["flight"], r["run"]) for r in rows] == [(0, "npfg"), (1, "l1"), (2, "pursuit"), (3, "npfg"),
                                                        (4, "l1"), (5, "pursuit")]
    for r in rows:
        c = flight_case(spec, r["variation"], r["run"])
        ref = run_closed_loop(c.scenario, c.run, seed=c.seed, keep_predictions=0)
        assert r["cost_sum"] == pytest.approx(ref.cost_sum, rel=1e-12) and r["cost_sum"] > 0
        assert r["max_cross_track_error"] == pytest.approx(ref.max_cross_track_error, rel=1e-12, abs=1e-12)
    # random missions (a path per flight) fly batched too
    missions = _campaign("constant", flights=1, paths={"random": {}})
    assert run_solvers(missions, "auto", "cpu") == ({"npfg": "cpu", "l1": "cpu", "pursuit": "cpu"}, {})


def test_every_scenario_controller_is_batched_and_the_laws_refuse_mppi():
    assert set(BATCHED_CONTROLLERS) == set(CONTROLLERS) == {"mppi"} | set(BASELINES)
    scn = load_scenario(SCENARIO, preset="fast")
    with pytest.raises(ConfigError, match=r"run 'mppi_wind_track': the batched guidance laws are pursuit, l1, "
                                          r"npfg, not 'mppi'"):
        batched_baseline(scn, scn.run("mppi_wind_track"))
