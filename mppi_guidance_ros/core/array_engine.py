"""MPPI's array arithmetic (NumPy or CuPy) for A flights at once, time-major ``(N, A, K)``.

One iteration of Algorithm 1 (core/mppi.py) for A flights of K samples each: the noise, the perturbed and
clipped controls, the rollouts (eqs. 1-3) with the virtual target inside them, the modified costs (eqs. 7-8,
with the completion rule and the cost-to-go term), the weights and the update (eq. 6), the command the vehicle
flies and the warm-start shift. :class:`~mppi_guidance_ros.core.mppi.MPPI`'s array backend runs it with A = 1;
the campaign's CPU engine and the controller's fleet mode on the CPU with A flights
(:class:`~mppi_guidance_ros.core.campaign.engine.CpuBatchedMPPI`).

Shapes: sequences ``U`` (A, N); noise and perturbations (N, A, K); costs and weights (A, K). A per-flight value
(a state component, the wind estimate, the target, nu, lambda, sigma) is a column ``(A, 1)`` of them, or one
number for every flight (the array backend passes numbers). The flights of one call share the sizes, the
control step, ``a_max``, ``plan_margin``, the control weight, the cost model and the path; each flight has its own
cost-to-go grid.

Flight f of a batch is computed exactly as it is alone (a batch's flight equals the array backend's, bit for
bit): the rollouts and their costs lay the flights' samples side by side, ``(N, A K)`` (a per-flight value
repeated over its samples), where every operation is elementwise or along time, so that with A = 1 they run on
the single flight's ``(N, K)`` arrays, reductions and scans included; the weights, the effective sample size and
the matrix products (``u.u``, ``u.du``, ``du w``: one BLAS call each) are per flight.
"""

from __future__ import annotations

import numpy as np

from .backend import get_array_module
from .cost_to_go import PEAK_ONLY, ValueGrid, lookup_grids
from .dynamics import rollout
from .path import LEG_WINDOW, advance_target, nearest_segment, window_start


def draw_noise(rngs, sigma, shape, saturated=None, dtype=np.float64, correlation: float = 0.0):
    """The noise ``(N, A, K)`` of the flights whose generators are ``rngs`` (one each, in flight order):
    ``standard_normal((N, K))`` of each generator times ``sigma`` (a number or a column), with ``correlation``
    c the autoregression :func:`correlate` along time; with ``saturated`` ``(N, n)``
    (:func:`~mppi_guidance_ros.core.mppi.saturated_columns`) the first n samples of every flight are those
    instead."""
    if len(rngs) == 1:
        noise = rngs[0].standard_normal(shape, dtype=dtype)[:, None, :]
    else:
        draws = [r.standard_normal(shape, dtype=dtype) for r in rngs]
        noise = get_array_module(draws[0]).stack(draws, axis=1)
    noise *= sigma
    if correlation:
        correlate(noise, correlation)
    if saturated is not None:
        noise[:, :, :saturated.shape[1]] = saturated[:, None, :]
    return noise


def correlate(noise, c: float):
    """Smoothed sampling, in place on white noise ``(N, ...)``: ``e_0 = n_0``, ``e_t = c e_(t-1) + sqrt(1 - c^2)
    n_t`` (a first-order autoregression along time: the same variance, correlation ``c^k`` k steps apart)."""
    b = innovation_weight(c)
    for t in range(1, noise.shape[0]):
        noise[t] = c * noise[t - 1] + b * noise[t]
    return noise


def innovation_weight(c: float) -> float:
    """The weight ``sqrt(1 - c^2)`` of each fresh draw in :func:`correlate`'s autoregression."""
    return (1.0 - c * c) ** 0.5


def model_fields(config) -> dict:
    """The fused kernels' fields of the rollouts' model of an :class:`~mppi_guidance_ros.core.mppi.MPPIConfig`
    (the jit's and the CUDA kernel's, one packing): ``roll`` (the roll model on), ``roll_k``, ``roll_rate``,
    ``roll_max`` (:meth:`~mppi_guidance_ros.core.vehicle.RollDynamics.step_constants`) and the smoothed
    sampling's ``nz_c``, ``nz_b`` (:func:`correlate`)."""
    veh = config.rollout_vehicle
    k, rate, bank = veh.step_constants(config.control_dt)
    c = config.noise_correlation
    return dict(roll=int(veh.active), roll_k=k, roll_rate=rate, roll_max=bank, nz_c=c, nz_b=innovation_weight(c))


def rollout_peak(pa, start, px, py, done, substeps: int, lo=None, hi=None):
    """The largest path distance of every rollout up to and including its completing step, measured at
    ``substeps`` points of each step's chord: ``f = 1/n, ..., 1`` of the way from the previous state
    (``start = (x0, y0)`` before step 0: numbers, or arrays of a step's shape) to the step's state
    ``(px, py)`` (N, ...); returns ``px.shape[1:]``. ``substeps = 1``: at the states alone. The distance has
    a kink on the bisector inside a corner, which a step of 0.85 m (17 m/s over the ground, 0.05 s) crosses
    between its samples: measured at the samples alone, the corner cut the optimiser prefers is one whose kink
    falls between them (``core/cost_to_go``, "The peak between samples"). The chord is within a centimetre of
    the arc there (sagitta ``l^2 / 8 R``). The fused backends (jit, kernel) skip a chord whose ends have the
    same nearest segment: the distance to one segment is convex along it, so nothing between the ends is above
    them, and the peak is the same (so does this function on NumPy rollouts (N, K)). ``lo``, ``hi`` (N, ...): each
    step's nearest-leg window (its state and
    the chord to it measure against segments ``lo..hi``; :func:`~mppi_guidance_ros.core.path.nearest_segment`)."""
    xp = get_array_module(px)
    before = (xp.cumsum(done, axis=0) - done) == 0   # up to and including the completing step
    skip = substeps > 1 and xp is np and px.ndim == 2   # NumPy: only the chords whose ends' nearest segments differ
    d, near = nearest_segment(pa, px, py, index="first" if skip else False, lo=lo, hi=hi)
    peak = (d * before).max(axis=0)
    if substeps > 1:
        qx, qy = xp.empty_like(px), xp.empty_like(py)   # the states before each step
        qx[0], qy[0] = start[0], start[1]
        qx[1:], qy[1:] = px[:-1], py[:-1]
        if skip:   # (N, K): the chords to evaluate, gathered; the start's nearest segment counts as unknown
            t_i, k_i = np.nonzero(np.concatenate([np.ones((1, near.shape[1]), bool), near[1:] != near[:-1]]))
            px, py, qx, qy, before = px[t_i, k_i], py[t_i, k_i], qx[t_i, k_i], qy[t_i, k_i], before[t_i, k_i]
            pa = pa.select(k_i)   # each chord measures against its sample's path
            if lo is not None:
                lo, hi = lo[t_i, k_i], hi[t_i, k_i]
        for i in range(1, substeps):
            f = i / substeps
            d = nearest_segment(pa, qx + f * (px - qx), qy + f * (py - qy), index=False, lo=lo, hi=hi)[0]
            if skip:
                np.maximum.at(peak, k_i, d * before)
            else:
                peak = xp.maximum(peak, (d * before).max(axis=0))
    return peak


def peak_to_go(pa, start, px, py, psi, done, substeps: int, value_grid, lo=None, hi=None):
    """``max(peak, J(x_N))`` per rollout: the path distance's peak up to the completing step
    (:func:`rollout_peak`, from ``start``), or the cost-to-go ``value_grid`` at the last state where the
    rollout has not completed the mission. ``value_grid``: one grid, or a list of one per flight (flights'
    samples side by side, ``(N, A K)``), ``None`` for a flight whose term is off (its entries are 0)."""
    xp = get_array_module(px)
    peak = rollout_peak(pa, start, px, py, done, substeps, lo, hi)
    if not isinstance(value_grid, list):
        jn = value_grid.lookup(px[-1], py[-1], psi[-1])
        return xp.maximum(peak, xp.where(done.any(axis=0), 0.0, jn))
    k = px.shape[1] // len(value_grid)
    if xp is not np:
        out = xp.zeros_like(peak)
        for f, g in enumerate(value_grid):
            if g is not None:
                sl = slice(f * k, (f + 1) * k)
                jn = g.lookup(px[-1, sl], py[-1, sl], psi[-1, sl])
                out[sl] = xp.maximum(peak[sl], xp.where(done[:, sl].any(axis=0), 0.0, jn))
        return out
    # NumPy: the flights' grids looked up together (lookup_grids: each row as its grid's lookup)
    a = len(value_grid)
    jn = np.zeros((a, k), dtype=px.dtype)
    rows = [f for f, g in enumerate(value_grid) if isinstance(g, ValueGrid)]
    if rows:
        last = (px[-1].reshape(a, k)[rows], py[-1].reshape(a, k)[rows], psi[-1].reshape(a, k)[rows])
        jn[rows] = lookup_grids([value_grid[f] for f in rows], *last)
    for f, g in enumerate(value_grid):
        if g is not None and g is not PEAK_ONLY and not isinstance(g, ValueGrid):   # (PEAK_ONLY: J = 0)
            sl = slice(f * k, (f + 1) * k)
            jn[f] = g.lookup(px[-1, sl], py[-1, sl], psi[-1, sl])
    on = np.array([g is not None for g in value_grid])
    out = np.maximum(peak, np.where(done.any(axis=0), 0.0, jn.reshape(-1)))
    return np.where(np.repeat(on, k), out, 0.0)


def rollout_costs(U, noise, state, target, wind, nu, config, cost, pa, airspeed: float, look_ahead: float,
                  value_grid=None, a0=0.0, u_prev=0.0):
    """Modified costs ``S`` (A, K), effective perturbations ``du`` (N, A, K) and the rollouts' positions
    ``(px, py)`` (N, A, K) of the sequences ``U`` (A, N) under ``noise`` (N, A, K), from ``state = (x0, y0,
    psi0)``, the virtual targets ``target = (seg, s)`` and the wind estimates ``wind = (wx, wy)`` (each a number
    or a column), ``nu`` a number or a column.

    The samples clip to the plan's bound ``a_plan``, which gives ``du`` (the update and the control cost), and
    the rollouts fly them clipped to ``a_max`` (``plan_margin``, :meth:`MPPI.rollout_costs`). The wind
    estimate is held over the horizon; the virtual target advances inside every rollout (segment switches
    included); with ``cost.cost_to_go`` and a ``value_grid`` (or one per flight, :func:`peak_to_go`) the term
    ``w N max(peak, J(x_N))``. With the
    rollouts' vehicle of ``config`` (``roll_*``) the commands are flown through its roll dynamics from the
    accelerations ``a0`` flown now (a number or a column); the cost terms price the commands (the command-rate
    term from ``u_prev``, the command given last: a number or a column).
    """
    xp = get_array_module(noise)
    c, cm = config, cost
    n, a, k = noise.shape
    ut = U.T[:, :, None]                      # (N, A, 1)
    a_plan = c.a_plan
    v = xp.clip(noise + ut, -a_plan, a_plan)
    du = v - ut                               # the plan's perturbation (eq. 6 and the control cost)
    if c.plan_margin:
        v = xp.clip(v, -c.a_max, c.a_max)     # what the vehicle can fly (plan_margin)
    v = v.reshape(n, a * k)                   # the flights' samples side by side
    x0, y0, psi0, wx, wy, seg0, s0 = (_per_sample(x, k, xp) for x in (*state, *wind, *target))
    veh = c.rollout_vehicle
    flown = veh.flown_sequence(_per_sample(a0, k, xp), v, c.control_dt) if veh.active else v
    px, py, psi = rollout(x0, y0, psi0, flown, wx, wy, airspeed, c.control_dt, a_bound=c.a_max)
    # Virtual target inside every rollout (sequential in time, batched over samples).
    seg = xp.empty(a * k, dtype=xp.int64)
    seg[...] = seg0
    s = xp.empty(a * k, dtype=noise.dtype)
    s[...] = s0
    segs = xp.empty((n, a * k), dtype=xp.int64)
    ss = xp.empty((n, a * k), dtype=noise.dtype)
    for t in range(n):
        seg, s = advance_target(pa, px[t], py[t], seg, s, look_ahead)
        segs[t] = seg
        ss[t] = s
    tx = pa.take(pa.start[:, 0], segs) + ss * pa.take(pa.direction[:, 0], segs)
    ty = pa.take(pa.start[:, 1], segs) + ss * pa.take(pa.direction[:, 1], segs)
    lo = window_start(pa, segs, ss, LEG_WINDOW * look_ahead)          # the nearest-leg window: lo..segs
    q = cm.stage(pa, px, py, psi, tx, ty, segs, v, wind=(wx, wy), lo=lo,
                 accel_prev=_per_sample(u_prev, k, xp))   # (N, A K)
    # Task completion inside the rollout: once the target sits on the final waypoint and the UAV is within
    # R_la of it, the task is over: costs stop there (as in the truth loop, which ends the run there) or hold
    # the completing step's (cost.completion).
    done = (segs == pa.last) & (ss >= pa.l_last) & ((px - pa.fx) ** 2 + (py - pa.fy) ** 2 <= look_ahead ** 2)
    if xp is not np or done.any():  # (no device sync on CuPy)
        q = cm.complete_mask(q, done, xp)
    S = q.sum(axis=0)
    if cm.terminal_weight:
        S = S + cm.terminal_weight * q[-1]
    if cm.cost_to_go and value_grid is not None and not (isinstance(value_grid, list) and
                                                         all(g is None for g in value_grid)):
        S = S + cm.cost_to_go * n * peak_to_go(pa, (x0, y0), px, py, psi, done,
                                               cm.cost_to_go_settings.peak_substeps, value_grid, lo, segs)
    S = S.reshape(a, k)
    r = c.control_weight
    if r:
        uu, udu = xp.empty((a, 1), dtype=U.dtype), xp.empty((a, k), dtype=du.dtype)
        for f in range(a):
            uu[f] = U[f] @ U[f]
            udu[f] = U[f] @ du[:, f, :]
        dd = du.reshape(n, a * k)
        S = S + r * (0.5 * uu + 0.5 * (1.0 - 1.0 / nu) * (dd * dd).sum(axis=0).reshape(a, k) + udu)
    return S, du, px.reshape(n, a, k), py.reshape(n, a, k)


def _per_sample(value, k: int, xp):
    """A per-flight value for the flights' samples side by side: a number as it is, a column (A, 1) repeated
    over each flight's k samples, (A k,)."""
    return xp.repeat(value.reshape(-1), k) if hasattr(value, "shape") else value


def _of_flight(value, f: int):
    """Flight f's entry of a per-flight value (a number, or a column (A, 1))."""
    return value[f, 0] if hasattr(value, "shape") else value


def weights(S, lam: float):
    """The weights (K,) of one flight's costs ``S`` (K,) at temperature ``lam``: ``exp(-(S - min S) / lambda)``
    normalised (the min-cost baseline: no underflow)."""
    xp = get_array_module(S)
    w = xp.exp(-(S - S.min()) / lam)
    return w / w.sum()


def update(U, du, S, lam):
    """Eq. 6 with the min-cost baseline, per flight: ``(U + du w, w)`` for ``U`` (A, N), ``du`` (N, A, K),
    ``S`` (A, K) and the temperatures ``lam`` (a number or a column); ``w`` (A, K)."""
    xp = get_array_module(U)
    step = xp.empty_like(U)
    if xp is np:   # the weights of all flights at once: each row as weights() of its flight
        w = np.ascontiguousarray(S)
        w = np.exp(-(w - w.min(axis=1, keepdims=True)) / lam)
        w = w / w.sum(axis=1, keepdims=True)
    else:
        w = xp.empty_like(S)
        for f in range(U.shape[0]):
            w[f] = weights(S[f], _of_flight(lam, f))
    for f in range(U.shape[0]):
        step[f] = du[:, f, :] @ w[f]
    return U + step, w


def effective_sample_size(w):
    """``1 / sum w^2`` of one flight's weights (K,): between 1 (one sample carries the update) and K."""
    return 1.0 / get_array_module(w).sum(w * w)


def effective_sample_sizes(w):
    """:func:`effective_sample_size` of every flight's weights ``w`` (A, K) NumPy, (A,): each the same number."""
    w = np.ascontiguousarray(w)
    return 1.0 / (w * w).sum(axis=1)


def flyable(U, a_max: float):
    """A copy of plans ``U`` (..., N) as the vehicle flies them: clipped to ``a_max`` (a plan may exceed it by
    ``plan_margin``, and a weighted mean of full turns by a rounding)."""
    return get_array_module(U).clip(U, -a_max, a_max)


def shift(U):
    """The warm start of plans ``U`` (..., N): the applied command dropped, the last one repeated."""
    return get_array_module(U).concatenate([U[..., 1:], U[..., -1:]], axis=-1)
