"""What one MPPI control step returns, and the trajectory predicted under a control sequence.

Below :mod:`~mppi_guidance_ros.core.mppi`, which builds an :class:`MPPIResult` for every backend and predicts
the optimal trajectory on the host with the same float64 code (:func:`predict_trajectory`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import to_numpy
from .dynamics import rollout


@dataclass
class MPPIResult:
    """Command and diagnostics of one control step. ``trajectory``: the predicted trajectory, or a function of no
    arguments that predicts it; :attr:`optimal_trajectory` predicts it when first read (most steps never are: the
    runner keeps every tenth, a node publishes it to its subscribers)."""

    accel: float                 # command to apply [m/s^2]
    min_cost: float              # min_k S_k
    mean_cost: float             # mean_k S_k
    ess: float                   # effective sample size 1 / sum w_k^2, in [1, K]
    trajectory: object           # (N+1, 3) x, y, psi predicted under the updated sequence, or what predicts it
    control_sequence: np.ndarray  # (N,) the updated sequence before the shift
    solve_time_s: float
    override: str | None = None  # what commanded ``accel`` instead of MPPI's plan, if anything did

    @property
    def optimal_trajectory(self) -> np.ndarray:
        """(N+1, 3): x, y, psi predicted under the updated sequence (from the state of the step)."""
        if callable(self.trajectory):
            self.trajectory = self.trajectory()
        return self.trajectory


def predict_trajectory(state, wind, u, airspeed: float, control_dt: float, vehicle=None,
                       a0: float = 0.0) -> np.ndarray:
    """Trajectory ``(N+1, 3)`` (x, y, psi; NumPy) from ``state`` under the sequence ``u`` (N,).

    ``u`` may be a NumPy or CuPy array; the wind ``(wx, wy)`` [m/s] is held over the horizon
    (exact-arc steps of ``control_dt``, :func:`~mppi_guidance_ros.core.dynamics.rollout`); with a
    ``vehicle`` (:class:`~mppi_guidance_ros.core.vehicle.RollDynamics`) the commands are flown through its
    roll dynamics from the acceleration ``a0``.
    """
    flown = u[:, None] if vehicle is None else vehicle.flown_sequence(a0, u[:, None], control_dt)
    x, y, psi = rollout(float(state[0]), float(state[1]), float(state[2]), flown,
                        float(wind[0]), float(wind[1]), airspeed, control_dt)
    traj = np.empty((u.shape[0] + 1, 3))
    traj[0] = state
    traj[1:, 0], traj[1:, 1], traj[1:, 2] = (to_numpy(a[:, 0]) for a in (x, y, psi))
    return traj
