"""Planar UAV kinematics with wind (paper eqs. 1-3), batched over samples.

State ``(x, y, psi)``: ENU position [m] in ``map`` and heading [rad], CCW from
east (REP 103). Input: lateral acceleration ``a`` [m/s^2], positive to the left.

Integration scheme: **exact arc**. Over a step ``dt`` the command ``a`` and the
wind ``w`` are held constant, so the turn rate ``omega = a / V`` is constant and
eqs. 1-3 integrate in closed form::

    psi' = psi + omega dt
    x'   = x + V dt cos(psi + omega dt / 2) sinc(omega dt / 2) + w_x dt
    y'   = y + V dt sin(psi + omega dt / 2) sinc(omega dt / 2) + w_y dt

with ``sinc(h) = sin(h)/h`` (no division by zero for straight flight). The truth
simulator uses this at the sim step with the wind sampled at mid-step (second
order in the wind's time variation); the MPPI rollouts use the very same function
at the control step with the wind estimate held over the horizon.
"""

from __future__ import annotations

import math

import numpy as np

from .backend import get_array_module


def _sinc_half(h, xp, h_bound=None):
    """sin(h/2)/(h/2), safe at h = 0.

    When the caller knows ``|h| <= h_bound <= 1`` the Taylor series to x^8 is used
    (error below 3e-11 relative, and ~5x cheaper than ``sin``); otherwise ``xp.sinc``
    (the normalised sin(pi x)/(pi x)).
    """
    if h_bound is not None and h_bound <= 1.0:
        x2 = (0.5 * h) ** 2
        return 1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0))))
    return xp.sinc(h / (2.0 * np.pi))


class _Floats:
    """The array-module functions :func:`step` uses, on Python floats (:func:`step_one`): ``math.cos`` and
    ``math.sin`` are the C library's, the functions NumPy's float64 ``cos`` and ``sin`` call (NumPy has no SIMD
    version of these two in float64); ``sinc`` is ``numpy.sinc``'s ``sin(pi x) / (pi x)``, 1 at 0 (where NumPy
    divides ``sin(eps) = eps`` by ``eps``)."""

    cos = staticmethod(math.cos)
    sin = staticmethod(math.sin)

    @staticmethod
    def sinc(x):
        y = math.pi * x
        return math.sin(y) / y if y else 1.0


def step(x, y, psi, accel, wind_x, wind_y, airspeed: float, dt: float):
    """Advance the kinematics one step of ``dt`` seconds (exact arc). Broadcasts."""
    return _step(get_array_module(x, accel), x, y, psi, accel, wind_x, wind_y, airspeed, dt)


def step_one(x: float, y: float, psi: float, accel: float, wind_x: float, wind_y: float, airspeed: float,
             dt: float) -> tuple[float, float, float]:
    """:func:`step` of one vehicle on Python floats (the truth simulator's): the same operations in the same order,
    so the same numbers bit for bit, without NumPy's cost per call."""
    return _step(_Floats, x, y, psi, accel, wind_x, wind_y, airspeed, dt)


def _step(xp, x, y, psi, accel, wind_x, wind_y, airspeed: float, dt: float):
    h = accel * (dt / airspeed)
    mid = psi + 0.5 * h
    s = airspeed * dt * _sinc_half(h, xp)
    return (x + s * xp.cos(mid) + wind_x * dt,
            y + s * xp.sin(mid) + wind_y * dt,
            psi + h)


def rollout(x0, y0, psi0, accel, wind_x, wind_y, airspeed: float, dt: float, a_bound=None):
    """Integrate control sequences ``accel`` of shape ``(N, K)`` (time first) from one state.

    The wind is held constant over the horizon. Because the model's heading does
    not depend on position, the whole batch integrates with cumulative sums along
    time (identical to applying :func:`step` N times, up to float rounding).
    ``a_bound`` (optional) is a known bound on ``|accel|`` that enables a cheaper
    exact-to-rounding ``sinc``.

    Returns ``(x, y, psi)`` each of shape ``(N, K)``: the states *after* each of
    the N steps (the initial state is not included).
    """
    xp = get_array_module(accel)
    h = accel * (dt / airspeed)
    psi_after = xp.cumsum(h, axis=0)
    psi_after += psi0
    mid = psi_after - 0.5 * h
    s = _sinc_half(h, xp, None if a_bound is None else a_bound * dt / airspeed)
    s *= airspeed * dt
    n = xp.arange(1, accel.shape[0] + 1, dtype=accel.dtype).reshape((-1,) + (1,) * (accel.ndim - 1))
    x = xp.cumsum(s * xp.cos(mid), axis=0)
    x += x0 + wind_x * dt * n
    y = xp.cumsum(s * xp.sin(mid), axis=0)
    y += y0 + wind_y * dt * n
    return x, y, psi_after


def ground_velocity(psi, wind_x, wind_y, airspeed: float):
    """Ground velocity in ``map`` (eqs. 1-2): airspeed along the heading plus wind."""
    xp = get_array_module(psi)
    return airspeed * xp.cos(psi) + wind_x, airspeed * xp.sin(psi) + wind_y


def wrap_angle(a):
    """Wrap an angle (array) to [-pi, pi)."""
    xp = get_array_module(a)
    return a - (2.0 * np.pi) * xp.floor((a + np.pi) * (0.5 / np.pi))
