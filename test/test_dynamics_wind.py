"""Kinematics (eqs. 1-3) and wind models: analytic checks."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.dynamics import rollout, step, wrap_angle
from mppi_guidance_ros.core.simulator import Simulator
from mppi_guidance_ros.core.wind import ConstantWind, GustWind, SinusoidWind, wind_from_config
from mppi_guidance_ros.core.validation import ConfigError


@pytest.mark.parametrize("accel", [5.0, -12.0, 30.0])
def test_constant_command_flies_a_circle_of_radius_v2_over_a(accel):
    v, dt = 10.0, 0.01
    sim = Simulator(v, dt, (3.0, -2.0, 0.4))
    radius = v * v / abs(accel)
    # Centre of the turn: to the left of the heading for a > 0 (REP 103: positive left).
    sign = math.copysign(1.0, accel)
    cx, cy = 3.0 - sign * radius * math.sin(0.4), -2.0 + sign * radius * math.cos(0.4)
    pts = np.array([sim.step(accel).copy() for _ in range(2000)])
    dist = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
    np.testing.assert_allclose(dist, radius, rtol=1e-9)
    # Heading rate a / V.
    assert math.isclose(float(wrap_angle(pts[-1, 2] - (0.4 + accel / v * 20.0))), 0.0, abs_tol=1e-9)


def test_rollout_equals_repeated_steps_and_wind_drifts_linearly():
    rng = np.random.default_rng(1)
    a = rng.uniform(-30, 30, size=(25, 7))  # (N, K)
    x, y, psi = rollout(1.0, 2.0, 0.3, a, -4.0, 1.5, 10.0, 0.05, a_bound=30.0)
    xs = np.full(7, 1.0)
    ys = np.full(7, 2.0)
    ps = np.full(7, 0.3)
    for t in range(25):
        xs, ys, ps = step(xs, ys, ps, a[t], -4.0, 1.5, 10.0, 0.05)
        np.testing.assert_allclose(x[t], xs, atol=1e-9)
        np.testing.assert_allclose(y[t], ys, atol=1e-9)
        np.testing.assert_allclose(psi[t], ps, atol=1e-12)
    # The wind enters additively: the same controls without wind differ by w * t.
    x0, y0, _ = rollout(1.0, 2.0, 0.3, a, 0.0, 0.0, 10.0, 0.05, a_bound=30.0)
    t = 0.05 * np.arange(1, 26)[:, None]
    np.testing.assert_allclose(x - x0, np.broadcast_to(-4.0 * t, x.shape), atol=1e-9)
    np.testing.assert_allclose(y - y0, np.broadcast_to(1.5 * t, y.shape), atol=1e-9)


def test_series_sinc_matches_exact_sinc():
    a = np.linspace(-30, 30, 101)[None, :]
    fast = rollout(0.0, 0.0, 0.0, a, 0.0, 0.0, 10.0, 0.3, a_bound=30.0)
    exact = rollout(0.0, 0.0, 0.0, a, 0.0, 0.0, 10.0, 0.3)
    for f, e in zip(fast, exact):
        np.testing.assert_allclose(f, e, atol=1e-10)


def test_straight_flight_and_wrap():
    x, y, psi = step(0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0, 10.0, 0.5)
    assert abs(x) < 1e-12 and math.isclose(y, 5.0) and math.isclose(psi, math.pi / 2)
    w = wrap_angle(np.array([3 * math.pi, -3 * math.pi + 0.1, 0.2]))
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos([3 * math.pi, -3 * math.pi + 0.1, 0.2]), atol=1e-12)


def test_sinusoid_is_the_papers_wind():
    w = wind_from_config({"model": "sinusoid", "mean": [-4, 0], "amplitude": [1, 0], "frequency": [0.1, 0]})
    for t in (0.0, 1.3, 2.5, 7.0):
        wx, wy = w(t)
        assert math.isclose(wx, -4 + math.sin(0.2 * math.pi * t), abs_tol=1e-12) and wy == 0.0
    assert isinstance(w, SinusoidWind)


def test_constant_and_gust_models():
    assert wind_from_config({"model": "constant", "x": 2.0, "y": -1.0})(5.0) == (2.0, -1.0)
    g1 = GustWind(mean=(1.0, 0.0), intensity=2.0, seed=7)
    g2 = GustWind(mean=(1.0, 0.0), intensity=2.0, seed=7)
    g3 = GustWind(mean=(1.0, 0.0), intensity=2.0, seed=8)
    ts = np.arange(0, 600, 0.05)
    s1 = np.array([g1(t) for t in ts])
    assert np.array_equal(s1, np.array([g2(t) for t in ts]))
    assert not np.array_equal(s1, np.array([g3(t) for t in ts]))
    # Mean and intensity (std per axis) as configured, over a long record.
    np.testing.assert_allclose(s1.mean(axis=0), [1.0, 0.0], atol=0.35)
    np.testing.assert_allclose(s1.std(axis=0), [2.0, 2.0], rtol=0.2)
    assert isinstance(ConstantWind(), ConstantWind)


@pytest.mark.parametrize("cfg,field", [
    ({"model": "tornado"}, "wind.model"),
    ({"model": "constant", "z": 1}, "wind"),
    ({"model": "constant", "x": float("nan")}, "wind.x"),
    ({"model": "sinusoid", "mean": [1]}, "wind.mean"),
    ({"model": "gust", "f_min": 2.0, "f_max": 1.0}, "wind.f_max"),
])
def test_bad_wind_config_names_the_field(cfg, field):
    with pytest.raises(ConfigError) as e:
        wind_from_config(cfg)
    assert str(e.value).startswith(field)
