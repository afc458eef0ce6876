"""Truth simulator: eqs. 1-3 with a wind model, exact-arc steps of ``sim_dt``; optionally the vehicle's
roll dynamics (:mod:`~mppi_guidance_ros.core.vehicle`) between the command and the acceleration flown."""

from __future__ import annotations

import math

import numpy as np

from .validation import positive
from .dynamics import step_one
from .vehicle import IDEAL, RollDynamics
from .wind import NoWind, WindModel


class Simulator:
    """One UAV. Time is ``steps * sim_dt`` (an integer count: no clock drift); the pose is :attr:`pose`, Python
    floats (the kinematics of one vehicle on floats: :func:`~mppi_guidance_ros.core.dynamics.step_one`)."""

    def __init__(self, airspeed: float, sim_dt: float, initial_state=(0.0, 0.0, 0.0),
                 wind: WindModel | None = None, a_max: float = math.inf, roll: RollDynamics = IDEAL):
        self.airspeed = positive(airspeed, "airspeed")
        self.sim_dt = positive(sim_dt, "sim_dt")
        self.a_max = float(a_max)
        self.wind = wind or NoWind()
        self.roll = roll
        self.initial_state = tuple(float(v) for v in initial_state)
        self.reset()

    def reset(self, state=None):
        self.state = state if state is not None else self.initial_state
        self.steps = 0
        self.accel = 0.0   # [m/s^2] the lateral acceleration flown over the last step (the roll state)

    @property
    def state(self) -> np.ndarray:
        """The pose ``[x, y, psi]`` as a new array (:attr:`pose` is the simulator's own, as floats)."""
        return np.array(self.pose)

    @state.setter
    def state(self, state):
        x, y, psi = state
        self.pose = (float(x), float(y), float(psi))

    @property
    def t(self) -> float:
        return self.steps * self.sim_dt

    def saturate(self, accel: float) -> float:
        return max(-self.a_max, min(self.a_max, float(accel)))

    def step(self, accel: float, before: float | None = None, split: float = 0.0) -> np.ndarray:
        """Advance one ``sim_dt`` under the (saturated) command; wind sampled at mid-step. The new pose is
        :attr:`pose` ``(x, y, psi)`` (the heading wrapped to ``[-pi, pi]``), returned as an array (:attr:`state`).

        With ``before`` and ``0 < split < 1``: ``before`` holds for the first ``split * sim_dt`` and
        ``accel`` for the rest (a command that arrived within the step), each part an exact arc
        with the wind at its own midpoint. With roll dynamics each part flies the acceleration the
        roll loop reaches over it (:meth:`RollDynamics.achieved`), held over the part."""
        x, y, psi = self.pose
        t0, dt = self.t, self.sim_dt
        parts = ((before, split * dt), (accel, (1.0 - split) * dt)) if before is not None and 0.0 < split < 1.0 \
            else ((accel, dt),)
        for a, h in parts:
            wx, wy = self.wind(t0 + 0.5 * h)
            flown = float(self.roll.achieved(self.accel, self.saturate(a), h))
            x, y, psi = step_one(x, y, psi, flown, wx, wy, self.airspeed, h)
            self.accel = flown
            t0 += h
        self.pose = (float(x), float(y), math.remainder(psi, 2.0 * math.pi))
        self.steps += 1
        return self.state

    def ground_velocity(self) -> tuple[float, float]:
        wx, wy = self.wind(self.t)
        return (self.airspeed * math.cos(self.pose[2]) + wx, self.airspeed * math.sin(self.pose[2]) + wy)
