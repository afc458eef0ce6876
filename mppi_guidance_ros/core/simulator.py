"""Truth simulator: eqs. 1-3 with a wind model, exact-arc steps of ``sim_dt``."""

from __future__ import annotations

import math

import numpy as np

from .config import positive
from .dynamics import step
from .wind import NoWind, WindModel


class Simulator:
    """One UAV. Time is ``steps * sim_dt`` (an integer count: no clock drift)."""

    def __init__(self, airspeed: float, sim_dt: float, initial_state=(0.0, 0.0, 0.0),
                 wind: WindModel | None = None, a_max: float = math.inf):
        self.airspeed = positive(airspeed, "airspeed")
        self.sim_dt = positive(sim_dt, "sim_dt")
        self.a_max = float(a_max)
        self.wind = wind or NoWind()
        self.initial_state = tuple(float(v) for v in initial_state)
        self.reset()

    def reset(self, state=None):
        self.state = np.array(state if state is not None else self.initial_state, dtype=float)
        self.steps = 0

    @property
    def t(self) -> float:
        return self.steps * self.sim_dt

    def saturate(self, accel: float) -> float:
        return max(-self.a_max, min(self.a_max, float(accel)))

    def step(self, accel: float) -> np.ndarray:
        """Advance one ``sim_dt`` under the (saturated) command; wind sampled at mid-step."""
        a = self.saturate(accel)
        wx, wy = self.wind(self.t + 0.5 * self.sim_dt)
        x, y, psi = step(self.state[0], self.state[1], self.state[2], np.float64(a), wx, wy,
                         self.airspeed, self.sim_dt)
        self.state = np.array([x, y, math.remainder(float(psi), 2.0 * math.pi)])
        self.steps += 1
        return self.state

    def ground_velocity(self) -> tuple[float, float]:
        wx, wy = self.wind(self.t)
        return (self.airspeed * math.cos(self.state[2]) + wx, self.airspeed * math.sin(self.state[2]) + wy)
