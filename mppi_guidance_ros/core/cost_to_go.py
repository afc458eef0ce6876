"""The minimax cost-to-go of a path in a constant wind: the largest path distance still to come, at best.

MPPI minimises a sum of stage costs over a short horizon; the wind envelope's goal is the
*largest* cross-track error of a mission, and at a sharp corner in a strong tail wind the flight
that keeps it small swings out *before* the corner, further ahead than a 1-s horizon sees
(docs/results/minimax_bound.md). This module computes, for the study's
model (eqs. 1-3: airspeed ``V``, ``|a| <= a_max``, the wind held constant, the exact-arc step of
:func:`~mppi_guidance_ros.core.dynamics.step`), the value of every state ``s = (x, y, psi)`` on a
grid::

    J(s) = min_a [ max(d(s), J(f(s, a))) + epsilon |v_g| dt ]     (J = d on the exit set)

by value iteration: ``d`` the distance to the polyline, ``f`` one step of ``dt`` under a constant
lateral acceleration ``a in {-a_max, -a_max/2, 0, a_max/2, a_max}``, ``|v_g|`` the ground speed and
``epsilon`` [-] a distance weight. With ``epsilon = 0`` ``J(s)`` is the least, over all control
histories that reach the exit, of the largest distance to the path on the way
(``benchmarks/minimax_bound.py``'s bound); ``epsilon > 0`` charges ``epsilon`` metres of value per
metre flown over the ground, so that a flight that loops instead of reaching the exit cannot keep a
low value (the bilinear interpolation of a semi-Lagrangian scheme lets values leak around loops; a
value that charges for the way is not fooled by them). Unrolled, ``J = max_k (d_k + epsilon s_k)``
over the flight's steps, ``s_k`` the ground distance flown to step ``k``: the charge is hidden
below a larger distance, so it is kept small, and per metre rather than per second (a charge per
second would dominate a slow flight into a head wind: 20 s of flight at 0.2 m/s is 4 m). The whole
way's charge must stay below the path distances it is to rank: over a 100-m window 0.04 adds 4 m,
every corner more than about 40 m before the exit is hidden below it, and the term prices the
distance to go (sharp corners cut: docs/RESULTS.md, "Random missions"); the shipped 0.015 adds 1.5 m.

**The peak between samples** (``peak_substeps`` n, shipped 4). The path distance
of a polyline has a kink on the bisector inside every corner, where the nearest segment changes, and the
largest cross-track error of a corner cut is that kink. A flight sampled every step crosses it between
two samples: at 17 m/s over the ground a 0.05-s rollout step is 0.85 m, and the sampled peak misses the
kink by up to a quarter of a metre. An optimiser that ranks rollouts by their sampled peak prefers the
ones whose kink falls between samples (wind envelope, 0.7 V towards 90 deg: 1.88-2.22 m over seeds
0-7 with n = 1, 1.88-1.97 m with n = 4; docs/RESULTS.md, "The peak between samples"). So the MPPI term
takes the largest distance at ``n`` points of every rollout step's chord, the step's end included
(:func:`~mppi_guidance_ros.core.array_engine.rollout_peak`); ``n = 1`` is the distance at the samples alone. The
value iteration keeps ``d`` at its steps' ends: the same for the grid's 0.175-s steps (the largest at
4 points of each step's arc) cut the (30, 20) corner 2.2-2.5 m deep at 0.7 V towards 180 deg, where the
grid with the distance at its steps' ends flies 1.4-1.5 m (RESULTS.md).

The grid is semi-Lagrangian: bilinear in ``x, y``; the step is ``dt = 2 dpsi V / a_max`` so that
every control turns the heading by a whole number of heading cells and ``psi`` needs no
interpolation. Outside the grid, and where no flight reaches the exit, the value is
:attr:`ValueGrid.cap` (the grid's margin: a flight that leaves the grid is at least that far off).

The MPPI cost term ``cost_to_go`` (:mod:`~mppi_guidance_ros.core.costs`) adds to every rollout
``w N max(max_t d(x_t), J(x_N))``: the largest distance the rollout reaches, or the best it can
still do from its last state, whichever is worse. :class:`~mppi_guidance_ros.core.value_provider.ValueProvider` keeps the grid for the
current path and wind estimate and recomputes it (after a modelled delay in the lockstep runner, in
a worker process in the nodes) when either moves. Until the path's first grid is ready the term
prices the rollout's peak alone (:data:`PEAK_ONLY`, ``J = 0``): a mission's start-up transient is
over before any grid arrives, and its peak is inside the horizon.

**What a grid covers.** ``J`` is a function of the state alone, not of the progress along the path,
so a grid covers a window of the path ahead of the virtual target that never comes back to itself
(:mod:`~mppi_guidance_ros.core.path_window`): at most ``reach`` metres of path, ending before the path
passes close to an earlier part of the window again, with the look-ahead circle of its end point as
its exit set. Of a closed lap's whole path the exit is next to the start, so along the first legs
the value is lowest behind the vehicle (of a 60 m square in a 6 m/s wind, the whole lap's grid and
its policy turn the vehicle back along the first leg, again and again). A path at most
``reach`` long that does not come back to itself is its own window: its grid is the whole path's.
The provider asks for the next window's grid once the target is past the middle of the current one,
and the current one prices the rollouts until the target is three quarters of the way along it
(further on, the rollouts end beyond its exit, where its value points back to the exit); then the
term prices the peak alone until the next grid arrives. A window that ends where the path comes back
(a hairpin's vertex, an out-and-back's turn) is followed by one from that point on whatever the
target does: the provider asks for its grid as soon as the window's own is in and hands it over
``2 R_la`` before the turn, so that the turn is flown on a grid, not on the peak alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .backend import get_array_module, to_numpy
from .validation import ConfigError, check_keys
from .dynamics import _sinc_half, step
from .settings import MAX_PEAK_SUBSTEPS, keys, parse, table_dataclass  # noqa: F401 - MAX_PEAK_SUBSTEPS: named here too
from .value_iteration import BIG, CONTROLS, ValueSolution, bilinear, grid_axes, minimax_value  # noqa: F401 - named here too


@table_dataclass("cost_to_go")
class CostToGoSettings:
    """The ``cost_to_go`` term's grid: one field per ``cost_to_go`` row of
    :mod:`~mppi_guidance_ros.core.settings` (default, bounds, unit); see the module docstring."""

    KEYS = ("weight",) + keys("cost_to_go")   # the keys of a cost mapping's cost_to_go: {...}

    @classmethod
    def from_dict(cls, d: dict, where: str) -> "CostToGoSettings":
        check_keys(d, set(cls.KEYS), where)
        s = cls(**parse(d, "cost_to_go", where))
        if s.stall_policy > s.stall_hold:
            raise ConfigError(f"{where}.stall_policy: must be <= stall_hold ({s.stall_hold!r} s: "
                              f"the policy flies while the term is suspended), got {s.stall_policy!r}")
        p = 360.0 / s.heading_cell
        if abs(p - round(p)) > 1e-9 or round(p) < 8:
            raise ConfigError(f"{where}.heading_cell: must divide 360 deg into at least 8 cells, "
                              f"got {s.heading_cell!r}")
        return s

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.KEYS if k != "weight"}


def grid_shape(path, settings: CostToGoSettings):
    """``(P, nx, ny)`` of the grid for ``path`` (a :class:`~mppi_guidance_ros.core.path.Path`)."""
    xs, ys = grid_axes(path, settings.cell, settings.margin)
    return int(round(360.0 / settings.heading_cell)), len(xs), len(ys)


@dataclass
class ValueGrid:
    """A cost-to-go grid ready for lookups: ``J`` (P, nx, ny) with unreachable values replaced by
    ``cap``; the grid's origin ``(x0, y0)``, ``cell`` [m], ``P`` heading cells; the ``wind`` and the
    polyline (``waypoints``) it was computed for; how long it took. A grid of a window of a path
    (:class:`ValueProvider`) holds that path's waypoints in ``path`` and the window in ``window`` (a
    :class:`~mppi_guidance_ros.core.path_window.PathWindow`); by default the polyline is the whole path."""

    J: object
    x0: float
    y0: float
    cell: float
    P: int
    cap: float
    wind: tuple
    waypoints: np.ndarray
    iterations: int
    seconds: float
    converged: bool
    path: np.ndarray = None
    window: object = None

    def __post_init__(self):
        if self.path is None:
            self.path = self.waypoints

    @property
    def shape(self):
        return tuple(int(n) for n in self.J.shape)

    def flat(self, xp=np, dtype=np.float64):
        """``J`` as a contiguous 1-D array of ``xp`` (the fused backends' layout: heading, x, y)."""
        key = (xp.__name__, np.dtype(dtype).str)
        cache = self.__dict__.setdefault("_flat", {})
        if key not in cache:
            cache[key] = xp.ascontiguousarray(xp.asarray(self.J, dtype=dtype).ravel())
        return cache[key]

    def lookup(self, px, py, psi):
        """``J`` at states ``(px, py, psi)`` (any broadcastable shapes; NumPy or CuPy): bilinear in
        ``x, y``, linear in ``psi``; :attr:`cap` outside the grid."""
        xp = get_array_module(px)
        dt = getattr(px, "dtype", None)
        J = self.flat(xp, dt if dt is not None and np.issubdtype(dt, np.floating) else np.float64)
        P, nx, ny = self.shape
        fi = (px - self.x0) / self.cell
        fj = (py - self.y0) / self.cell
        inside = (fi >= 0) & (fi <= nx - 1) & (fj >= 0) & (fj <= ny - 1)
        fi = xp.clip(fi, 0.0, nx - 1.000001)
        fj = xp.clip(fj, 0.0, ny - 1.000001)
        i = fi.astype(xp.int64)
        j = fj.astype(xp.int64)
        a = fi - i
        b = fj - j
        fk = xp.mod(psi, 2 * math.pi) * (P / (2 * math.pi))
        k = xp.floor(fk)
        c = fk - k
        k = k.astype(xp.int64) % P
        k1 = (k + 1) % P

        def plane(kk):
            base = kk * (nx * ny) + i * ny + j
            return ((1 - a) * (1 - b) * xp.take(J, base) + a * (1 - b) * xp.take(J, base + ny)
                    + (1 - a) * b * xp.take(J, base + 1) + a * b * xp.take(J, base + ny + 1))

        v = (1 - c) * plane(k) + c * plane(k1)
        return xp.where(inside, v, self.cap)

    def policy(self, x: float, y: float, psi: float, wind, airspeed: float, a_max: float) -> float | None:
        """The grid's own control at ``(x, y, psi)`` [m/s^2]: of the value iteration's controls
        ``m a_max / 2`` (:data:`CONTROLS`), the one whose step (the grid's ``dt``, in the wind ``wind``)
        reaches the lowest ``J``; ties go to the smallest turn. Greedy on ``J``, it flies the minimax
        manoeuvre that the grid prices (to about a cell: ``J`` is interpolated). ``None`` where every
        step reaches :attr:`cap` (off the grid, or no flight from there reaches the exit inside it: the
        grid knows nothing there). (:func:`grid_policies`: the same for many grids at once.)"""
        P = self.shape[0]
        dt = 2 * (2 * math.pi / P) * airspeed / a_max
        a = _POLICY_CONTROLS * (a_max / 2)   # 0 first, then +-1, +-2
        n = a.shape[0]
        nx_, ny_, npsi = step(np.full(n, float(x)), np.full(n, float(y)), np.full(n, float(psi)), a,
                              float(wind[0]), float(wind[1]), airspeed, dt)
        J = to_numpy(self.lookup(nx_, ny_, npsi))
        best = int(np.argmin(J))
        return None if J[best] >= self.cap else float(a[best])


_POLICY_CONTROLS = np.array(sorted(CONTROLS, key=abs), dtype=float)   # ValueGrid.policy's order: 0, then +-1, +-2
_POLICY_CONTROLS.setflags(write=False)


_CORNERS = (np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1]))   # a cell's corners: base + ny * first + second


def _constants(grids) -> np.ndarray:
    """(A, 7) float64: each grid's ``P, nx, ny, x0, y0, cell, cap`` (kept on the grid: they never change)."""
    rows = []
    for g in grids:
        c = g.__dict__.get("_constants")
        if c is None:
            c = g.__dict__["_constants"] = (*g.shape, float(g.x0), float(g.y0), float(g.cell), float(g.cap))
        rows.append(c)
    return np.array(rows, dtype=np.float64)


def lookup_grids(grids, px, py, psi, constants=None):
    """``J`` of ``grids[f]`` (A :class:`ValueGrid` s) at the states of row f of ``px, py, psi`` (A, k) float
    NumPy arrays: row f is ``grids[f].lookup(px[f], py[f], psi[f])`` bit for bit (the same operations in the same
    order, each grid's numbers a column), with one gather per distinct grid array instead of a lookup each.
    ``constants``: :func:`_constants` of the grids, where the caller has them."""
    if not len(grids):
        return np.zeros(np.shape(px))
    C = _constants(grids) if constants is None else constants
    Pf, nxf, nyf = C[:, 0:1], C[:, 1:2], C[:, 2:3]
    P, nx, ny = (C[:, 0:3].astype(np.int64)[:, i:i + 1] for i in range(3))
    fi = (px - C[:, 3:4]) / C[:, 5:6]
    fj = (py - C[:, 4:5]) / C[:, 5:6]
    inside = (fi >= 0) & (fi <= nxf - 1) & (fj >= 0) & (fj <= nyf - 1)
    fi = np.clip(fi, 0.0, nxf - 1.000001)
    fj = np.clip(fj, 0.0, nyf - 1.000001)
    i = fi.astype(np.int64)
    j = fj.astype(np.int64)
    a = fi - i
    b = fj - j
    fk = np.mod(psi, 2 * math.pi) * (Pf / (2 * math.pi))
    k = np.floor(fk)
    c = fk - k
    k = k.astype(np.int64) % P
    k1 = (k + 1) % P
    ij = i * ny + j
    plane = nx * ny
    base = np.stack([k * plane + ij, k1 * plane + ij], axis=1)       # (A, 2, k): the two heading planes
    idx = base[:, :, None, :] + (ny * _CORNERS[0] + _CORNERS[1])[:, None, :, None]   # (A, 2, 4, k)
    vals = np.empty(idx.shape, dtype=px.dtype if np.issubdtype(px.dtype, np.floating) else np.float64)
    rows = {}
    for f, g in enumerate(grids):   # the flights that share a grid's array gather from it at once
        rows.setdefault(id(g.J), (g, []))[1].append(f)
    for g, fs in rows.values():
        J = g.flat(np, vals.dtype)
        if len(fs) == 1:
            np.take(J, idx[fs[0]], out=vals[fs[0]])
        else:
            vals[fs] = np.take(J, idx[fs])
    a1, b1 = (1 - a)[:, None], (1 - b)[:, None]
    a, b = a[:, None], b[:, None]
    p = a1 * b1 * vals[:, :, 0] + a * b1 * vals[:, :, 1] + a1 * b * vals[:, :, 2] + a * b * vals[:, :, 3]   # (A, 2, k)
    v = (1 - c) * p[:, 0] + c * p[:, 1]
    return np.where(inside, v, C[:, 6:7])


_STEPS = {}


def _policy_steps(P, airspeed: float, a_max: float):
    """``(a, dt, h, h / 2, arc)`` of :meth:`ValueGrid.policy`'s steps for grids of ``P`` (A,) heading cells:
    the controls (5,), and as (A, 1) / (A, 5) the grid's ``dt`` and :func:`~mppi_guidance_ros.core.dynamics.step`'s
    heading change ``h``, its half and the arc ``V dt sinc`` (what does not depend on the state; the same
    operations)."""
    out = []
    for p in P.tolist():
        key = (p, airspeed, a_max)
        if key not in _STEPS:
            dt = 2 * (2 * math.pi / p) * airspeed / a_max
            a = _POLICY_CONTROLS * (a_max / 2)
            h = a * (dt / airspeed)
            _STEPS[key] = (dt, h, 0.5 * h, airspeed * dt * _sinc_half(h, np))
        out.append(_STEPS[key])
    return (_POLICY_CONTROLS * (a_max / 2), np.array([o[0] for o in out])[:, None],
            *(np.stack([o[i] for o in out]) for i in (1, 2, 3)))


def grid_policies(grids, state, wind, airspeed: float, a_max: float) -> list:
    """:meth:`ValueGrid.policy` of ``grids[f]`` (A :class:`ValueGrid` s) at ``state[f]`` (A, 3) in ``wind[f]``
    (A, 2), for all at once: the same commands (or ``None``), bit for bit."""
    if not len(grids):
        return []
    state = np.asarray(state, dtype=np.float64).reshape(-1, 3)
    wind = np.asarray(wind, dtype=np.float64).reshape(-1, 2)
    C = _constants(grids)
    a, dt, h, half, arc = _policy_steps(C[:, 0], float(airspeed), float(a_max))
    x, y, psi = state[:, 0:1], state[:, 1:2], state[:, 2:3]
    mid = psi + half   # dynamics.step's operations, its state-free ones kept per grid (_policy_steps)
    nx_ = x + arc * np.cos(mid) + wind[:, 0:1] * dt
    ny_ = y + arc * np.sin(mid) + wind[:, 1:2] * dt
    J = lookup_grids(grids, nx_, ny_, psi + h, C)
    best = np.argmin(J, axis=1)
    low = J[np.arange(len(grids)), best]
    return [None if low[f] >= C[f, 6] else float(a[best[f]]) for f in range(len(grids))]


class PeakOnly:
    """The term's stand-in while the path's first grid is computed: ``J = 0`` everywhere, so that the
    term is ``w N max_t d_t``, the largest path distance of the rollout itself (up to completion).
    Backends recognise the one instance, :data:`PEAK_ONLY`."""

    def lookup(self, px, py, psi):
        return get_array_module(px).zeros_like(px)

    def __repr__(self):
        return "PEAK_ONLY"


PEAK_ONLY = PeakOnly()


def final_circle(path, radius: float):
    """The exit set of a mission: within ``radius`` (the look-ahead, the completion rule of
    :mod:`~mppi_guidance_ros.core.path`) of the final waypoint."""
    fx, fy = (float(v) for v in path.waypoints[-1])

    def mask(X, Y):
        return (X - fx) ** 2 + (Y - fy) ** 2 <= radius * radius

    return mask


def check_grid_size(path, settings: CostToGoSettings) -> None:
    """Raises :class:`ConfigError` where the grid of ``path`` would exceed ``max_cells``."""
    P, nx, ny = grid_shape(path, settings)
    if P * nx * ny > settings.max_cells:
        raise ConfigError(f"cost_to_go: the path's grid needs {P * nx * ny} cells ({nx} x {ny} x {P} at "
                          f"{settings.cell} m, {settings.heading_cell} deg), more than max_cells "
                          f"{settings.max_cells}; raise cost_to_go.cell or max_cells")


GRID_TOL = 1e-4   # [m] the value iteration stops when no value of the grid moves by more than this


def value_grid(path, wind, airspeed: float, a_max: float, look_ahead: float, settings: CostToGoSettings,
               xp=np) -> ValueGrid:
    """The cost-to-go grid of ``path`` in ``wind`` for the MPPI term (exit: the final waypoint's
    look-ahead circle). Raises :class:`ConfigError` where the grid would exceed ``max_cells``.
    (:func:`~mppi_guidance_ros.core.value_batch.value_grids_cuda` computes many at once on a GPU: the same grids.)"""
    check_grid_size(path, settings)
    sol = minimax_value(path, wind, airspeed, a_max, final_circle(path, look_ahead), settings.cell,
                        settings.heading_cell, settings.margin, settings.distance_weight, settings.max_time,
                        tol=GRID_TOL, xp=xp)
    J = xp.where(sol.J >= BIG, float(settings.margin), sol.J).astype(xp.float32)   # (the iteration keeps J <= BIG)
    return grid_of(J, float(sol.xs[0]), float(sol.ys[0]), path, wind, settings, sol.iterations, sol.seconds,
                   sol.converged)


def grid_of(J, x0: float, y0: float, path, wind, settings: CostToGoSettings, iterations: int, seconds: float,
            converged: bool) -> ValueGrid:
    """The :class:`ValueGrid` of a solved iteration: ``J`` (P, nx, ny) float32 with the unreachable values at the
    cap (``margin``), its origin ``(x0, y0)``."""
    return ValueGrid(J, x0, y0, settings.cell, J.shape[0], float(settings.margin), (float(wind[0]), float(wind[1])),
                     path.waypoints.copy(), iterations, seconds, converged)


def _solve_job(waypoints, wind, airspeed, a_max, look_ahead, settings):
    """One grid of :class:`ValueProvider` (NumPy): in its worker process (the grid comes back pickled), or
    in the caller's in lockstep mode."""
    from .path import Path  # noqa: PLC0415

    return value_grid(Path(waypoints), wind, airspeed, a_max, look_ahead, settings)
