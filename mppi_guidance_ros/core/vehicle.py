"""The vehicle's roll dynamics: how the lateral acceleration it flies follows the command.

The paper's vehicle (eqs. 1-3) turns at the commanded lateral acceleration at once. A fixed-wing vehicle
turns by banking: in a coordinated turn ``a = g tan(phi)``, and its roll loop follows a bank-angle
command with a time constant (ArduPilot's roll time constant, typically 0.5 s), a roll-rate limit and a
bank-angle limit (PX4 maps the lateral-acceleration limit to ``g tan(roll_max)``). Here, over a step of
``dt`` seconds from the flown acceleration ``a_prev`` under the (``a_max``-saturated) command ``a_cmd``:

* ``phi = atan(a_prev / g)``, ``phi_c = atan(a_cmd / g)`` clipped to ``+-roll_max``;
* ``dphi = (phi_c - phi) (1 - exp(-dt / tau))`` (the exact first-order response over the step), clipped
  to ``+-roll_rate_max dt``;
* the step flies ``a = g tan(phi + dphi)``.

Each limit is off at 0; with all three off (:data:`IDEAL`) the vehicle flies the command itself, bit for
bit the paper's. :data:`REALISTIC` is the setting the benchmarks fly beside the ideal one: tau 0.5 s and
60 deg/s, the bank limited by ``a_max`` alone (``atan(a_max / g)``, 72 deg at the paper's 30 m/s^2; a
vehicle with a lower bank limit has a lower ``a_max`` too, which its controllers must know).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import limits as lim
from .backend import get_array_module
from .validation import ConfigError, check_keys, finite

G0 = 9.80665   # [m/s^2] standard gravity


@dataclass(frozen=True)
class RollDynamics:
    """``time_constant`` tau [s], ``rate_max_deg`` [deg/s], ``roll_max_deg`` [deg]; 0 turns each off."""

    time_constant: float = 0.0
    rate_max_deg: float = 0.0
    roll_max_deg: float = 0.0

    def __post_init__(self):
        for name, key, field_ in (("roll_time_constant", "time_constant", "roll_time_constant"),
                                  ("roll_rate_max", "rate_max_deg", "roll_rate_max_deg"),
                                  ("roll_max", "roll_max_deg", "roll_max_deg")):
            where = f"vehicle.{field_}"
            object.__setattr__(self, key, float(lim.check(name, finite(getattr(self, key), where), where)))
        object.__setattr__(self, "_active", self.time_constant > 0.0 or self.rate_max_deg > 0.0
                           or self.roll_max_deg > 0.0)

    @property
    def active(self) -> bool:
        """Whether the vehicle differs from the paper's (some limit is on)."""
        return self._active

    def achieved(self, a_prev, a_cmd, dt: float):
        """The lateral acceleration flown over a step of ``dt`` s (module docstring); numbers or arrays
        (NumPy or CuPy: the array module of ``a_cmd``)."""
        if not self._active:
            return a_cmd
        if not hasattr(a_cmd, "shape") and not hasattr(a_prev, "shape"):   # numbers: without the array module
            return float(self._flown_list(float(a_prev), [float(a_cmd)], dt)[0])
        xp = get_array_module(a_cmd) if hasattr(a_cmd, "shape") else np
        phi = xp.arctan(xp.asarray(a_prev, dtype=xp.float64) / G0)
        phic = xp.arctan(xp.asarray(a_cmd, dtype=xp.float64) / G0)
        if self.roll_max_deg > 0.0:
            r = math.radians(self.roll_max_deg)
            phic = xp.clip(phic, -r, r)
        d = phic - phi
        if self.time_constant > 0.0:
            d = d * -math.expm1(-dt / self.time_constant)
        if self.rate_max_deg > 0.0:
            r = math.radians(self.rate_max_deg) * dt
            d = xp.clip(d, -r, r)
        out = G0 * xp.tan(phi + d)
        return float(out) if out.ndim == 0 else out

    def step_constants(self, dt: float) -> tuple[float, float, float]:
        """``(k, rate, bank)`` of a step of ``dt`` s as the fused kernels carry the bank angle ``phi``: ``phi +=
        clip((clip(atan(a_cmd / g), +-bank) - phi) k, +-rate)``; a limit that is off is ``inf`` (``k`` 1: no lag)."""
        return (-math.expm1(-dt / self.time_constant) if self.time_constant > 0 else 1.0,
                math.radians(self.rate_max_deg) * dt if self.rate_max_deg > 0 else math.inf,
                math.radians(self.roll_max_deg) if self.roll_max_deg > 0 else math.inf)

    def _flown_list(self, a0: float, commands, dt: float) -> list:
        """:meth:`achieved` step by step over one sequence of numbers, the bank angle carried (as the fused
        kernels do; the same to rounding): plain floats, ~50x faster than the array form for one plan."""
        k, rate, bank = self.step_constants(dt)
        atan, tan = math.atan, math.tan
        phi = atan(a0 / G0)
        out = []
        for c in commands:
            d = (min(max(atan(c / G0), -bank), bank) - phi) * k
            phi += min(max(d, -rate), rate)
            out.append(G0 * tan(phi))
        return out

    def flown_sequence(self, a0, commands, dt: float):
        """The accelerations flown ``(N, ...)`` over N steps of ``dt`` under ``commands`` ``(N, ...)`` (NumPy or
        CuPy), from the flown ``a0`` (a number or an array of a step's shape): the rollouts' model of this
        vehicle (:meth:`achieved` step by step). Without dynamics, ``commands`` itself."""
        if not self.active:
            return commands
        if isinstance(commands, np.ndarray) and commands.size == commands.shape[0] and np.ndim(a0) == 0:
            # one plan (N,) or (N, 1) on the host (a prediction): numbers, not arrays, step by step
            flown = self._flown_list(float(a0), commands.reshape(-1).tolist(), dt)
            return np.asarray(flown, dtype=commands.dtype).reshape(commands.shape)
        xp = get_array_module(commands)
        out = xp.empty_like(commands)
        a = a0
        for t in range(commands.shape[0]):
            a = self.achieved(a, commands[t], dt)
            out[t] = a
        return out

    def describe(self) -> str:
        """In words, for reports."""
        if not self.active:
            return "the paper's (ideal: the command flown at once)"
        parts = [f"roll time constant {self.time_constant:g} s" if self.time_constant else "no roll lag",
                 f"roll rate <= {self.rate_max_deg:g} deg/s" if self.rate_max_deg else "no roll-rate limit",
                 f"bank <= {self.roll_max_deg:g} deg" if self.roll_max_deg else "the bank limited by a_max"]
        return ", ".join(parts) + " (core/vehicle.py)"

    def to_dict(self) -> dict:
        return {"roll_time_constant": self.time_constant, "roll_rate_max_deg": self.rate_max_deg,
                "roll_max_deg": self.roll_max_deg}


IDEAL = RollDynamics()
REALISTIC = RollDynamics(0.5, 60.0)
VEHICLES = {"ideal": IDEAL, "realistic": REALISTIC}
_KEYS = {"roll_time_constant", "roll_rate_max_deg", "roll_max_deg"}


def vehicle_from_config(v, where: str = "vehicle") -> RollDynamics:
    """A scenario's ``vehicle``: ``ideal`` (the default), ``realistic`` or ``{roll_time_constant: s,
    roll_rate_max_deg: deg/s, roll_max_deg: deg}`` (missing keys: 0, that limit off)."""
    if v is None:
        return IDEAL
    if isinstance(v, str):
        if v not in VEHICLES:
            raise ConfigError(f"{where}: unknown vehicle {v!r}; expected one of {', '.join(VEHICLES)} or a mapping "
                              f"of {', '.join(sorted(_KEYS))}")
        return VEHICLES[v]
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: expected a vehicle name or a mapping, got {v!r}")
    check_keys(v, _KEYS, where)
    try:
        return RollDynamics(v.get("roll_time_constant", 0.0), v.get("roll_rate_max_deg", 0.0),
                            v.get("roll_max_deg", 0.0))
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("vehicle.", f"{where}.", 1)) from None
