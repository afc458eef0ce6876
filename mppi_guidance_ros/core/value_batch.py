"""Many cost-to-go grids at once on a GPU: :func:`value_grids_cuda` gives, for a list of grid requests, what
:func:`~mppi_guidance_ros.core.cost_to_go.value_grid` gives for each (the same grids to the last bit: the kernel
``core/kernels/value_sweep.cu`` repeats the CPU sweep's float64 operations in their order), computed side by side.

A batch of random missions asks for thousands of grids (a grid per window of a path and wind estimate), each a few
dozen sweeps of up to a million cells; on the CPU that is seconds a grid. Here every sweep of every grid of a batch is
one launch, and a grid that has converged drops out of the next launch. The host prepares each grid's distances,
exit set and move tables (:func:`~mppi_guidance_ros.core.value_iteration.sweep_problem`, as the CPU does) and checks
how many grids still iterate every :data:`CHECK_EVERY` sweeps (the only synchronisation of the loop).

:class:`~mppi_guidance_ros.core.mppi_steps.GridMemo` with ``device="cuda"`` collects the grids a batched solver's
flights request and computes them in one call when the first is handed out (``cost_to_go.delay`` after its
request): every request made meanwhile is in that call.
"""

from __future__ import annotations

import time

import numpy as np

from .cost_to_go import GRID_TOL, check_grid_size, grid_of
from .validation import ConfigError
from .value_iteration import BIG, sweep_problem

VALUE_FILE = "value_sweep.cu"
CHECK_EVERY = 8            # sweeps between two looks at how many grids still iterate
MAX_BATCH_CELLS = 1 << 27  # cells of one call's grids on the device at once (two float64 buffers: 2 GiB)
THREADS = 256
GRID_DTYPE = np.dtype([("off", np.int64), ("off2", np.int64), ("P", np.int32), ("nx", np.int32),
                       ("ny", np.int32), ("tab", np.int32), ("eps", np.int32), ("max_it", np.int32),
                       ("state", np.int32), ("iters", np.int32), ("seg", np.int32), ("nseg", np.int32),
                       ("xo", np.int32), ("yo", np.int32)])   # struct VIGrid
_MODULE = {}


def value_source() -> str:
    """The CUDA source of the batched sweep (package data ``core/kernels/value_sweep.cu``)."""
    from .fused_params import package_source  # noqa: PLC0415

    return package_source(VALUE_FILE)


def _module():
    import cupy as cp  # noqa: PLC0415

    if "m" not in _MODULE:
        _MODULE["m"] = cp.RawModule(code=value_source(), options=("--std=c++17", "--fmad=false"))
    return _MODULE["m"]


class _Problem:
    """One request, prepared: the :class:`~mppi_guidance_ros.core.value_iteration.SweepProblem` and its tables."""

    def __init__(self, waypoints, wind, airspeed, a_max, look_ahead, settings):
        from .path import Path  # noqa: PLC0415

        self.path, self.wind, self.settings = Path(np.asarray(waypoints, dtype=float)), wind, settings
        check_grid_size(self.path, settings)
        self.pb = sweep_problem(self.path, wind, airspeed, a_max, None, settings.cell, settings.heading_cell,
                                settings.margin, settings.distance_weight, settings.max_time, distances=False)
        self.tables = self.pb.tables()   # eps (P,), i0, j0 (C, P), w00, w10, w01, w11 (C, P), shift (C,)
        self.nx, self.ny = len(self.pb.xs), len(self.pb.ys)
        self.n2, self.n = self.nx * self.ny, self.pb.P * self.nx * self.ny
        # the exit set (final_circle): within the look-ahead of the final waypoint
        self.fin = (*(float(v) for v in self.path.waypoints[-1]), float(look_ahead) * float(look_ahead))


def value_grids_cuda(jobs, check_every: int = CHECK_EVERY, max_cells: int = MAX_BATCH_CELLS) -> list:
    """The grids of ``jobs`` (a list of :func:`~mppi_guidance_ros.core.cost_to_go._solve_job`'s argument tuples
    ``(waypoints, wind, airspeed, a_max, look_ahead, settings)``) computed on the GPU: for each, the
    :class:`~mppi_guidance_ros.core.cost_to_go.ValueGrid` that :func:`~mppi_guidance_ros.core.cost_to_go.value_grid`
    computes, or the :class:`ConfigError` it raises (a grid over ``max_cells``). A grid's ``seconds`` is its share
    of its call's wall time. Jobs go to the device in calls of at most ``max_cells`` cells."""
    out = [None] * len(jobs)
    probs = []
    for q, job in enumerate(jobs):
        try:
            probs.append((q, _Problem(*job)))
        except ConfigError as exc:
            out[q] = exc
    chunk, cells = [], 0
    for q, p in probs:
        if chunk and (cells + p.n > max_cells or len(chunk) >= 65535):
            _solve(chunk, out, check_every)
            chunk, cells = [], 0
        chunk.append((q, p))
        cells += p.n
    if chunk:
        _solve(chunk, out, check_every)
    return out


def _solve(chunk, out, check_every: int) -> None:
    import cupy as cp  # noqa: PLC0415

    t0 = time.perf_counter()
    G = len(chunk)
    C = len(chunk[0][1].tables[-1])
    meta = np.zeros(G, GRID_DTYPE)
    off = off2 = tab = epo = seg = xo = yo = 0
    for g, (_, p) in enumerate(chunk):
        if len(p.tables[-1]) != C or not np.array_equal(p.tables[-1], chunk[0][1].tables[-1]):
            raise ValueError("value_grids_cuda: every grid of a call must take the same controls")
        ns = p.path.n_segments
        meta[g] = (off, off2, p.pb.P, p.nx, p.ny, tab, epo, p.pb.max_it, 0 if p.pb.max_it > 0 else 2, 0, seg, ns,
                   xo, yo)
        off, off2, tab, epo = off + p.n, off2 + p.n2, tab + C * p.pb.P, epo + p.pb.P
        seg, xo, yo = seg + ns, xo + p.nx, yo + p.ny
    axes = [cp.asarray(np.concatenate([getattr(p.pb, a) for _, p in chunk])) for a in ("xs", "ys")]
    segs = [cp.asarray(np.concatenate([a(p.path) for _, p in chunk])) for a in (
        lambda q: q.start[:, 0], lambda q: q.start[:, 1], lambda q: q.direction[:, 0], lambda q: q.direction[:, 1],
        lambda q: q.length)]
    fin = cp.asarray(np.array([p.fin for _, p in chunk], dtype=np.float64).ravel())
    eps = np.concatenate([p.tables[0] for _, p in chunk])
    # the (control, heading) tables of grid g start at its tab: control c, heading k at tab + c P + k
    tabs = [np.concatenate([p.tables[t].ravel() for _, p in chunk]) for t in range(1, 7)]
    m = _module()
    prep, sweep, finish, init, outk = (m.get_function(n) for n in ("vi_prep", "vi_sweep", "vi_finish", "vi_init",
                                                                   "vi_out"))
    top = int(meta["max_it"].max())
    d_meta = cp.asarray(meta.view(np.uint8))
    d_dg, d_ex, d_eps = cp.empty(int(off2), dtype=cp.float64), cp.empty(int(off2), dtype=cp.uint8), cp.asarray(eps)
    d_i0, d_j0 = (cp.asarray(a.astype(np.int32)) for a in tabs[:2])
    d_w = [cp.asarray(a.astype(np.float64)) for a in tabs[2:]]
    d_shift = cp.asarray(np.asarray(chunk[0][1].tables[-1], dtype=np.int32))
    A = cp.empty(int(off), dtype=cp.float64)
    B = cp.empty(int(off), dtype=cp.float64)
    change = cp.zeros(G, dtype=cp.uint64)
    alive = cp.zeros(top + 2, dtype=cp.int32)
    bx = max(1, min(1024, -(-int((meta["P"].astype(np.int64) * meta["nx"] * meta["ny"]).max()) // (THREADS * 4))))
    big = np.float64(BIG)
    bx2 = max(1, min(1024, -(-int((meta["nx"].astype(np.int64) * meta["ny"]).max()) // THREADS)))
    prep((bx2, G), (THREADS,), (d_dg, d_ex, *axes, *segs, fin, d_meta))
    init((bx, G), (THREADS,), (A, d_dg, d_ex, d_meta, big))
    tol = np.float64(GRID_TOL)
    for it in range(1, top + 1):
        sweep((bx, G), (THREADS,), (A, B, d_dg, d_ex, d_eps, d_i0, d_j0, *d_w, d_shift, np.int32(C), d_meta,
                                    change, big, np.int32(it)))
        finish((-(-G // THREADS),), (THREADS,), (d_meta, change, np.int32(G), tol, np.int32(it), alive))
        if it % check_every == 0 and int(alive[it].get()) == 0:
            break
    caps = cp.asarray(np.array([float(p.settings.margin) for _, p in chunk]))
    res = cp.empty(int(off), dtype=cp.float32)
    outk((bx, G), (THREADS,), (A, B, res, d_meta, caps, big))
    host = res.get()
    meta = d_meta.get().view(GRID_DTYPE)
    share = (time.perf_counter() - t0) / G
    for g, (q, p) in enumerate(chunk):
        P, nx, ny = p.pb.P, p.nx, p.ny
        J = host[int(meta["off"][g]):int(meta["off"][g]) + p.n].reshape(P, nx, ny).copy()
        out[q] = grid_of(J, float(p.pb.xs[0]), float(p.pb.ys[0]), p.path, p.wind, p.settings,
                         int(meta["iters"][g]), share, bool(meta["state"][g] == 1))
