"""The guidance laws of the batched campaign engine: pursuit, L1 and NPFG for A flights at once.

Each class is built from a scenario and a run: it builds the run's scalar controller as the scenario
runner does (:func:`~mppi_guidance_ros.core.runner.make_controller`:
:class:`~mppi_guidance_ros.core.pursuit.PursuitGuidance`, :class:`~mppi_guidance_ros.core.l1_guidance.L1Guidance`,
:class:`~mppi_guidance_ros.core.npfg.NPFG`) and reads its fields (gains,
:class:`~mppi_guidance_ros.core.l1_guidance.L1Config`, :class:`~mppi_guidance_ros.core.npfg.NPFGConfig`,
airspeed, ``a_max``, look-ahead), so the scalar modules stay the one definition of the constants, the
defaults and the validation. :meth:`command` evaluates the scalar law's formulas on arrays, each branch
of the scalar code as an ``np.where`` of the same expressions in the same order, so flight f commands
what the scalar controller commands for it (float64, to the last bits of NumPy's elementwise ``sin`` /
``cos`` / ``arctan2`` / ``hypot`` against ``math``'s).

``command(x, y, psi, seg, s, tx, ty, wind, pa)`` takes, for the A active flights, the positions and headings
``(A,)``, the virtual target's segment and arc ``(A,)`` and point ``(A,)`` each, the wind estimates
``(A, 2)`` and their paths (:class:`~mppi_guidance_ros.core.path.PathArrays`, one per flight as columns, or
one path; default: the scenario's); it returns the saturated commands ``(A,)`` [m/s^2]. None of the three laws keeps state from
one step to the next that its command depends on (NPFG's diagnostics -- the feasibility ``kappa`` and the
advisory airspeed reference -- do not enter the command and are not computed here).
"""

from __future__ import annotations

import math

import numpy as np

from ..dynamics import wrap_angle
from ..l1_guidance import MIN_DISTANCE, L1Guidance
from ..npfg import EPS, NPFG
from ..pursuit import PursuitGuidance
from ..runner import make_controller
from ..validation import ConfigError

HALF_PI = 0.5 * math.pi


def _saturate(a, a_max: float):
    """``max(-a_max, min(a_max, a))`` elementwise (the scalar laws' saturation)."""
    return np.maximum(-a_max, np.minimum(a_max, a))


def _sin_or_sign(eta):
    """``sin(eta)`` for ``|eta| <= pi/2``, ``sign(eta)`` beyond (L1 and NPFG keep turning at full rate)."""
    return np.where(np.abs(eta) <= HALF_PI, np.sin(eta), np.copysign(1.0, eta))


def _scalar_law(scn, run, cls):
    """The run's scalar controller (the runner's, ``make_controller``), which must be a ``cls``: the one definition of
    its gains and configuration."""
    law = make_controller(scn, run)
    if not isinstance(law, cls):
        raise ConfigError(f"run {run.name!r}: controller {run.controller!r} is not {cls.__name__}")
    return law


class BatchedPursuit:
    """Pursuit guidance (paper eq. 9, :class:`~mppi_guidance_ros.core.pursuit.PursuitGuidance`) on arrays:
    ``a = (k V / t_go) wrap(sigma - psi)``, saturated at ``a_max``."""

    controller = "pursuit"

    def __init__(self, scn, run):
        self.law = law = _scalar_law(scn, run, PursuitGuidance)
        self.factor = law.gain * law.airspeed / law.t_go   # the scalar law's product, in its order
        self.a_max = law.a_max

    def command(self, x, y, psi, seg, s, tx, ty, wind, pa=None):
        sigma = np.arctan2(ty - y, tx - x)
        return _saturate(self.factor * wrap_angle(sigma - psi), self.a_max)


class BatchedL1:
    """Wind-aware L1 guidance (:class:`~mppi_guidance_ros.core.l1_guidance.L1Guidance`,
    :func:`~mppi_guidance_ros.core.l1_guidance.l1_acceleration`) on arrays: ``2 gain |v_g|^2 / L1 sin(eta)``
    towards the virtual target, ``v_g`` from the heading and the wind estimate."""

    controller = "l1"

    def __init__(self, scn, run):
        self.law = law = _scalar_law(scn, run, L1Guidance)
        self.V, self.gain, self.a_max = law.airspeed, law.config.gain, law.a_max

    def command(self, x, y, psi, seg, s, tx, ty, wind, pa=None):
        vgx = self.V * np.cos(psi) + wind[:, 0]
        vgy = self.V * np.sin(psi) + wind[:, 1]
        rx, ry = tx - x, ty - y
        vg2 = vgx * vgx + vgy * vgy
        l1 = np.maximum(np.hypot(rx, ry), MIN_DISTANCE)
        eta = wrap_angle(np.arctan2(ry, rx) - np.arctan2(vgy, vgx))
        a = np.where(vg2 <= 0.0, 0.0, 2.0 * self.gain * vg2 / l1 * _sin_or_sign(eta))
        return _saturate(a, self.a_max)


class BatchedNPFG:
    """NPFG (:class:`~mppi_guidance_ros.core.npfg.NPFG`, steps 1-5 of its module) on arrays: the track-error
    bound at the ground speed, the bearing of the active segment (the closest point held at a waiting
    target), the air-velocity reference of a feasible bearing or the run-away mitigation of an infeasible
    one, and ``k_p V sin(eta)`` towards it."""

    controller = "npfg"

    def __init__(self, scn, run):
        self.law = law = _scalar_law(scn, run, NPFG)
        c = law.config
        self.V, self.a_max, self.look_ahead = law.airspeed, law.a_max, law.look_ahead
        self.p_gain = c.p_gain
        self.v_floor, self.t_b = c.ground_speed_floor, c.time_constant

    def track_error_bound(self, vg):
        """``e_b`` at the ground speeds (step 1,
        :meth:`~mppi_guidance_ros.core.npfg.NPFGConfig.track_error_bound`)."""
        vf, tb = self.v_floor, self.t_b
        vg = np.abs(vg)
        return np.where(vg > vf, tb * vg, 0.5 * tb * (vg * vg + vf * vf) / vf)

    def track_geometry(self, pa, seg, x, y, s_max, held):
        """Signed track error, unit tangent and unit normal towards the path ``pa`` of the segments ``seg``
        (:func:`~mppi_guidance_ros.core.npfg.track_geometry`); where ``held``, the closest point is held at arc
        ``s_max``."""
        ax, ay = pa.take(pa.start[:, 0], seg), pa.take(pa.start[:, 1], seg)
        dx, dy = pa.take(pa.direction[:, 0], seg), pa.take(pa.direction[:, 1], seg)
        rx, ry = x - ax, y - ay
        along = dx * rx + dy * ry
        cross = dx * ry - dy * rx          # > 0: vehicle left of the line
        px, py = ax + s_max * dx - x, ay + s_max * dy - y   # to the held point
        d = np.hypot(px, py)
        at_point = held & (along > s_max) & (d > EPS)
        sgn = np.where(cross > 0, -1.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.where(at_point, np.where(cross != 0, np.copysign(d, -cross), -d), -cross)
            nx = np.where(at_point, px / d, sgn * -dy)
            ny = np.where(at_point, py / d, sgn * dx)
        return e, dx, dy, nx, ny

    def air_velocity_reference(self, bx, by, wx, wy):
        """``v_ref`` for the bearings in the winds (step 4,
        :meth:`~mppi_guidance_ros.core.npfg.NPFG.air_velocity_reference`): feasible
        (:func:`~mppi_guidance_ros.core.npfg.bearing_is_feasible`) or the run-away mitigation."""
        V = self.V
        wn = np.hypot(wx, wy)
        w_dot = wx * bx + wy * by
        w_c = bx * wy - by * wx
        feasible = (np.abs(w_c) < V) & ((w_dot > 0.0) | (wn < V))
        root = np.sqrt(np.maximum(V * V - w_c * w_c, 0.0))
        k = np.sqrt(np.maximum(wn * wn - V * V, 0.0))
        ix, iy = k * bx - wx, k * by - wy
        n = np.hypot(ix, iy)
        with np.errstate(divide="ignore", invalid="ignore"):
            rx = np.where(feasible, bx * root + by * w_c, np.where(n < EPS, V * bx, V * ix / n))
            ry = np.where(feasible, by * root - bx * w_c, np.where(n < EPS, V * by, V * iy / n))
        return rx, ry

    def command(self, x, y, psi, seg, s, tx, ty, wind, pa=None):
        V = self.V
        wx, wy = wind[:, 0], wind[:, 1]
        vg = np.hypot(V * np.cos(psi) + wx, V * np.sin(psi) + wy)
        if self.look_ahead is None:
            held = np.zeros(np.shape(x), dtype=bool)
        else:
            held = np.hypot(tx - x, ty - y) > self.look_ahead   # the target waits
        e, dx, dy, nx, ny = self.track_geometry(self.law.path.arrays(np, np.float64) if pa is None else pa, seg, x, y,
                                                s, held)
        e_b = self.track_error_bound(vg)
        e_bar = np.minimum(np.abs(e) / e_b, 1.0)
        theta = 0.5 * math.pi * (e_bar - 1.0) ** 2
        c, sn = np.cos(theta), np.sin(theta)
        bx, by = nx * c + dx * sn, ny * c + dy * sn
        rx, ry = self.air_velocity_reference(bx, by, wx, wy)
        eta = wrap_angle(np.arctan2(ry, rx) - psi)
        return _saturate(self.p_gain * V * _sin_or_sign(eta), self.a_max)


BASELINES = {cls.controller: cls for cls in (BatchedPursuit, BatchedL1, BatchedNPFG)}


def batched_baseline(scn, run):
    """The batched law of a run's controller (:data:`BASELINES`), built from the scenario and the run."""
    if run.controller not in BASELINES:
        raise ConfigError(f"run {run.name!r}: the batched guidance laws are {', '.join(BASELINES)}, "
                          f"not {run.controller!r}")
    return BASELINES[run.controller](scn, run)
