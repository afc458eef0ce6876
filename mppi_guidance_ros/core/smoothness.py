"""How flyable a lateral-acceleration command is: its size, its rate and how often it reverses.

The paper's vehicle (eqs. 1-3) applies a commanded lateral acceleration at once, so a command that
chatters costs nothing in the simulator; a fixed-wing vehicle follows it through its roll dynamics (a
roll time constant of about 0.5 s, a bounded roll rate and angle). These metrics say what such a vehicle
would be asked to fly. They are computed from the command applied over each simulation step (after the
saturation at ``a_max``), every ``dt`` seconds, the same in the core runner and the campaign engines:

``rms_command``          RMS of the command [m/s^2];
``mean_abs_command``     mean of its magnitude [m/s^2] (the effort);
``rms_command_rate``     RMS of its change per step over ``dt`` [m/s^3] (a held command changes at the
                         control ticks only, so this is the size of the jumps, spread over the flight);
``sign_changes_per_s``   reversals of its sign per second of flight (exact zeros do not count as a sign);
``peak_bank_deg``        the bank angle of a coordinated turn at the largest command, ``atan(max|a| / g)``
                         [deg].
"""

from __future__ import annotations

import math

import numpy as np

from .vehicle import G0

SMOOTHNESS_METRICS = ("rms_command", "mean_abs_command", "rms_command_rate", "sign_changes_per_s", "peak_bank_deg")


class SmoothnessAccumulator:
    """The metrics of ``n`` flights at once, step by step: :meth:`add` the commands of the flights ``idx``
    flown over one step, then :meth:`metrics` of flight ``i``. Sums in float64, in step order."""

    def __init__(self, n: int, dt: float):
        self.dt = float(dt)
        self.count = np.zeros(n, dtype=np.int64)
        self.sum_sq = np.zeros(n)
        self.sum_abs = np.zeros(n)
        self.sum_rate_sq = np.zeros(n)
        self.changes = np.zeros(n, dtype=np.int64)
        self.peak = np.zeros(n)
        self.last = np.zeros(n)        # the previous step's command
        self.last_sign = np.zeros(n)   # the sign of the last nonzero command (0: none yet)

    def add(self, idx, a) -> None:
        a = np.asarray(a, dtype=np.float64)
        first = self.count[idx] == 0
        rate = np.where(first, 0.0, (a - self.last[idx]) / self.dt)
        sign = np.sign(a)
        prev = self.last_sign[idx]
        self.changes[idx] += ((sign != 0.0) & (prev != 0.0) & (sign != prev)).astype(np.int64)
        self.last_sign[idx] = np.where(sign != 0.0, sign, prev)
        self.sum_sq[idx] += a * a
        self.sum_abs[idx] += np.abs(a)
        self.sum_rate_sq[idx] += rate * rate
        self.peak[idx] = np.maximum(self.peak[idx], np.abs(a))
        self.last[idx] = a
        self.count[idx] += 1

    def metrics(self, i: int) -> dict:
        n = int(self.count[i])
        if n == 0:
            return {k: 0.0 for k in SMOOTHNESS_METRICS}
        return {"rms_command": math.sqrt(self.sum_sq[i] / n), "mean_abs_command": float(self.sum_abs[i] / n),
                "rms_command_rate": math.sqrt(self.sum_rate_sq[i] / (n - 1)) if n > 1 else 0.0,
                "sign_changes_per_s": float(self.changes[i]) / (n * self.dt),
                "peak_bank_deg": math.degrees(math.atan(self.peak[i] / G0))}


def command_smoothness(accel, dt: float) -> dict:
    """The :data:`SMOOTHNESS_METRICS` of one flight's commands ``accel`` (one per simulation step of ``dt`` s):
    what :class:`SmoothnessAccumulator` gives step by step, to float round-off."""
    a = np.asarray(accel, dtype=np.float64)
    n = a.size
    if n == 0:
        return {k: 0.0 for k in SMOOTHNESS_METRICS}
    sign = np.sign(a)
    nz = sign[sign != 0.0]
    rate = np.diff(a) / float(dt)
    return {"rms_command": math.sqrt(float(np.mean(a * a))), "mean_abs_command": float(np.mean(np.abs(a))),
            "rms_command_rate": math.sqrt(float(np.sum(rate * rate)) / (n - 1)) if n > 1 else 0.0,
            "sign_changes_per_s": float(np.count_nonzero(nz[1:] != nz[:-1])) / (n * float(dt)),
            "peak_bank_deg": math.degrees(math.atan(float(np.max(np.abs(a))) / G0))}
