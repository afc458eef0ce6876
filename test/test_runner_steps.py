"""The closed loop's per-step parts on Python floats equal their NumPy formulas bit for bit: the simulator's step
(eqs. 1-3, exact arc), the virtual target's point and completion test, the observer's step (eq. 14), the wind
models, the recorder's rows, and ``run_closed_loop``'s order of a step (module docstring of core/runner.py)."""

import dataclasses
import math

import numpy as np
import pytest

from mppi_guidance_ros.core import dynamics
from mppi_guidance_ros.core.costs import CostModel
from mppi_guidance_ros.core.observer import DisturbanceObserver
from mppi_guidance_ros.core.path import Path, TargetState, VirtualTarget
from mppi_guidance_ros.core.pursuit import PursuitGuidance
from mppi_guidance_ros.core.runner import COLUMNS, Recorder, run_closed_loop
from mppi_guidance_ros.core.scenario import load_scenario
from mppi_guidance_ros.core.simulator import Simulator
from mppi_guidance_ros.core.vehicle import IDEAL, REALISTIC, RollDynamics
from mppi_guidance_ros.core.wind import ConstantWind, GustWind, SinusoidWind

RNG_SEED = 20240611


def _bits(a):
    return np.asarray(a, dtype=np.float64).view(np.int64)


def test_math_sin_cos_are_numpys_float64_sin_cos():
    # the premise of dynamics.step_one: NumPy's float64 sin and cos are the C library's, as math's are
    rng = np.random.default_rng(RNG_SEED)
    for scale in (1e-6, 0.05, 3.5, 1e3):
        v = rng.uniform(-scale, scale, 20000)
        for f, g in ((np.sin, math.sin), (np.cos, math.cos)):
            np.testing.assert_array_equal(_bits(f(v)), _bits([g(float(x)) for x in v]))
            assert all(f(float(x)) == g(float(x)) for x in v[:2000])   # one value per call, as the step calls them


def test_float_sinc_is_numpys():
    rng = np.random.default_rng(RNG_SEED + 1)
    v = np.concatenate([rng.uniform(-1.0, 1.0, 20000), rng.uniform(-1e-9, 1e-9, 2000), [0.0, -0.0, 5e-324, 1.0]])
    got = [dynamics._Floats.sinc(float(x)) for x in v]
    np.testing.assert_array_equal(_bits(got), _bits(np.sinc(v)))
    np.testing.assert_array_equal(_bits(got), _bits([np.sinc(x) for x in v]))


def _random_steps(rng, n):
    accel = rng.uniform(-40.0, 40.0, n)
    accel[::7] = 0.0
    accel[3::11] = rng.uniform(-1e-12, 1e-12, accel[3::11].size)
    return (rng.uniform(-500, 500, n), rng.uniform(-500, 500, n), rng.uniform(-4.0, 4.0, n), accel,
            rng.uniform(-12, 12, n), rng.uniform(-12, 12, n), rng.uniform(8.0, 30.0, n),
            rng.choice([0.01, 0.0025, 0.05, 0.1], n))


def test_step_one_is_step_bit_for_bit():
    rng = np.random.default_rng(RNG_SEED + 2)
    cols = _random_steps(rng, 5000)
    batch = dynamics.step(*cols[:6], cols[6], cols[7])
    for i in range(cols[0].size):
        args = [float(c[i]) for c in cols]
        one = dynamics.step_one(*args)
        assert all(type(v) is float for v in one)
        as_numpy = dynamics.step(*(np.float64(a) for a in args[:6]), args[6], args[7])   # scalars through NumPy
        assert _bits(one).tolist() == _bits(as_numpy).tolist() == _bits([b[i] for b in batch]).tolist()


def test_step_one_integrates_eqs_1_to_3():
    # x' = V cos psi + w_x, y' = V sin psi + w_y, psi' = a / V, held over the step: RK4 on 2000 sub-steps
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(50):
        x, y, psi, a, wx, wy, v, dt = (float(c[0]) for c in _random_steps(rng, 1))
        n, h = 2000, dt / 2000

        def f(s):
            return np.array([v * math.cos(s[2]) + wx, v * math.sin(s[2]) + wy, a / v])

        s = np.array([x, y, psi])
        for _ in range(n):
            k1 = f(s)
            k2 = f(s + 0.5 * h * k1)
            k3 = f(s + 0.5 * h * k2)
            k4 = f(s + h * k3)
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(dynamics.step_one(x, y, psi, a, wx, wy, v, dt), s, rtol=0, atol=1e-9)


def _reference_step(sim_args, pose, flown_prev, steps, accel, before=None, split=0.0):
    """The simulator's step as NumPy formulas: dynamics.step on float64 scalars per part, the heading wrapped."""
    airspeed, dt, wind, a_max, roll = sim_args
    x, y, psi = (np.float64(v) for v in pose)
    t0 = steps * dt
    parts = ((before, split * dt), (accel, (1.0 - split) * dt)) if before is not None and 0.0 < split < 1.0 \
        else ((accel, dt),)
    for a, h in parts:
        wx, wy = wind(t0 + 0.5 * h)
        flown = roll.achieved(flown_prev, max(-a_max, min(a_max, float(a))), h)
        x, y, psi = dynamics.step(x, y, psi, np.float64(flown), wx, wy, airspeed, h)
        flown_prev = float(flown)
        t0 += h
    return (float(x), float(y), math.remainder(float(psi), 2.0 * math.pi)), flown_prev


@pytest.mark.parametrize("roll", [IDEAL, REALISTIC, RollDynamics(0.3, 45.0, 40.0)], ids=["ideal", "realistic", "bank"])
@pytest.mark.parametrize("wind", [ConstantWind(-4.0, 1.5),
                                  SinusoidWind((-4.0, 0.5), (1.0, 0.3), (0.1, 0.7), (0.0, 1.0)),
                                  GustWind((1.0, -2.0), 1.5, seed=3)], ids=["constant", "sinusoid", "gust"])
def test_simulator_step_is_the_numpy_formulas(roll, wind):
    rng = np.random.default_rng(RNG_SEED + 4)
    args = (17.0, 0.01, wind, 30.0, roll)
    sim = Simulator(17.0, 0.01, (3.0, -2.0, 3.1), wind, 30.0, roll)
    pose, flown = (3.0, -2.0, 3.1), 0.0
    for k in range(400):
        a = float(rng.uniform(-45.0, 45.0))
        before, split = (float(rng.uniform(-45.0, 45.0)), float(rng.uniform(0.0, 1.0))) if k % 3 == 0 else (None, 0.0)
        pose, flown = _reference_step(args, pose, flown, k, a, before, split)
        got = sim.step(a, before, split)
        assert isinstance(got, np.ndarray) and got.tolist() == list(pose) == list(sim.pose)
        assert sim.accel == flown and sim.steps == k + 1
    assert sim.state.tolist() == list(sim.pose)
    sim.state = np.array([1.0, 2.0, 0.5])
    assert sim.pose == (1.0, 2.0, 0.5) and all(type(v) is float for v in sim.pose)
    sim.reset()
    assert sim.pose == (3.0, -2.0, 3.1) and sim.steps == 0 and sim.accel == 0.0


def test_wind_models_are_their_formulas():
    rng = np.random.default_rng(RNG_SEED + 5)
    sin_w = SinusoidWind((-4.0, 0.5), (1.0, 0.3), (0.1, 0.7), (0.2, 1.0))
    gust = GustWind((1.0, -2.0), 1.5, seed=3, components=24)
    for t in rng.uniform(0.0, 200.0, 500):
        t = float(t)
        assert sin_w(t) == tuple(float(sin_w.mean[i] + sin_w.amplitude[i] * math.sin(
            2.0 * math.pi * sin_w.frequency[i] * t + sin_w.phase[i])) for i in range(2))
        g = np.sum(gust._amp * np.sin(2.0 * np.pi * gust._freq * t + gust._phase), axis=1)
        assert gust(t) == (float(gust.mean[0] + g[0]), float(gust.mean[1] + g[1]))


def _reference_ndo_z(z, l, p0, p1, c0, c1, v, dt):
    a = math.exp(-l * dt)
    b0 = -l * (l * p0 + v * c0)
    b1 = -l * (l * p1 + v * c1)
    return a * z + b0 * (1.0 - a) / l + (b1 - b0) / dt * (l * dt - 1.0 + a) / (l * l)


def test_observer_step_is_eq_14_first_order_hold():
    rng = np.random.default_rng(RNG_SEED + 6)
    ndo = DisturbanceObserver(17.0, 20.0, 7.5)
    x, y, psi, t = 1.0, -3.0, 0.4, 0.0
    ndo.reset(x, y, psi, t, estimate=(0.5, -0.25))
    z = [0.5 - 20.0 * x, -0.25 - 7.5 * y]
    v = 17.0
    for k in range(500):
        if k == 250:   # an airspeed set at run time (ndo_estimator) is the one of both ends of the next step
            ndo.airspeed = v = 21.0
        nx, ny, npsi = x + rng.normal(), y + rng.normal(), psi + rng.normal(0, 0.1)
        nt = t + float(rng.choice([0.01, 0.02, 0.005]))
        z = [_reference_ndo_z(z[0], 20.0, x, nx, math.cos(psi), math.cos(npsi), v, nt - t),
             _reference_ndo_z(z[1], 7.5, y, ny, math.sin(psi), math.sin(npsi), v, nt - t)]
        est = ndo.update(nx, ny, npsi, nt)
        assert est == (z[0] + 20.0 * nx, z[1] + 7.5 * ny) == ndo.estimate()
        assert ndo.last_measurement == (nx, ny, npsi, nt)
        x, y, psi, t = nx, ny, npsi, nt
    with pytest.raises(ValueError):
        ndo.update(x, y, psi, t)
    assert ndo.estimate() == est


def test_virtual_target_point_and_completion_are_the_paths():
    rng = np.random.default_rng(RNG_SEED + 7)
    path = Path([[0, 0], [40, 0], [40, 30], [10, 45]])
    vt = VirtualTarget(path, 6.0)
    fx, fy = path.waypoints[-1]
    for _ in range(3000):
        seg = int(rng.integers(0, path.n_segments))
        s = float(rng.uniform(0.0, path.length[seg] * 1.05))
        vt.state = TargetState(seg, s if rng.random() < 0.9 else np.float64(s))
        px, py = path.point(seg, s)
        assert vt.point == (float(px), float(py))
        x, y = (float(v) for v in rng.uniform(-5, 50, 2))
        final = seg == path.n_segments - 1 and s >= path.length[-1]
        assert vt.at_final_waypoint == final
        assert vt.complete(x, y) == (final and math.hypot(x - fx, y - fy) <= 6.0)


def test_recorder_rows_are_the_recorded_floats():
    rng = np.random.default_rng(RNG_SEED + 8)
    path = Path([[0, 0], [40, 0], [40, 30]])
    rec = Recorder(CostModel(), path, 0.01)
    want, segs = [], []
    for k in range(700):   # past the first growth of the array (256 rows)
        seg = int(rng.integers(0, 2))
        st = TargetState(seg, float(rng.uniform(0, 30)))
        state = rng.normal(size=3) if k % 2 else tuple(float(v) for v in rng.normal(size=3))
        a, w, we = float(rng.normal()), tuple(rng.normal(size=2)), (float(rng.normal()), float(rng.normal()))
        rec.record(k * 0.01, state, np.float32(a) if k % 5 == 0 else a, st, w, we)
        px, py = path.point(seg, st.s)
        want.append([k * 0.01, state[0], state[1], state[2], float(np.float32(a)) if k % 5 == 0 else a, px, py, 0.0,
                     w[0], w[1], we[0], we[1]])
        segs.append(seg)
        if k in (10, 300):   # a read mid-run prices the rows so far; recording goes on
            assert rec.rows.shape == (k + 1, len(COLUMNS))
    rows = rec.rows
    want = np.array(want)
    i = COLUMNS.index("cost")
    cost = CostModel().stage(path.arrays(np), want[:, 1], want[:, 2], want[:, 3], want[:, 5], want[:, 6],
                             np.array(segs), want[:, 4], wind=(want[:, 8], want[:, 9]))
    want[:, i] = cost
    assert rows.shape == want.shape and rec.n_rows == 700
    np.testing.assert_array_equal(_bits(np.delete(rows, i, 1)), _bits(np.delete(want, i, 1)))
    np.testing.assert_allclose(rows[:, i], want[:, i], rtol=1e-12)


def test_closed_loop_flies_the_documented_order():
    # run_closed_loop's rows are those of the documented step, written out with the public classes
    scn = load_scenario("trapezoid_strong_wind")
    scn = dataclasses.replace(scn, duration=3.0, vehicle=REALISTIC)
    run = dataclasses.replace(scn.run("pursuit"), wind_estimate="ndo", ndo_gain=(20.0, 15.0))
    res = run_closed_loop(scn, run)
    sim = Simulator(scn.airspeed, scn.sim_dt, scn.initial_state, run.wind, scn.a_max, scn.vehicle)
    vt = VirtualTarget(scn.path, scn.look_ahead)
    ndo = DisturbanceObserver(scn.airspeed, *run.ndo_gain)
    ndo.reset(*sim.state, t=0.0)
    law = PursuitGuidance(run.pursuit_gain, scn.airspeed, scn.look_ahead, scn.a_max)
    rows = []
    for _ in range(300):
        t, (x, y, psi) = sim.t, sim.state
        vt.update(x, y)
        assert not vt.complete(x, y)
        west = ndo.estimate()
        a = sim.saturate(law.command(x, y, psi, *vt.point))
        rows.append([t, x, y, psi, a, *vt.point, *run.wind(t), *west])
        s = sim.step(a)
        ndo.update(s[0], s[1], s[2], sim.t)
    got = np.column_stack([res.series[c] for c in COLUMNS if c != "cost"])
    assert got.shape == (300, len(COLUMNS) - 1)
    np.testing.assert_array_equal(_bits(got), _bits(rows))
