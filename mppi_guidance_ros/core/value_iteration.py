"""The cost-to-go's value iteration (module :mod:`~mppi_guidance_ros.core.cost_to_go` says what it computes and why):
the grid's axes, :func:`minimax_value` and the bilinear look-up of one point.

On the CPU with numba each sweep is one fused loop on one thread (:func:`~mppi_guidance_ros.core.jit.value_sweep.sweep`): the same
float64 operations in the same order as the NumPy sweep below, so the same grid to the last bit, without the NumPy
sweep's temporaries (``benchmarks/bench_cost_to_go.py`` measures both).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .backend import to_numpy
from .dynamics import step

BIG = 1e3  # "unreachable" inside the iteration (finite, so that bilinear weights of 0 stay exact)
CONTROLS = (-2, -1, 0, 1, 2)  # the controls, in heading cells per step (a = m a_max / 2)
FUSED = True   # the fused sweep where numba imports (false: the NumPy sweep; the tests compare the two)


def _fused_sweep():
    """The fused sweep, or ``None`` (numba is imported on first use: importing this module does not need it)."""
    if not FUSED:
        return None
    from .jit.numba_env import NUMBA_OK  # noqa: PLC0415

    if not NUMBA_OK:
        return None
    from .jit.value_sweep import sweep  # noqa: PLC0415

    return sweep


@dataclass
class ValueSolution:
    """What :func:`minimax_value` computes: ``J`` (P, nx, ny) over ``xs`` x ``ys`` x ``P`` headings
    (cell ``k`` is ``psi = k dpsi``), ``T`` the iteration at which each value last fell (the steps of
    the quickest flight that gets about that value), the step ``dt`` and the controls' moves
    ``[(cells turned, x shift (P,), y shift (P,)) in cells]``."""

    J: object
    T: object
    xs: np.ndarray
    ys: np.ndarray
    dpsi: float
    dt: float
    moves: list
    iterations: int
    seconds: float
    converged: bool


def grid_axes(path, cell: float, margin: float):
    """The grid's points ``(xs, ys)``: the path's bounding box plus ``margin`` [m], every ``cell`` [m]."""
    lo = path.waypoints.min(axis=0) - margin
    hi = path.waypoints.max(axis=0) + margin
    return np.arange(lo[0], hi[0] + 0.5 * cell, cell), np.arange(lo[1], hi[1] + 0.5 * cell, cell)


def _fused_tables(moves, P: int, eps_dt):
    """The fused sweep's per-control, per-heading tables: whole-cell moves, bilinear weights (the NumPy sweep's
    products, elementwise: the same float64 operations), heading shifts and the distance charge per heading."""
    ax = np.array([m[1] for m in moves], dtype=np.float64).reshape(len(moves), P)
    ay = np.array([m[2] for m in moves], dtype=np.float64).reshape(len(moves), P)
    fi, fj = np.floor(ax), np.floor(ay)
    fx, fy = ax - fi, ay - fj
    w00, w10 = (1 - fx) * (1 - fy), fx * (1 - fy)
    w01, w11 = (1 - fx) * fy, fx * fy
    shift = np.array([m[0] for m in moves], dtype=np.int64)
    eps = np.zeros(P) if eps_dt is None else np.ascontiguousarray(np.asarray(eps_dt).reshape(P))
    return eps, fi.astype(np.int64), fj.astype(np.int64), w00, w10, w01, w11, shift


@dataclass
class SweepProblem:
    """What every sweep of one grid's value iteration reads (:func:`sweep_problem`): the grid's points ``xs``,
    ``ys``, the path distance ``d`` (nx, ny) and the exit set ``ex`` (nx, ny) on them, ``P`` heading cells of
    ``dpsi``, the step ``dt``, the controls' ``moves`` (as :class:`ValueSolution`'s), the padding ``B`` [cells]
    that holds every move, the distance charge of one step per heading cell ``eps_dt`` (P,) (``None``: no charge)
    and the iteration limit ``max_it``."""

    xs: np.ndarray
    ys: np.ndarray
    d: np.ndarray
    ex: np.ndarray
    P: int
    dpsi: float
    dt: float
    moves: list
    B: int
    eps_dt: np.ndarray | None
    max_it: int

    def tables(self):
        """The fused sweep's per-control, per-heading tables (:func:`_fused_tables`)."""
        return _fused_tables(self.moves, self.P, self.eps_dt)


def sweep_problem(path, wind, airspeed: float, a_max: float, exit_mask, cell: float, heading_cell_deg: float,
                  margin: float, distance_weight: float = 0.0, max_time: float = 120.0,
                  distances: bool = True) -> SweepProblem:
    """The grid, distances, exit set and moves of :func:`minimax_value`'s iteration (its arguments); with
    ``distances`` false ``d`` and ``ex`` are left ``None`` (the GPU computes them: core/value_batch.py)."""
    wx, wy = float(wind[0]), float(wind[1])
    xs, ys = grid_axes(path, cell, margin)
    d = ex = None
    if distances:
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        d = path.distance(X.ravel(), Y.ravel()).reshape(X.shape)
        ex = np.asarray(exit_mask(X, Y), dtype=bool)
    P = int(round(360.0 / heading_cell_deg))
    dpsi = 2 * math.pi / P
    dt = 2 * dpsi * airspeed / a_max          # a_max turns two heading cells per step
    psis = np.arange(P) * dpsi
    moves = []
    for m in CONTROLS:
        dx, dy, _ = step(np.zeros(P), np.zeros(P), psis, m * a_max / 2, wx, wy, airspeed, dt)
        moves.append((m, dx / cell, dy / cell))
    B = int(math.ceil((airspeed + math.hypot(wx, wy)) * dt / cell)) + 2
    # the charge of one step: epsilon times the ground distance flown (heading cell k, constant wind)
    vg = np.hypot(airspeed * np.cos(psis) + wx, airspeed * np.sin(psis) + wy)
    eps_dt = (distance_weight * dt) * vg if distance_weight else None
    return SweepProblem(xs, ys, d, ex, P, dpsi, dt, moves, B, eps_dt, int(max_time / dt))


def minimax_value(path, wind, airspeed: float, a_max: float, exit_mask, cell: float, heading_cell_deg: float,
                  margin: float, distance_weight: float = 0.0, max_time: float = 120.0, tol: float = 1e-5,
                  xp=np, watch=None, settle_time=None) -> ValueSolution:
    """Value iteration of ``J`` (module docstring) for ``path`` in the constant ``wind`` ``(w_x, w_y)``.

    ``exit_mask(X, Y)`` gives the exit set on the grid's points (boolean, NumPy). Iteration ``n``
    holds the best over flights that reach the exit within ``n`` steps, so values only fall; it stops
    when no value moves by more than ``tol``, after ``max_time`` seconds of flight, or (``watch`` a
    state ``(x, y, psi)`` on the heading grid and ``settle_time`` [s]) when that state's value has
    not moved for ``settle_time`` seconds of flight."""
    t0 = time.perf_counter()
    pb = sweep_problem(path, wind, airspeed, a_max, exit_mask, cell, heading_cell_deg, margin, distance_weight,
                       max_time)
    xs, ys, P, dpsi, dt, moves, B = pb.xs, pb.ys, pb.P, pb.dpsi, pb.dt, pb.moves, pb.B
    nx, ny = pb.d.shape
    dg = xp.asarray(pb.d)
    exg = xp.asarray(pb.ex)
    J = xp.full((P, nx, ny), BIG)
    J[:, exg] = dg[exg]
    Jp = xp.full((P, nx + 2 * B, ny + 2 * B), BIG)
    T = xp.where(exg[None], 0, 1 << 30).astype(xp.int32) * xp.ones((P, 1, 1), dtype=xp.int32)
    eps_dt = None if pb.eps_dt is None else xp.asarray(pb.eps_dt)[:, None, None]
    k0 = None
    if watch is not None:
        k0 = int(round(watch[2] / dpsi)) % P
    it, last, since, converged = 0, BIG, 0, False
    sweep = _fused_sweep() if xp is np else None
    fused = sweep is not None
    if fused:   # the same sweep as one fused loop (core/jit/value_sweep.py): the same grid to the last bit
        sw = _fused_tables(moves, P, eps_dt)
        new = np.empty_like(J)
    for it in range(1, pb.max_it + 1):
        Jp[:, B:B + nx, B:B + ny] = J
        if fused:
            change = float(sweep(Jp, J, new, T, dg, exg, *sw, B, BIG, it))
            J, new = new, J
        else:
            J, T, change = _numpy_sweep(Jp, J, T, dg, exg, eps_dt, moves, B, it, xp)
        if change < tol:
            converged = True
            break
        if k0 is not None and settle_time is not None:
            js = bilinear(J[k0], xs, ys, cell, watch[0], watch[1])
            since = 0 if js < last - tol else since + 1
            last = js
            if js < BIG and since * dt >= settle_time:
                break
    return ValueSolution(J, T, xs, ys, dpsi, dt, moves, it, time.perf_counter() - t0, converged)


def _numpy_sweep(Jp, J, T, dg, exg, eps_dt, moves, B: int, it: int, xp):
    """One sweep on arrays (NumPy or CuPy): ``(new J, T, largest change)``."""
    P, nx, ny = J.shape
    best = xp.full((P, nx, ny), BIG)
    for m, ax, ay in moves:
        for k in range(P):
            i0, j0 = int(math.floor(ax[k])), int(math.floor(ay[k]))
            fx, fy = ax[k] - i0, ay[k] - j0
            a, b = B + i0, B + j0
            src = Jp[(k + m) % P]
            v = ((1 - fx) * (1 - fy)) * src[a:a + nx, b:b + ny] \
                + (fx * (1 - fy)) * src[a + 1:a + 1 + nx, b:b + ny] \
                + ((1 - fx) * fy) * src[a:a + nx, b + 1:b + 1 + ny] \
                + (fx * fy) * src[a + 1:a + 1 + nx, b + 1:b + 1 + ny]
            xp.minimum(best[k], v, out=best[k])
    new = xp.maximum(dg[None], best)
    if eps_dt is not None:
        new = new + eps_dt
    new = xp.where(exg[None], dg[None], new)
    new = xp.minimum(new, BIG)
    change = float(xp.abs(new - J).max())
    T = xp.where(new < J - 1e-4, it, T)
    return new, T, change


def bilinear(Jk, xs, ys, cell, px, py):
    """``Jk`` (nx, ny) at one point ``(px, py)``, bilinear; :data:`BIG` off the grid."""
    fi, fj = (px - xs[0]) / cell, (py - ys[0]) / cell
    i, j = int(math.floor(fi)), int(math.floor(fj))
    if not (0 <= i < len(xs) - 1 and 0 <= j < len(ys) - 1):
        return BIG
    a, b = fi - i, fj - j
    c = to_numpy(Jk[i:i + 2, j:j + 2])
    return float((1 - a) * (1 - b) * c[0, 0] + a * (1 - b) * c[1, 0] + (1 - a) * b * c[0, 1] + a * b * c[1, 1])


