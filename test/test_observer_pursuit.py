"""Disturbance observer (eq. 14) and pursuit guidance (eq. 9)."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.observer import DisturbanceObserver
from mppi_guidance_ros.core.pursuit import PursuitGuidance
from mppi_guidance_ros.core.simulator import Simulator
from mppi_guidance_ros.core.wind import ConstantWind, SinusoidWind


@pytest.mark.parametrize("gain", [20.0, 5.0])
def test_ndo_converges_to_constant_wind_at_rate_l(gain):
    wind = (-4.0, 1.5)
    sim = Simulator(10.0, 0.01, (0.0, 0.0, 0.7), ConstantWind(*wind))
    ndo = DisturbanceObserver(10.0, gain, gain)
    ndo.reset(*sim.state, t=0.0)
    for k in range(1, 101):
        s = sim.step(0.0)
        est = ndo.update(s[0], s[1], s[2], sim.t)
        expected = np.array(wind) * (1.0 - math.exp(-gain * sim.t))
        # Straight flight: the first-order-hold discretisation is exact.
        np.testing.assert_allclose(est, expected, atol=1e-9)


def test_ndo_tracks_in_turns_and_slow_wind():
    wind = SinusoidWind((-4.0, 0.0), (1.0, 0.0), (0.1, 0.0))
    sim = Simulator(10.0, 0.01, (0.0, 0.0, 0.0), wind)
    ndo = DisturbanceObserver(10.0, 20.0, 20.0)
    ndo.reset(*sim.state)
    errs = []
    for k in range(1000):
        s = sim.step(15.0 * math.sin(0.5 * k * 0.01))
        est = ndo.update(s[0], s[1], s[2], sim.t)
        if sim.t > 0.5:
            errs.append(np.hypot(est[0] - wind(sim.t)[0], est[1] - wind(sim.t)[1]))
    # A slowly varying wind is tracked with a lag of about 1/l: error << wind.
    assert max(errs) < 0.1


def test_ndo_discretisation_is_stable_where_forward_euler_is_not():
    # l dt = 5 > 2: forward Euler would diverge; the exact discretisation converges.
    sim = Simulator(10.0, 0.01, (0.0, 0.0, 0.3), ConstantWind(3.0, 0.0))
    ndo = DisturbanceObserver(10.0, 500.0, 500.0)
    ndo.reset(*sim.state)
    for _ in range(50):
        s = sim.step(0.0)
        est = ndo.update(s[0], s[1], s[2], sim.t)
    np.testing.assert_allclose(est, (3.0, 0.0), atol=1e-9)


def test_ndo_refuses_time_going_backwards():
    ndo = DisturbanceObserver(10.0)
    ndo.update(0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="time must increase"):
        ndo.update(0.1, 0.0, 0.0, 1.0)


def test_pursuit_law_is_eq9_with_rep103_sign_and_saturates():
    pg = PursuitGuidance(gain=2.0, airspeed=10.0, look_ahead=5.0, a_max=30.0)
    assert math.isclose(pg.t_go, 0.5)
    # Target 0.2 rad to the left: a = k V / t_go * 0.2 = 8 m/s^2, positive (turn left).
    tx, ty = 5.0 * math.cos(0.2), 5.0 * math.sin(0.2)
    assert math.isclose(pg.command(0.0, 0.0, 0.0, tx, ty), 8.0, rel_tol=1e-12)
    assert math.isclose(pg.command(0.0, 0.0, 0.0, tx, -ty), -8.0, rel_tol=1e-12)
    assert pg.command(0.0, 0.0, 0.0, -1.0, 0.01) == 30.0  # behind: saturated


def test_pursuit_realises_first_order_heading_error_dynamics():
    # psi_e' + (k / t_go) psi_e = 0 towards a far target (sigma ~ constant).
    pg = PursuitGuidance(gain=2.0, airspeed=10.0, look_ahead=5.0)
    sim = Simulator(10.0, 0.001, (0.0, 0.0, 0.0))
    target = (1e6 * math.cos(0.3), 1e6 * math.sin(0.3))
    for _ in range(500):
        s = sim.state
        sim.step(pg.command(s[0], s[1], s[2], *target))
    err = 0.3 - sim.state[2]
    # Zero-order hold of the command over 1 ms costs (1 - 4 dt)^500 vs exp(-2): 0.4 %.
    assert math.isclose(err, 0.3 * math.exp(-(2.0 / 0.5) * 0.5), rel_tol=6e-3)
    assert math.isclose(err, 0.3 * (1 - 4 * 0.001) ** 500, rel_tol=1e-3)
