"""The batched closed loop: M flights of one run advanced together, one control step for all.

Per sim step, for the flights still flying (completed flights drop out and stop costing work),
exactly the order of :func:`~mppi_guidance_ros.core.runner.run_closed_loop`:

1. the virtual targets advance from the true poses (:func:`~mppi_guidance_ros.core.path.advance_target`
   on arrays of M); flights whose task is complete end here;
2. on a control tick, one batched solve for every flight (:class:`CpuBatchedMPPI`: NumPy,
   float64, MPPI's array engine with a flight axis, :mod:`~mppi_guidance_ros.core.array_engine`; or the fused CUDA
   launch over M x K samples, :class:`~mppi_guidance_ros.core.campaign.batched_cuda.CudaBatchedMPPI`;
   or a guidance law on arrays: pursuit, L1 or NPFG, :mod:`.baselines`);
3. the score cost of the step is accumulated (with the cross-track error and the command);
4. the truth simulator (exact arc, wind at mid-step) and the NDO (eq. 14, first-order hold)
   advance on arrays.

Each flight keeps its own state, target, wind model, wind estimate, control sequence and noise
stream (its own ``numpy.random.default_rng(seed)`` on the CPU, its Philox key on the GPU), so
flight i equals ``run_closed_loop`` of the same scenario, run and seed: on the CPU it flies the
same commands bit for bit (the array backend's engine; the flight's score sums add up in another
order, ~1e-15 relative), on the GPU to the float32 tolerance of the kernel.

Shapes: flights are the leading axis of per-flight arrays ``(M,)`` / ``(M, 2)``; the MPPI arrays
are time-major ``(N, A, K)`` for A active flights of K samples each.
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import replace

import numpy as np

from .. import array_engine as ae
from ..validation import ConfigError
from ..dynamics import step
from ..mppi import saturated_columns
from ..mppi_steps import FlightSteps
from ..path import PathBatch, advance_target, path_distance
from ..smoothness import SMOOTHNESS_METRICS, SmoothnessAccumulator
from ..wind import ConstantWind, GustWind, NoWind, SinusoidWind
from .baselines import batched_baseline
from .detectors import DETECTOR_METRICS, TRAJECTORY_KEYS, DetectorSettings, detect, stride

TWO_PI = 2.0 * math.pi


class BatchedWind:
    """The wind of M flights, each its own :class:`~mppi_guidance_ros.core.wind.WindModel`, on arrays.

    Constant, sinusoid and gust models are evaluated with the models' own formulas on stacked
    parameters; any other model falls back to calling it per flight.
    """

    def __init__(self, models):
        self.n = len(models)
        self.groups = []
        self._group = np.full(self.n, -1, dtype=np.int64)   # each flight's group (-1: no wind)
        self._pos = np.zeros(self.n, dtype=np.int64)        # its place in the group's arrays
        by = {}
        for i, m in enumerate(models):
            key = type(m).__name__ + (f"/{m.components}" if isinstance(m, GustWind) else "")
            by.setdefault(key, []).append(i)
        for key, idx in by.items():
            ms = [models[i] for i in idx]
            idx = np.asarray(idx)
            m0 = ms[0]
            if isinstance(m0, NoWind) or type(m0).__name__ == "WindModel":
                continue  # zeros
            if isinstance(m0, ConstantWind):
                self.groups.append(("constant", idx, np.array([[float(m.x), float(m.y)] for m in ms])))
            elif isinstance(m0, SinusoidWind):
                arr = {k: np.array([[float(v) for v in getattr(m, k)] for m in ms])
                       for k in ("mean", "amplitude", "frequency", "phase")}
                self.groups.append(("sinusoid", idx, arr))
            elif isinstance(m0, GustWind):
                arr = {"mean": np.array([[float(v) for v in m.mean] for m in ms]),
                       "amp": np.stack([m._amp for m in ms]), "freq": np.stack([m._freq for m in ms]),
                       "phase": np.stack([m._phase for m in ms])}
                self.groups.append(("gust", idx, arr))
            else:
                self.groups.append(("call", idx, ms))
            self._group[idx] = len(self.groups) - 1
            self._pos[idx] = np.arange(idx.size)

    def __call__(self, t: float, flights=None):
        """``(wx, wy)`` [m/s] at time ``t`` [s] of the ``flights`` (an index array; default all), each of their
        size."""
        flights = np.arange(self.n) if flights is None else np.asarray(flights)
        w = np.zeros((flights.size, 2))
        gid = self._group[flights]
        for g, (kind, _, p) in enumerate(self.groups):
            at = np.flatnonzero(gid == g)   # the places of the group's flights among ``flights``
            if at.size == 0:
                continue
            k = self._pos[flights[at]]
            if kind == "constant":
                w[at] = p[k]
            elif kind == "sinusoid":
                w[at] = p["mean"][k] + p["amplitude"][k] * np.sin(2.0 * np.pi * p["frequency"][k] * t + p["phase"][k])
            elif kind == "gust":
                gust = np.sum(p["amp"][k] * np.sin(2.0 * np.pi * p["freq"][k] * t + p["phase"][k]), axis=2)
                w[at] = p["mean"][k] + gust
            else:
                w[at] = [p[i](t) for i in k]
        return w[:, 0], w[:, 1]


class BatchedNDO:
    """The disturbance observer of eq. 14 (:class:`~mppi_guidance_ros.core.observer.DisturbanceObserver`)
    for M flights: exact integration of the observer ODE with a first-order hold of its input."""

    def __init__(self, airspeed: float, gains, x, y, psi, t: float = 0.0):
        self.v = float(airspeed)
        self.l = np.asarray(gains, dtype=float).reshape(-1, 2)         # (M, 2)
        self.z = np.stack([0.0 - self.l[:, 0] * x, 0.0 - self.l[:, 1] * y], axis=1)
        self.last = (np.array(x, float), np.array(y, float), np.array(psi, float), float(t))

    def estimate(self, idx=None):
        x, y = self.last[0], self.last[1]
        est = np.stack([self.z[:, 0] + self.l[:, 0] * x, self.z[:, 1] + self.l[:, 1] * y], axis=1)
        return est if idx is None else est[idx]

    def update(self, idx, x, y, psi, t: float):
        """New measurements of the flights ``idx`` at time ``t`` (the others keep their state)."""
        x0, y0, psi0 = (a[idx] for a in self.last[:3])
        t0 = self.last[3]
        dt = t - t0
        if not dt > 0:
            raise ValueError(f"ndo: time must increase, got t={t!r} after t={t0!r}")
        v = self.v
        for i, (p0, p1, c0, c1) in enumerate(((x0, x, np.cos(psi0), np.cos(psi)), (y0, y, np.sin(psi0), np.sin(psi)))):
            l = self.l[idx, i]
            a = np.exp(-l * dt)
            b0 = -l * (l * p0 + v * c0)
            b1 = -l * (l * p1 + v * c1)
            self.z[idx, i] = (a * self.z[idx, i] + b0 * (1.0 - a) / l
                              + (b1 - b0) / dt * (l * dt - 1.0 + a) / (l * l))
        self.last[0][idx], self.last[1][idx], self.last[2][idx] = x, y, psi
        self.last = self.last[:3] + (float(t),)


class CpuBatchedMPPI:
    """MPPI (Algorithm 1) for M flights at once: the array engine (:mod:`~mppi_guidance_ros.core.array_engine`,
    float64) with a flight axis, so flight f commands exactly what ``MPPI`` on the array backend with seed_f does,
    every setting included (the warm-up and re-warm, the plan's margin, the roll model, smoothed sampling, the
    plan's filter, the command-rate and cost-to-go terms: :class:`~mppi_guidance_ros.core.mppi_steps.FlightSteps`).

    Every flight has its own control sequence ``U[f]`` (N,), noise generator ``default_rng(seed_f)``, temperature,
    noise sigma and nu, and its own :attr:`steps` (warm-up rule, flown acceleration, last command, filter, cost-to-go
    grid); the sizes (K, N), the control step, the iteration counts and the cost model are the batch's; ``path`` is
    one :class:`~mppi_guidance_ros.core.path.Path` for all or a :class:`~mppi_guidance_ros.core.path.PathBatch` of
    one per flight.
    """

    def __init__(self, configs, seeds, cost, path, airspeed: float, look_ahead: float,
                 cost_to_go_mode: str = "lockstep"):
        c0 = configs[0]
        for c in configs:
            if replace(c, lambda_=c0.lambda_, noise_sigma=c0.noise_sigma, nu=c0.nu) != c0:
                raise ConfigError("campaign batch: flights of one batch differ only in lambda, noise_sigma and nu")
        self.cfg = c0
        self.K, self.N = c0.samples, c0.horizon
        self.lam = np.array([c.lambda_ for c in configs], dtype=float)
        self.sigma = np.array([c.noise_sigma for c in configs], dtype=float)
        self.nu = np.array([c.nu for c in configs], dtype=float)
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]
        self.U = np.zeros((len(configs), self.N))
        self.cost, self.path = cost, path
        self.airspeed, self.look_ahead = float(airspeed), float(look_ahead)
        self.steps = FlightSteps(len(configs), c0, cost, airspeed, look_ahead, cost_to_go_mode)
        self.split = None   # [s] the last command's steps before the solve, the solve, the steps after (wall)

    def command(self, idx, state, seg, s, wind, first: bool = False, a0=None, now=None):
        """Commands ``(A,)`` and ESS ``(A,)`` for the flights ``idx`` (A,) at ``state`` (A, 3), targets
        ``(seg, s)`` (A,) and wind estimates (A, 2); then the warm-start shift. ``first``: these flights start
        now (as after ``MPPI.reset``); ``a0`` (A,): the accelerations their vehicles fly now (default: the roll
        model's prediction); ``now`` [s]: the cost-to-go's clock (default: each flight's steps x control_dt)."""
        c, st = self.cfg, self.steps
        t0 = time.perf_counter()
        idx = np.asarray(idx)
        iters, grids, a0, u_prev = st.begin(idx, state, seg, s, wind, self.path, a0, now, first)
        t1 = time.perf_counter()
        st.iters[idx] += iters
        U = self.U[idx]
        w = np.empty((idx.size, self.K))
        sat = saturated_columns(c) if c.n_saturated else None
        for r in range(int(iters.max()) if idx.size else 0):
            j = np.nonzero(iters > r)[0]
            every = j.size == idx.size
            sub = (lambda a: a) if every else (lambda a: a[j])
            f = idx[j]
            noise = ae.draw_noise([self.rngs[i] for i in f], self.sigma[f][:, None], (self.N, self.K), sat,
                                  correlation=c.noise_correlation)
            S, du = self.rollout_costs(sub(state), sub(seg), sub(s), sub(wind), sub(U), noise, f,
                                       None if grids is None else [grids[i] for i in j], sub(a0), sub(u_prev))
            Un, wn = ae.update(sub(U), du, S, self.lam[f][:, None])
            if every:
                U, w = Un, wn
            else:
                U[j], w[j] = Un, wn
        t2 = time.perf_counter()
        st.smooth(idx, U)
        accel = st.finish(idx, ae.flyable(U[:, 0], c.a_max), state, wind, a0, now)
        self.U[idx] = ae.shift(U)
        self.split = (t1 - t0, t2 - t1, time.perf_counter() - t2)
        return accel, ae.effective_sample_sizes(w)

    def rollout_costs(self, state, seg, s, wind, U, noise, idx, grids=None, a0=0.0, u_prev=0.0):
        """Modified costs ``S`` (A, K) and perturbations ``du`` (N, A, K) of the flights ``idx``: the array
        engine's (:func:`~mppi_guidance_ros.core.array_engine.rollout_costs`) with a flight axis; ``grids``: each
        flight's cost-to-go grid, ``a0``, ``u_prev`` (A,) its flown acceleration and last command."""
        col = [a[:, None] for a in (state[:, 0], state[:, 1], state[:, 2], wind[:, 0], wind[:, 1])]
        target = (np.asarray(seg, dtype=np.int64)[:, None], np.asarray(s, dtype=np.float64)[:, None])
        per = [np.asarray(v, dtype=float)[:, None] if np.ndim(v) else v for v in (a0, u_prev)]
        pa = self.path.columns(idx, repeat=self.K)   # the samples' paths
        S, du, _, _ = ae.rollout_costs(U, noise, col[:3], target, col[3:], self.nu[idx][:, None], self.cfg,
                                       self.cost, pa, self.airspeed, self.look_ahead, grids, *per)
        return S, du

    def close(self) -> None:
        self.steps.close()


FLIGHT_METRICS = ("cost_sum", "completed", "time_to_complete", "max_cross_track_error", "mean_cross_track_error",
                  "max_abs_accel", "min_ess", "final_wind_error") + SMOOTHNESS_METRICS + DETECTOR_METRICS


def fly_batch(cases, solver_factory=None, progress=None, detectors: DetectorSettings | None = None) -> list:
    """Fly the :class:`~mppi_guidance_ros.core.campaign.spec.FlightCase` s of one run together.

    ``solver_factory(configs, seeds, cost, path, airspeed, look_ahead)`` builds the batched MPPI
    solver (default :class:`CpuBatchedMPPI`). Returns one dict of :data:`FLIGHT_METRICS` per case
    (the failure detectors of :mod:`.detectors` over each flight's trajectory, sampled every
    ``detectors.sample_dt``, in float32). ``progress(steps_done, steps_total)`` is called now and then.
    """
    if not cases:
        return []
    scn, run = cases[0].scenario, cases[0].run
    same = _batch_key(scn)
    for c in cases:
        if c.run.name != run.name or _batch_key(c.scenario) != same:
            raise ConfigError("campaign batch: all flights of a batch must fly the same run in one scenario's "
                              "vehicle, look-ahead, time step and score (their paths, starts, winds and durations "
                              "may differ)")
    mppi = run.controller == "mppi"
    M = len(cases)
    R = scn.look_ahead
    one = all(c.scenario.path is scn.path for c in cases)
    paths = scn.path if one else PathBatch([c.scenario.path for c in cases])   # one path, or one per flight
    X = np.array([c.scenario.initial_state for c in cases], dtype=float)     # (M, 3)
    winds = BatchedWind([c.run.wind for c in cases])
    seg = np.zeros(M, dtype=np.int64)
    s = np.zeros(M)
    ndo = None
    if run.wind_estimate == "ndo":
        ndo = BatchedNDO(scn.airspeed, [c.run.ndo_gain for c in cases], X[:, 0].copy(), X[:, 1].copy(),
                         X[:, 2].copy(), 0.0)
    if mppi:
        factory = solver_factory or CpuBatchedMPPI
        solver = factory([c.run.mppi for c in cases], [c.seed for c in cases], run.cost, paths, scn.airspeed, R)
        period = max(1, int(round(run.mppi.control_dt / scn.sim_dt)))
    else:
        law = batched_baseline(scn, run)   # pursuit, L1 or NPFG on arrays (.baselines)
        period = 1
    a_max = float(scn.a_max)
    ends = np.array([int(round(c.scenario.duration / scn.sim_dt)) for c in cases])   # each flight's steps
    n_steps = int(ends.max())
    cost_sum = np.zeros(M)
    xte_sum = np.zeros(M)
    xte_max = np.zeros(M)
    amax = np.zeros(M)
    smooth = SmoothnessAccumulator(M, scn.sim_dt)   # the commands' smoothness (core.smoothness)
    flown = np.zeros(M)   # [m/s^2] the acceleration each vehicle flew over its last step (core.vehicle)
    count = np.zeros(M, dtype=np.int64)
    min_ess = np.full(M, np.inf)
    completed = np.zeros(M, dtype=bool)
    t_done = np.full(M, np.nan)
    accel = np.zeros(M)
    werr = np.zeros(M)
    act = np.arange(M)
    settings = detectors or DetectorSettings()
    n_stride = stride(settings, scn.sim_dt)
    rec = np.full((len(TRAJECTORY_KEYS) - 1, n_steps // n_stride + 1, M), np.nan, dtype=np.float32)
    n_rec = np.zeros(M, dtype=np.int64)
    score = scn.score
    score_wind = "wind" in inspect.signature(score.stage).parameters
    if progress is not None:
        progress(0, n_steps)
    pa, pa_of = None, None
    for k in range(n_steps):
        if act.size and ends[act].min() <= k:
            act = act[ends[act] > k]   # the flights whose time is up end here
        if act.size == 0:
            break
        if pa_of is not act:   # the paths of the flights flying (one path: the same arrays)
            pa, pa_of = paths.columns(act), act
        t = k * scn.sim_dt
        xa, ya, pa_ = X[act, 0], X[act, 1], X[act, 2]
        sg, ss = advance_target(pa, xa, ya, seg[act], s[act], R)
        seg[act], s[act] = sg, ss
        done = (sg == pa.last) & (ss >= pa.l_last) & (np.hypot(xa - pa.fx, ya - pa.fy) <= R)
        if done.any():
            completed[act[done]] = True
            t_done[act[done]] = t
            keep = ~done
            act, xa, ya, pa_, sg, ss = act[keep], xa[keep], ya[keep], pa_[keep], sg[keep], ss[keep]
            if act.size == 0:
                break
            pa, pa_of = pa.select(np.flatnonzero(keep)), act
        wt = np.stack(winds(t, act), axis=1)
        if run.wind_estimate == "truth":
            west = wt
        elif ndo is not None:
            west = ndo.estimate(act)
        else:
            west = np.zeros_like(wt)
        tx = pa.take(pa.start[:, 0], sg) + ss * pa.take(pa.direction[:, 0], sg)
        ty = pa.take(pa.start[:, 1], sg) + ss * pa.take(pa.direction[:, 1], sg)
        if k % n_stride == 0:   # the trajectory of the detectors: x, y, heading, arc, wind_x, wind_y
            r = k // n_stride
            for c, v in enumerate((xa, ya, pa_, paths.arc_of(sg, act) + ss, wt[:, 0], wt[:, 1])):
                rec[c, r, act] = v
            n_rec[act] += 1
        if k % period == 0:
            if mppi:
                cmd, ess = solver.command(act, X[act], sg, ss, west, first=k == 0, a0=flown[act])
                min_ess[act] = np.minimum(min_ess[act], ess)
            else:
                cmd = law.command(xa, ya, pa_, sg, ss, tx, ty, west, pa)
            accel[act] = cmd
        a = np.clip(accel[act], -a_max, a_max)
        accel[act] = a
        kw = {"wind": (wt[:, 0], wt[:, 1])} if score_wind else {}   # the score flies the true wind (Recorder)
        q = score.stage(pa, xa, ya, pa_, tx, ty, sg, a, **kw)
        cost_sum[act] += q
        xte = path_distance(pa, xa, ya)
        xte_sum[act] += xte
        xte_max[act] = np.maximum(xte_max[act], xte)
        amax[act] = np.maximum(amax[act], np.abs(a))
        smooth.add(act, a)
        count[act] += 1
        werr[act] = np.hypot(west[:, 0] - wt[:, 0], west[:, 1] - wt[:, 1])
        wxm, wym = winds(t + 0.5 * scn.sim_dt, act)
        if scn.vehicle.active:   # the roll loop between the command and the acceleration flown
            flown[act] = scn.vehicle.achieved(flown[act], a, scn.sim_dt)
            nx, ny, npsi = step(xa, ya, pa_, flown[act], wxm, wym, scn.airspeed, scn.sim_dt)
        else:
            flown[act] = a
            nx, ny, npsi = step(xa, ya, pa_, a, wxm, wym, scn.airspeed, scn.sim_dt)
        n_wrap = np.rint(npsi / TWO_PI)
        npsi = np.where(n_wrap != 0.0, npsi - n_wrap * TWO_PI, npsi)  # math.remainder(psi, 2 pi)
        X[act, 0], X[act, 1], X[act, 2] = nx, ny, npsi
        if ndo is not None:
            ndo.update(act, nx, ny, npsi, (k + 1) * scn.sim_dt)
        if progress is not None and k % 50 == 0:
            progress(k + 1, n_steps)
    if progress is not None:
        progress(n_steps, n_steps)
    if mppi and hasattr(solver, "close"):
        solver.close()
    rows = []
    for i in range(M):
        n = int(count[i])
        rows.append({"cost_sum": float(cost_sum[i]), "completed": bool(completed[i]),
                     "time_to_complete": None if not completed[i] else float(t_done[i]),
                     "max_cross_track_error": float(xte_max[i]) if n else 0.0,
                     "mean_cross_track_error": float(xte_sum[i] / n) if n else 0.0,
                     "max_abs_accel": float(amax[i]) if n else 0.0,
                     "min_ess": float(min_ess[i]) if math.isfinite(min_ess[i]) else None,
                     "final_wind_error": float(werr[i]), **smooth.metrics(i)})
        nr = int(n_rec[i])
        traj = dict(zip(TRAJECTORY_KEYS[1:], rec[:, :nr, i]), t=np.arange(nr) * (n_stride * scn.sim_dt))
        rows[-1].update(detect(traj, cases[i].scenario.path, scn.airspeed, R, rows[-1]["time_to_complete"], settings))
    return rows


def _batch_key(scn) -> tuple:
    """What the flights of one batch share of their scenarios."""
    return (scn.sim_dt, scn.airspeed, scn.look_ahead, scn.a_max, scn.vehicle, id(scn.score))


def wall_clock():
    return time.perf_counter()
