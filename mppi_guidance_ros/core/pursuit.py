"""Pursuit guidance with optimal error dynamics (paper eq. 9), the baseline.

``a = (k V / t_go) * wrap(sigma - psi)`` with ``t_go = R_la / V``, saturated at
``a_max``. The paper writes eq. 9 with a leading minus sign; with REP 103 signs
(psi CCW, ``a`` positive to the left, ``psi_dot = a / V``) the stable law that
realises the error dynamics of eq. 10 (``psi_e_dot + (k / t_go) psi_e = 0``,
``psi_e = psi - sigma``) has the sign written here.
"""

from __future__ import annotations

import math

from .validation import positive
from .dynamics import wrap_angle


class PursuitGuidance:
    def __init__(self, gain: float, airspeed: float, look_ahead: float, a_max: float = math.inf):
        self.gain = positive(gain, "pursuit.gain")
        self.airspeed = positive(airspeed, "airspeed")
        self.look_ahead = positive(look_ahead, "look_ahead")
        self.a_max = float(a_max)
        if not self.a_max > 0:
            raise ValueError(f"a_max: must be > 0, got {a_max!r}")

    @property
    def t_go(self) -> float:
        return self.look_ahead / self.airspeed

    def command(self, x: float, y: float, psi: float, tx: float, ty: float) -> float:
        """Lateral acceleration [m/s^2] towards the target ``(tx, ty)``."""
        sigma = math.atan2(ty - y, tx - x)
        a = self.gain * self.airspeed / self.t_go * float(wrap_angle(sigma - psi))
        return max(-self.a_max, min(self.a_max, a))
