"""NPFG: nonlinear path-following guidance with bearing feasibility (Stastny and Siegwart, 2019).

Reference: T. Stastny and R. Siegwart, "On Flying Backwards: Preventing Run-away of Small,
Low-speed, Fixed-wing UAVs in Strong Winds", IEEE/RSJ IROS 2019 (arXiv:1908.01381): its
lateral-directional guidance law and its excess-wind logic (bearing feasibility, track keeping,
minimum forward ground speed). Implemented from the published law (no code taken from
an implementation). Checked term by term against the law as PX4 documents and ships it
(``src/lib/npfg``: trackErrorBound, lookAheadAngle, bearingVec, bearingFeasibility,
refAirVelocity, infeasibleAirVelRef, lateralAccel) and against an earlier ROS implementation of
the same law (``fw_nmpc`` ``guidance/npfg.cpp``, whose feasibility function is the wind-ratio form
of step 3); the equation numbers of the paper could not be checked here (its body is not in the
stored corpus, nor its section numbers), so the steps below cite the PX4 function that states
the same formula. Symbols as in the paper where it has them.

1. **Track-error bound**: ``e_b = T_b |v_g|`` for ``|v_g| > v_f``, and
   ``T_b (|v_g|^2 + v_f^2) / (2 v_f)`` below (C^1 at ``v_f``, no singularity at zero ground
   speed; PX4 trackErrorBound with ``v_f = 1 m/s``). ``T_b = zeta T`` by default (PX4 timeConst):
   linearised about the track (no wind, ``e << e_b``) the law gives
   ``e'' + k_p e' + (pi k_p / T_b) e = 0``, whose natural period is ``T`` and damping ``zeta`` only
   when ``T_b = zeta T`` (with ``k_p`` of step 5). ``approach_time > 0`` overrides ``T_b``.
2. **Bearing vector field**: with ``p_P`` the closest point of the active segment's line,
   ``t_hat`` its unit tangent, ``e = |p_P - p|``, ``e_hat = (p_P - p) / e`` (towards the path),
   the normalised track error ``e_bar = sat(e / e_b, 0, 1)``, the look-ahead angle
   ``theta_l = pi/2 (e_bar - 1)^2`` and the bearing (the commanded direction of the *ground*
   velocity) ``b_hat = e_hat cos(theta_l) + t_hat sin(theta_l)``: straight at the path beyond the
   bound, along it on track (PX4 lookAheadAngle, bearingVec).
3. **Bearing feasibility** (the cut-off: PX4 bearingIsFeasible; ``kappa`` in the wind-ratio form
   of fw_nmpc's calcBearingFeas -- PX4's bearingFeasibility puts the buffer in airspeed instead):
   with ``lambda = |w| / V`` and ``beta`` the angle between the wind and the bearing, a bearing can be held iff the wind across it is below the airspeed and
   the ground speed along it is positive: ``|w x b_hat| < V`` and (``w . b_hat > 0`` or
   ``|w| < V``) -- the cut-off ``lambda_co = 1 / sin|beta|`` for ``|beta| < pi/2`` (tail-wind
   half; linearised below 0.02 rad, where it would blow up) and ``1`` for ``|beta| >= pi/2``. The
   continuous feasibility ``kappa = cos^2(pi/2 sat((lambda - lambda_lb) / (lambda_co - lambda_lb)))``
   with the lower barrier ``lambda_lb = 1 + (lambda_co - 2) d_lambda`` (``1 - d_lambda`` at
   ``|beta| >= pi/2``): ``kappa`` is 1 below ``lambda_lb``, 0 at and beyond the cut-off.
   ``kappa`` is a *diagnostic and a ramp* (track keeping, the curvature feed-forward), not a
   blend of air velocities: step 4 is continuous across the cut-off by itself.
4. **Air-velocity reference** (PX4 refAirVelocity at the nominal airspeed,
   infeasibleAirVelRef): for a feasible bearing the air velocity that puts the ground velocity on
   it, ``v_ref = sqrt(V^2 - w_c^2) b_hat - w_c b_perp`` (``w_c = b_hat x w``, ``b_perp`` the left
   normal of ``b_hat``); for an infeasible one the run-away mitigation
   ``v_ref = V (sqrt(|w|^2 - V^2) b_hat - w) / |sqrt(|w|^2 - V^2) b_hat - w|``, which equals the
   feasible solution on the cut-off (both are ``-w_c b_perp`` at ``|w x b| = V`` in the tail-wind
   half, and ``-w`` at ``|w| = V`` in the head-wind half) and turns the vehicle into the wind as
   ``|w| / V`` grows.
5. **Lateral acceleration** (PX4 lateralAccel): with ``eta`` the angle from the air
   velocity (heading ``psi``) to ``v_ref``, ``a = k_p V sin(eta)`` for ``|eta| <= pi/2`` and
   ``k_p V sign(eta)`` beyond, ``k_p = 4 pi zeta / T`` (PX4 pGain), saturated at ``a_max``. The
   paths here are polylines (zero curvature), so the curvature feed-forward is zero, and the
   vehicle model has no roll dynamics, so PX4's roll-time-constant bound on ``T`` does not apply.
6. **Airspeed reference** (track keeping and minimum forward ground speed; PX4
   minGroundSpeed, refAirVelocity): the demanded forward ground speed along the bearing is
   ``v_min = max(min_ground_speed, (1 - kappa) track_keeping_speed e_bar)`` (the track-keeping
   part grows with the track error and only where the bearing is not feasible); if
   ``v_min > w . b_hat`` the airspeed for it, ``|v_min b_hat - w|``, clamped to ``[V, V_max]``;
   otherwise ``V`` for a bearing feasible at ``V``, ``|w|`` (head-wind half) or ``|w x b_hat|``
   (tail-wind half) for one feasible only at ``V_max``, and ``V_max`` for an infeasible one. The
   vehicle model of this package flies at a constant airspeed (eqs. 1-3), so this reference is
   **advisory** here (reported as :attr:`NPFGOutput.airspeed_ref`, not flown); steps 1-5 are what
   the simulations exercise, at the airspeed ``V``.

The active segment is the one that carries the virtual target (the waypoint the navigator is
flying to), and the track error is measured from that segment's line. One adaptation to this
package's virtual-target mission (not part of the published law): the target only moves while
the vehicle is within ``R_la`` of it (section 2.2 of the MPPI paper), so when it *waits* (vehicle
farther than ``look_ahead``) and the vehicle is already past it along the segment, the closest
point is held at the target -- the leg ends there and the bearing leads back to it, instead of
running away along the segment's extension. It applies when the caller gives the target's arc
position ``s_target`` and the NPFG its ``look_ahead`` (the scenario runner and the node do).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .validation import ConfigError, check_keys, non_negative, positive
from .dynamics import wrap_angle
from .path import Path

EPS = 1e-9
BETA_CO = 0.02  # [rad] below this angle between wind and bearing the cut-off 1/sin|beta| is linearised


@dataclass(frozen=True)
class NPFGConfig:
    """Tunables (SI): period ``T`` [s], damping ``zeta``, the track-error-bound time ``T_b`` [s]
    (0: ``zeta T``), the ground speed ``v_f`` below which ``e_b`` stops shrinking linearly [m/s], the
    feasibility buffer ``d_lambda`` (wind ratio), the minimum forward ground speed and the
    track-keeping ground speed [m/s], the maximum airspeed [m/s] (0: the nominal airspeed, i.e.
    no airspeed increase)."""

    period: float = 1.5
    damping: float = 0.7
    approach_time: float = 0.0
    ground_speed_floor: float = 1.0
    feasibility_buffer: float = 0.1
    min_ground_speed: float = 0.0
    track_keeping_speed: float = 0.0
    airspeed_max: float = 0.0

    @property
    def p_gain(self) -> float:
        """``k_p = 4 pi zeta / T`` [rad/s]."""
        return 4.0 * math.pi * self.damping / self.period

    @property
    def time_constant(self) -> float:
        """``T_b`` [s]: ``approach_time`` if set, else ``zeta T``."""
        return self.approach_time if self.approach_time > 0 else self.damping * self.period

    def track_error_bound(self, ground_speed: float) -> float:
        """``e_b`` [m] at the ground speed (step 1)."""
        vf, tb = self.ground_speed_floor, self.time_constant
        vg = abs(float(ground_speed))
        return tb * vg if vg > vf else 0.5 * tb * (vg * vg + vf * vf) / vf

    @classmethod
    def from_dict(cls, d, where: str = "npfg") -> "NPFGConfig":
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: expected a mapping like {{period: 1.5}}, got {d!r}")
        names = [f.name for f in fields(cls)]
        check_keys(d, set(names), where)
        kw = {}
        for n in ("period", "damping", "ground_speed_floor", "feasibility_buffer"):
            if n in d:
                kw[n] = positive(d[n], f"{where}.{n}")
        for n in ("approach_time", "min_ground_speed", "track_keeping_speed", "airspeed_max"):
            if n in d:
                kw[n] = non_negative(d[n], f"{where}.{n}")
        if kw.get("feasibility_buffer", 0.1) >= 1.0:
            raise ConfigError(f"{where}.feasibility_buffer: must be < 1 (a wind ratio), "
                              f"got {kw['feasibility_buffer']!r}")
        return cls(**kw)


@dataclass
class NPFGOutput:
    accel: float            # lateral acceleration command [m/s^2]
    track_error: float      # signed: > 0 when the path is to the vehicle's left of the tangent [m]
    track_error_bound: float  # e_b [m]
    bearing: float          # angle of b_hat [rad]
    feasibility: float      # kappa in [0, 1]
    heading_ref: float      # angle of v_ref [rad]
    airspeed_ref: float     # advisory airspeed for the minimum forward ground speed [m/s]


def feasibility_cutoff(beta: float) -> float:
    """``lambda_co(beta)``: the largest wind ratio at which a bearing at ``beta`` from the wind
    direction (0: downwind) can be held -- ``1 / sin|beta|`` in the tail-wind half (linearised
    below :data:`BETA_CO`), ``1`` in the head-wind half."""
    b = abs(float(wrap_angle(beta)))
    if b >= 0.5 * math.pi:
        return 1.0
    if b >= BETA_CO:
        return 1.0 / math.sin(b)
    s, c = math.sin(BETA_CO), math.cos(BETA_CO)
    return 1.0 / s + c / (s * s) * (BETA_CO - b)   # tangent of 1/sin at BETA_CO


def bearing_feasibility(beta: float, wind_ratio: float, buffer: float = 0.1) -> float:
    """``kappa(beta, lambda)`` (step 3): 1 for a bearing that can be held with margin, 0 for one
    that cannot; ``cos^2`` between the lower barrier ``lambda_lb = 1 + (lambda_co - 2) buffer``
    and the cut-off ``lambda_co``."""
    lam = float(wind_ratio)
    lam_co = feasibility_cutoff(beta)
    lam_lb = 1.0 + (lam_co - 2.0) * buffer
    if lam <= lam_lb:
        return 1.0
    if lam >= lam_co:
        return 0.0
    c = math.cos(0.5 * math.pi * (lam - lam_lb) / (lam_co - lam_lb))
    return c * c


def bearing_is_feasible(w_cross: float, w_dot: float, wind_speed: float, airspeed: float) -> bool:
    """Whether a bearing with the wind ``w_dot`` along it and ``w_cross`` across it can be held
    at ``airspeed`` (step 3)."""
    return abs(w_cross) < airspeed and (w_dot > 0.0 or wind_speed < airspeed)


def track_geometry(path: Path, seg: int, x: float, y: float, s_max: float | None = None):
    """Signed track error ``e`` (> 0: path to the left), unit tangent and unit normal towards the
    path of segment ``seg``'s line; with ``s_max`` the closest point is held at arc ``<= s_max``
    on the segment (then ``|e|`` is the distance to that point and the normal points at it)."""
    ax, ay = path.start[seg]
    tx, ty = path.direction[seg]
    rx, ry = x - ax, y - ay
    along = tx * rx + ty * ry
    cross = tx * ry - ty * rx          # > 0: vehicle left of the line
    if s_max is not None and along > s_max:
        px, py = ax + s_max * tx - x, ay + s_max * ty - y   # to the held point
        d = math.hypot(px, py)
        if d > EPS:
            return math.copysign(d, -cross) if cross != 0 else -d, (tx, ty), (px / d, py / d)
    # normal towards the path: -sign(cross) * (left normal of t)
    nlx, nly = -ty, tx
    sgn = -1.0 if cross > 0 else 1.0
    return -cross, (tx, ty), (sgn * nlx, sgn * nly)


class NPFG:
    """Wind-aware nonlinear path-following guidance with bearing feasibility."""

    def __init__(self, path: Path, airspeed: float, a_max: float = math.inf, config: NPFGConfig | None = None,
                 look_ahead: float | None = None):
        self.path = path
        self.look_ahead = None if look_ahead is None else positive(look_ahead, "look_ahead")
        self.airspeed = positive(airspeed, "airspeed")
        self.a_max = float(a_max)
        if not self.a_max > 0:
            raise ConfigError(f"a_max: must be > 0, got {a_max!r}")
        self.config = config or NPFGConfig()
        self.last = None

    def bearing(self, seg: int, x: float, y: float, ground_speed: float, s_target: float | None = None):
        """``(b_hat, e, e_b)`` at the position for the active segment (and target arc position)."""
        s_max = None
        if s_target is not None and self.look_ahead is not None:
            gx, gy = self.path.point(seg, s_target)
            if math.hypot(float(gx) - x, float(gy) - y) > self.look_ahead:   # the target waits
                s_max = float(s_target)
        e, (tx, ty), (nx, ny) = track_geometry(self.path, seg, x, y, s_max)
        e_b = self.config.track_error_bound(ground_speed)
        e_bar = min(abs(e) / e_b, 1.0)
        theta = 0.5 * math.pi * (e_bar - 1.0) ** 2
        return (nx * math.cos(theta) + tx * math.sin(theta), ny * math.cos(theta) + ty * math.sin(theta)), e, e_b

    def air_velocity_reference(self, bx: float, by: float, wind):
        """``(v_ref, kappa)`` for the bearing ``b_hat`` in the wind at the airspeed ``V`` (steps 3-4)."""
        V = self.airspeed
        wx, wy = float(wind[0]), float(wind[1])
        wn = math.hypot(wx, wy)
        w_dot = wx * bx + wy * by
        w_c = bx * wy - by * wx                # b_hat x w: the wind along b_perp (left normal)
        kappa = 1.0 if wn < EPS else bearing_feasibility(math.atan2(w_c, w_dot), wn / V,
                                                         self.config.feasibility_buffer)
        if bearing_is_feasible(w_c, w_dot, wn, V):
            root = math.sqrt(max(V * V - w_c * w_c, 0.0))
            return (bx * root + by * w_c, by * root - bx * w_c), kappa   # root b_hat - w_c b_perp
        k = math.sqrt(max(wn * wn - V * V, 0.0))
        ix, iy = k * bx - wx, k * by - wy
        n = math.hypot(ix, iy)
        if n < EPS:                                 # |w| = V straight downwind of the bearing
            return (V * bx, V * by), kappa
        return (V * ix / n, V * iy / n), kappa

    def airspeed_reference(self, bx, by, wind, e_bar: float, kappa: float = 1.0) -> float:
        """Advisory airspeed for the minimum forward ground speed along the bearing and the
        excess-wind regulation (step 6)."""
        c = self.config
        V = self.airspeed
        v_max = max(c.airspeed_max, V)
        wx, wy = float(wind[0]), float(wind[1])
        wn = math.hypot(wx, wy)
        w_dot = wx * bx + wy * by
        w_c = bx * wy - by * wx
        v_min = max(c.min_ground_speed, (1.0 - kappa) * c.track_keeping_speed * e_bar)
        if v_min > 0.0 and v_min > w_dot:
            need = math.hypot(v_min - w_dot, w_c)   # |v_a| with v_a + w = v_min b_hat + (0 across)
            return min(max(need, V), v_max)
        if bearing_is_feasible(w_c, w_dot, wn, V):
            return V
        if bearing_is_feasible(w_c, w_dot, wn, v_max):
            return wn if w_dot <= 0.0 else abs(w_c)
        return v_max

    def update(self, x: float, y: float, psi: float, seg: int, wind=(0.0, 0.0),
               s_target: float | None = None) -> NPFGOutput:
        """One step from the pose, the active segment, the wind estimate and (optional) the virtual
        target's arc position on that segment."""
        c, V = self.config, self.airspeed
        wx, wy = float(wind[0]), float(wind[1])
        vg = math.hypot(V * math.cos(psi) + wx, V * math.sin(psi) + wy)
        (bx, by), e, e_b = self.bearing(seg, x, y, vg, s_target)
        (rx, ry), kappa = self.air_velocity_reference(bx, by, wind)
        psi_ref = math.atan2(ry, rx)
        eta = float(wrap_angle(psi_ref - psi))
        s = math.sin(eta) if abs(eta) <= 0.5 * math.pi else math.copysign(1.0, eta)
        a = max(-self.a_max, min(self.a_max, c.p_gain * V * s))
        out = NPFGOutput(a, e, e_b, math.atan2(by, bx), kappa, psi_ref,
                         self.airspeed_reference(bx, by, wind, min(abs(e) / e_b, 1.0), kappa))
        self.last = out
        return out

    def command(self, x: float, y: float, psi: float, seg: int, wind=(0.0, 0.0),
                s_target: float | None = None) -> float:
        """Lateral acceleration [m/s^2] for the pose, the active segment, the wind estimate and the
        virtual target's arc position (optional)."""
        return self.update(x, y, psi, seg, wind, s_target).accel
