"""L1 nonlinear path-following guidance (Park, Deyst and How, 2004), wind-aware.

Reference: S. Park, J. Deyst and J. P. How, "A New Nonlinear Guidance Logic for Trajectory
Tracking", AIAA Guidance, Navigation, and Control Conference, 2004 (AIAA 2004-4900).

The law, as published: a reference point is selected on the desired path at a distance
``L1`` ahead of the vehicle; with ``eta`` the angle from the vehicle's velocity vector to the
line of sight to that point, the lateral acceleration command is

    a_cmd = 2 V^2 / L1 * sin(eta)                                   (Park et al., eq. 1)

and it turns the velocity towards the reference point (positive to the left here, REP 103).
Park et al. use the *inertial* (ground) velocity for ``V`` and the velocity direction, which
makes the law compensate a steady wind by itself; this implementation does the same, the
ground velocity coming from eqs. 1-2 of the MPPI paper with the wind *estimate*
(``v_g = V (cos psi, sin psi) + w``).

Choices made here (not in the paper, stated so they can be judged):

* the reference point is the virtual target of the scenario (the point where the path leaves
  the circle of radius ``R_la`` around the vehicle, :mod:`~mppi_guidance_ros.core.path`), so
  ``L1 = R_la`` while the target moves, and ``L1 = |p_target - p|`` (the actual distance) when
  it waits;
* for ``|eta| > 90 deg`` (reference point behind the velocity) ``sin(eta)`` is replaced by
  ``sign(eta)``, so the vehicle keeps turning at full rate instead of the law's vanishing
  command -- the usual practical extension;
* the vehicle model turns its *heading* (``psi_dot = a / V``); the command is applied as is;
* the command saturates at ``a_max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .validation import ConfigError, check_keys, positive
from .dynamics import wrap_angle

MIN_DISTANCE = 1e-3  # [m] floor on L1 (the target reached)


@dataclass(frozen=True)
class L1Config:
    """Tunables of the L1 law: ``gain`` multiplies the published factor 2 (default 1)."""

    gain: float = 1.0

    @classmethod
    def from_dict(cls, d, where: str = "l1") -> "L1Config":
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: expected a mapping like {{gain: 1.0}}, got {d!r}")
        check_keys(d, {"gain"}, where)
        return cls(gain=positive(d.get("gain", 1.0), f"{where}.gain"))


def l1_acceleration(vgx: float, vgy: float, rx: float, ry: float, gain: float = 1.0) -> float:
    """``2 gain |v_g|^2 / L1 * sin(eta)`` for ground velocity ``v_g`` and the vector ``r`` to the
    reference point (``L1 = |r|``); ``sign(eta)`` replaces ``sin(eta)`` beyond 90 deg."""
    vg2 = vgx * vgx + vgy * vgy
    l1 = max(math.hypot(rx, ry), MIN_DISTANCE)
    if vg2 <= 0.0:
        return 0.0
    eta = float(wrap_angle(math.atan2(ry, rx) - math.atan2(vgy, vgx)))
    s = math.sin(eta) if abs(eta) <= 0.5 * math.pi else math.copysign(1.0, eta)
    return 2.0 * gain * vg2 / l1 * s


class L1Guidance:
    """Wind-aware L1 guidance towards the virtual target."""

    def __init__(self, airspeed: float, a_max: float = math.inf, config: L1Config | None = None):
        self.airspeed = positive(airspeed, "airspeed")
        self.a_max = float(a_max)
        if not self.a_max > 0:
            raise ConfigError(f"a_max: must be > 0, got {a_max!r}")
        self.config = config or L1Config()
        self.last_eta = 0.0

    def command(self, x: float, y: float, psi: float, tx: float, ty: float, wind=(0.0, 0.0)) -> float:
        """Lateral acceleration [m/s^2] from the pose, the reference point and the wind estimate."""
        vgx = self.airspeed * math.cos(psi) + float(wind[0])
        vgy = self.airspeed * math.sin(psi) + float(wind[1])
        a = l1_acceleration(vgx, vgy, tx - x, ty - y, self.config.gain)
        return max(-self.a_max, min(self.a_max, a))
