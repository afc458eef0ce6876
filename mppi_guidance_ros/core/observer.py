"""Nonlinear disturbance observer for the wind (paper eq. 14).

Continuous form, per axis (x shown)::

    z_dot = -l z - l (l x + V cos psi),     d_hat = z + l x

which gives ``d_hat_dot = -l (d_hat - W_x)``: the estimate converges to a constant
wind at rate ``l`` [1/s].

Discretisation: the observer ODE is linear in ``z`` with the input
``b(t) = -l (l x(t) + V cos psi(t))``. We integrate it *exactly* over each step,
treating ``b`` as linear between the two measurements (first-order hold)::

    a = exp(-l dt)
    z_{k+1} = a z_k + b_k (1 - a) / l + (b_{k+1} - b_k) / dt * (l dt - 1 + a) / l^2

The pole is ``exp(-l dt)`` (0.819 at l = 20, dt = 0.01), inside the unit circle for
*every* ``l dt > 0``, so the observer is unconditionally stable (forward Euler would
need ``l dt < 2``). In straight flight with a constant wind the input really is linear
in time, so the estimate error decays as ``exp(-l t)`` exactly, without the
``l V dt / 2`` bias a zero-order hold would leave.
"""

from __future__ import annotations

import math

from .validation import positive


class DisturbanceObserver:
    def __init__(self, airspeed: float, gain_x: float = 20.0, gain_y: float = 20.0):
        self.airspeed = positive(airspeed, "airspeed")
        self.gain = (positive(gain_x, "ndo.gain_x"), positive(gain_y, "ndo.gain_y"))
        self._z = None
        self._last = None  # (x, y, psi, t)

    def reset(self, x: float, y: float, psi: float, t: float = 0.0, estimate=(0.0, 0.0)):
        """Start from a measurement with a given initial estimate (default: no wind)."""
        lx, ly = self.gain
        self._z = [estimate[0] - lx * x, estimate[1] - ly * y]
        self._last = (x, y, psi, t)
        self._heading = (math.cos(psi), math.sin(psi))   # (cos psi, sin psi) of the last measurement

    @property
    def last_measurement(self):
        """``(x, y, psi, t)`` of the last measurement, or ``None`` before the first."""
        return self._last

    def set_gains(self, gain_x: float, gain_y: float):
        """Change ``l_x, l_y`` at run time, keeping the current estimate continuous."""
        est = self.estimate()
        self.gain = (positive(gain_x, "ndo.gain_x"), positive(gain_y, "ndo.gain_y"))
        if self._last is not None:
            x, y, _, _ = self._last
            self._z = [est[0] - self.gain[0] * x, est[1] - self.gain[1] * y]

    @property
    def initialised(self) -> bool:
        return self._last is not None

    def estimate(self) -> tuple[float, float]:
        if self._last is None:
            return 0.0, 0.0
        x, y, _, _ = self._last
        return self._z[0] + self.gain[0] * x, self._z[1] + self.gain[1] * y

    @staticmethod
    def _hold(z: float, l: float, p0: float, p1: float, v0: float, v1: float, dt: float) -> float:
        """One axis's ``z`` after a step of ``dt`` from the position ``p0`` and airspeed component ``v0`` (``V cos psi``
        or ``V sin psi``) to ``p1``, ``v1``: the exact first-order-hold step of the module docstring."""
        a = math.exp(-l * dt)
        b0 = -l * (l * p0 + v0)
        b1 = -l * (l * p1 + v1)
        return a * z + b0 * (1.0 - a) / l + (b1 - b0) / dt * (l * dt - 1.0 + a) / (l * l)

    def update(self, x: float, y: float, psi: float, t: float) -> tuple[float, float]:
        """Feed a new pose measurement at time ``t`` [s]; returns the wind estimate."""
        if self._last is None:
            self.reset(x, y, psi, t)
            return self.estimate()
        x0, y0, _, t0 = self._last
        dt = t - t0
        if not dt > 0:
            raise ValueError(f"ndo: time must increase, got t={t!r} after t={t0!r}")
        (zx, zy), (lx, ly), (c0, s0), v = self._z, self.gain, self._heading, self.airspeed
        c1, s1 = self._heading = (math.cos(psi), math.sin(psi))
        self._z = [self._hold(zx, lx, x0, x, v * c0, v * c1, dt), self._hold(zy, ly, y0, y, v * s0, v * s1, dt)]
        self._last = (x, y, psi, t)
        return self.estimate()
