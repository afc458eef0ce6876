"""What an MPPI controller keeps from one control step to the next besides its plan and its noise stream.

* the warm-up rule (:class:`WarmUpRule`): a step runs ``warmup_iterations`` after a reset, and with
  ``rewarm_wind`` where the wind estimate moved that far from the last warm-up's;
* the acceleration the rollouts' vehicle flies now (the roll model's start, ``roll_*``) and the command given
  last (the command-rate term's ``a_-1``);
* the plan's Savitzky-Golay filter with its history of commands (``savgol_*``,
  :class:`~mppi_guidance_ros.core.smoothing.PlanSmoother`);
* the cost-to-go grid's provider (:class:`~mppi_guidance_ros.core.value_provider.ValueProvider`), and the grid's
  own policy where it flies.

:class:`~mppi_guidance_ros.core.mppi.MPPI` keeps these for one flight; :class:`FlightSteps` keeps them for every
flight of a batched solver (the campaign engines and the controller's fleet mode), with the same rules, so that a
batch's flight is the single controller's.
"""

from __future__ import annotations

import copy
import math
import os
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from .cost_to_go import _solve_job, grid_policies
from .value_provider import ProviderBatch, ValueProvider
from .path import PathBatch
from .smoothing import PlanSmoother


class WarmUpRule:
    """Whether a control step runs ``warmup_iterations``: the first step after a reset, and with ``rewarm_wind``
    > 0 a step whose wind estimate is more than ``rewarm_wind`` m/s from the estimate of the last warm-up. The
    plan was optimised for the wind it was warmed up with; when the estimate moves fast (the observer
    converging from zero at the start, a gust front) one update per step leaves it behind: on the wind
    envelope's line in winds towards 135 deg MPPI robust kept turning the wrong way for a step and flew
    0.54 m off where NPFG flew 0.34 m (docs/RESULTS.md). One flight's (the single controller's);
    :class:`WarmUpRules` is this rule for many flights at once, on arrays."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.wind = None     # the wind estimate of the last warm-up
        self.rewarms = 0     # warm-ups after the first

    @staticmethod
    def moved(dx: float, dy: float, rewarm_wind: float) -> bool:
        """Whether the estimate moved more than ``rewarm_wind`` from the last warm-up's (by ``(dx, dy)``)."""
        return math.hypot(dx, dy) > rewarm_wind

    def decide(self, steps: int, wind, rewarm_wind: float) -> bool:
        """The rule for the step after ``steps`` steps since the reset, at the wind estimate ``wind``."""
        w = (float(wind[0]), float(wind[1]))
        if self.wind is None and steps > 0:
            self.wind = w   # a sequence handed over from another instance: its wind is this one's
        if steps == 0:
            warm = True
        elif rewarm_wind > 0 and self.moved(w[0] - self.wind[0], w[1] - self.wind[1], rewarm_wind):
            warm = True
            self.rewarms += 1
        else:
            warm = False
        if warm:
            self.wind = w
        return warm


class WarmUpRules:
    """:class:`WarmUpRule` for ``n`` flights on arrays (the batched solvers'): :meth:`decide` is
    :meth:`WarmUpRule.decide` for the flights of a step at once, the same decisions (a distance within
    :data:`MARGIN` of ``rewarm_wind`` is measured again by :meth:`WarmUpRule.moved`, NumPy's ``hypot`` may differ
    from it in the last bit)."""

    MARGIN = 1e-9

    def __init__(self, n: int):
        self.n = int(n)
        self.wind = np.zeros((self.n, 2))                 # each flight's wind estimate of its last warm-up
        self.known = np.zeros(self.n, dtype=bool)         # whether it has one (WarmUpRule.wind is not None)
        self.rewarms = np.zeros(self.n, dtype=np.int64)   # warm-ups after the first

    def reset(self, f=None) -> None:
        """Flights ``f`` (default: all) start again (:meth:`WarmUpRule.reset`)."""
        f = slice(None) if f is None else f
        self.known[f] = False
        self.wind[f] = 0.0
        self.rewarms[f] = 0

    def decide(self, idx, steps, wind, rewarm_wind: float) -> np.ndarray:
        """The rule (A,) bool for the steps of flights ``idx`` (A,) after ``steps`` (A,) steps since their resets, at
        the wind estimates ``wind`` (A, 2)."""
        w = np.asarray(wind, dtype=float).reshape(-1, 2)
        steps = np.asarray(steps)
        ref = self.wind[idx]
        handed = ~self.known[idx] & (steps > 0)   # a sequence handed over from another instance: its wind is this one's
        ref[handed] = w[handed]
        warm = steps == 0
        if rewarm_wind > 0:
            dx, dy = w[:, 0] - ref[:, 0], w[:, 1] - ref[:, 1]
            d = np.hypot(dx, dy)
            moved = d > rewarm_wind
            for j in np.flatnonzero(np.abs(d - rewarm_wind) <= self.MARGIN * (1.0 + rewarm_wind)):
                moved[j] = WarmUpRule.moved(float(dx[j]), float(dy[j]), rewarm_wind)
            moved &= ~warm
            self.rewarms[idx[moved]] += 1
            warm = warm | moved
        self.wind[idx] = np.where(warm[:, None], w, ref)
        self.known[idx] = True
        return warm


class GridMemo:
    """Cost-to-go grids by their exact inputs (window waypoints, wind, airspeed, a_max, look-ahead, settings),
    the last ``size`` of them: flights of one batch that ask for the same grid (the same path and the same wind
    estimate, e.g. without an estimate) compute it once. Each caller gets its own shallow copy (a provider
    notes its path and window on it); the arrays are shared and never written.

    With ``threads`` > 1 a grid is computed on a thread (:data:`GRID_THREADS` of them, shared by every memo;
    the value iteration's sweeps run without the GIL) and the call returns what waits for it
    (``result()``): the provider hands it out ``cost_to_go.delay`` later, so the many grids a batch asks for
    in one step compute side by side, and each is the grid a serial computation gives.

    With ``device="cuda"`` a grid is computed on the GPU (:func:`~mppi_guidance_ros.core.value_batch.value_grids_cuda`,
    the same grid): the call returns what computes it when asked (``result()``), and that computes every grid
    requested since the last such call in one batch."""

    def __init__(self, size: int = 32, threads: int = 1, device: str = "cpu"):
        if device not in ("cpu", "cuda"):
            raise ValueError(f"GridMemo device: expected cpu or cuda, got {device!r}")
        self.size, self.threads, self.device = int(size), int(threads), device
        self._grids = OrderedDict()
        self._queue = []          # (device cuda) the requests not computed yet: _Deferred
        self.hits = self.misses = 0
        self.batches = []         # (device cuda) the grids of each batch computed

    def __call__(self, waypoints, wind, airspeed, a_max, look_ahead, settings):
        wp = np.ascontiguousarray(waypoints, dtype=float)
        key = (wp.shape, wp.tobytes(), float(wind[0]), float(wind[1]), float(airspeed), float(a_max),
               float(look_ahead), settings)
        hit = self._grids.get(key)
        if hit is None:
            self.misses += 1
            if self.device == "cuda":
                hit = _Deferred((wp, wind, airspeed, a_max, look_ahead, settings), self)
                self._queue.append(hit)
            elif self.threads > 1:
                hit = _pool(self.threads).submit(_solve_job, wp, wind, airspeed, a_max, look_ahead, settings)
            else:
                try:
                    hit = _solve_job(wp, wind, airspeed, a_max, look_ahead, settings)
                except Exception as exc:  # noqa: BLE001 (a refusal is as deterministic as a grid: remembered too)
                    hit = exc
            self._grids[key] = hit
            while len(self._grids) > self.size:
                self._grids.popitem(last=False)
        else:
            self.hits += 1
            self._grids.move_to_end(key)
        if isinstance(hit, (Future, _Deferred)):
            return _Copy(hit)
        if isinstance(hit, Exception):
            raise hit
        return copy.copy(hit)

    def flush(self) -> None:
        """Compute every request not computed yet, in one batch on the GPU (device ``cuda``)."""
        queue, self._queue = self._queue, []
        if not queue:
            return
        from .value_batch import value_grids_cuda  # noqa: PLC0415

        for d, g in zip(queue, value_grids_cuda([d.job for d in queue])):
            d.value = g
        self.batches.append(len(queue))


class _Deferred:
    """A grid that the memo computes in its next batch (device ``cuda``): :meth:`result` runs the batch if it has
    not run; a refusal (a :class:`ConfigError`) is raised, as the CPU computation raises it."""

    def __init__(self, job, memo):
        self.job, self.memo, self.value = job, memo, None

    def result(self):
        if self.value is None:
            self.memo.flush()
        if isinstance(self.value, Exception):
            raise self.value
        return self.value


class _Copy:
    """A grid being computed (a ``Future``): :meth:`result` waits and gives the caller its own shallow copy."""

    def __init__(self, fut):
        self.fut = fut

    def result(self):
        return copy.copy(self.fut.result())


GRID_THREADS = max(1, min(16, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else
                          (os.cpu_count() or 1)))
_POOL = {}


def _pool(n: int) -> ThreadPoolExecutor:
    if n not in _POOL:
        _POOL[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="cost_to_go_grid")
    return _POOL[n]


if hasattr(os, "register_at_fork"):   # a forked process (a campaign's pool worker) has none of the threads
    os.register_at_fork(after_in_child=_POOL.clear)


class FlightSteps:
    """The per-step state of M flights of one MPPI configuration (the batched solvers'): for flight f its steps
    since the reset, :class:`WarmUpRule`, flown acceleration, last command, plan smoother and cost-to-go provider
    (``cost_to_go_mode`` ``lockstep``: grids computed in the step, shared through one :class:`GridMemo`; ``worker``:
    each flight's own worker process, started with its provider, as a node's controller: real time; ``device``: the
    process's GPU grid thread, every flight's requests batched, :mod:`~mppi_guidance_ros.core.value_service`), each as
    :class:`~mppi_guidance_ros.core.mppi.MPPI` keeps them. ``airspeed``, ``look_ahead``: the batch's. ``grids``:
    where lockstep grids compute (:class:`GridMemo`'s ``device``: ``cpu`` on threads, ``cuda`` batched on the
    GPU; the same grids)."""

    def __init__(self, n: int, config, cost, airspeed: float, look_ahead: float, cost_to_go_mode: str = "lockstep",
                 grids: str = "cpu"):
        self.n, self.config, self.cost = int(n), config, cost
        self.mode = cost_to_go_mode
        self.grids = grids
        self.airspeed, self.look_ahead = float(airspeed), float(look_ahead)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.iters = np.zeros(self.n, dtype=np.int64)   # the fused kernels' noise counter (Philox iterations)
        self.flown = np.zeros(self.n)
        self.last = np.zeros(self.n)
        self.warm = WarmUpRules(self.n)
        c = config
        self.smoothers = [PlanSmoother(c.savgol_window, c.savgol_order) for _ in range(self.n)] \
            if c.savgol_window else None
        self.memo = self._memo() if cost.cost_to_go else None
        self.providers = [None] * self.n if cost.cost_to_go else None
        self.held = self._held() if cost.cost_to_go else None
        self._paths = (None, None)   # (the path argument of the last begin, its flights' waypoints arrays' ids)

    def update_config(self, config, cost) -> None:
        """New tunables (as ``MPPI.update_config``): a changed filter starts with an empty history, changed
        cost-to-go settings with new providers (grids of the old ones are dropped); the rest carries over."""
        c0, self.config = self.config, config
        if (config.savgol_window, config.savgol_order) != (c0.savgol_window, c0.savgol_order):
            self.smoothers = [PlanSmoother(config.savgol_window, config.savgol_order) for _ in range(self.n)] \
                if config.savgol_window else None
        want = cost.cost_to_go_settings if cost.cost_to_go else None
        have = self.cost.cost_to_go_settings if self.cost.cost_to_go else None
        self.cost = cost
        if want != have or config.a_max != c0.a_max:
            self.close()
            self.memo = self._memo() if want is not None else None
            self.providers = [None] * self.n if want is not None else None
            self.held = self._held() if want is not None else None

    def _memo(self) -> GridMemo:
        return GridMemo(max(32, 2 * self.n), GRID_THREADS, self.grids)

    def _held(self):
        """The providers' :class:`~mppi_guidance_ros.core.value_provider.ProviderBatch` (lockstep: the quiet steps)."""
        return ProviderBatch(self.n, self.cost.cost_to_go_settings)

    def provider(self, f: int) -> ValueProvider:
        p = self.providers[f]
        if p is None:
            p = ValueProvider(self.cost.cost_to_go_settings, self.airspeed, self.config.a_max, self.look_ahead,
                              self.mode, solve=self.memo, progress=self.held.row(f))
            self.providers[f] = p
            self.held.forget(f)
        return p

    def reset(self, f: int) -> None:
        """Flight ``f`` starts again (``MPPI.reset``): no steps, no flown acceleration or last command, the
        filter's history empty, the provider's stall detector restarted (its grids stay)."""
        self.steps[f] = self.iters[f] = 0
        self.flown[f] = self.last[f] = 0.0
        self.warm.reset(f)
        if self.smoothers is not None:
            self.smoothers[f].reset()
        if self.providers is not None and self.providers[f] is not None:
            self.providers[f].restart()
            self.held.forget(f)

    def now(self, j: int, f: int, now=None) -> float:
        """The cost-to-go's clock of flight ``f`` (``MPPI.command``'s ``now``: by default its steps x control_dt;
        ``now`` one time for every flight, or (A,) one per flight of the call, ``j`` its place there)."""
        if now is None:
            return float(self.steps[f]) * self.config.control_dt
        return float(now[j]) if np.ndim(now) else float(now)

    def nows(self, idx, now=None) -> np.ndarray:
        """:meth:`now` of the flights ``idx`` (A,), as an array."""
        if now is None:
            return self.steps[idx].astype(np.float64) * self.config.control_dt
        return np.broadcast_to(np.asarray(now, dtype=np.float64), (len(idx),))

    def begin(self, idx, state, seg, s, wind, path, a0=None, now=None, first: bool = False):
        """Before the solve of flights ``idx`` (A,) at ``state`` (A, 3), targets ``(seg, s)`` (A,), wind estimates
        (A, 2), on ``path`` (a :class:`~mppi_guidance_ros.core.path.Path`, or a
        :class:`~mppi_guidance_ros.core.path.PathBatch` of one per flight): ``(iterations (A,), grids, a0 (A,), u_prev (A,))``: each flight's iteration count (its warm-up
        rule), its cost-to-go grid (a list; ``None`` without the term), the acceleration its vehicle flies now
        (``a0`` (A,) given, e.g. from the truth simulator, or the flown prediction; clipped to ``a_max``) and its
        last command. ``first``: these flights start now (:meth:`reset` where they have flown)."""
        idx = np.asarray(idx, dtype=np.int64)
        if first:
            for f in idx[self.steps[idx] != 0]:
                self.reset(int(f))
        c = self.config
        wind = np.asarray(wind, dtype=float).reshape(-1, 2)
        warm = self.warm.decide(idx, self.steps[idx], wind, c.rewarm_wind)
        its = np.where(warm, c.warmup_iterations, c.iterations).astype(np.int64)
        grids = None
        if self.providers is not None:
            grids = self._terms(idx, seg, s, wind, path, now)
        a = self.flown[idx] if a0 is None else np.asarray(a0, dtype=float)
        return its, grids, np.clip(a, -c.a_max, c.a_max), self.last[idx].copy()

    def _terms(self, idx, seg, s, wind, path, now) -> list:
        """Each flight's cost-to-go term of this step (:meth:`ValueProvider.update`, run where the step is not quiet:
        :meth:`ProviderBatch.quiet`)."""
        batch = isinstance(path, PathBatch)
        seg = np.asarray(seg, dtype=np.int64)
        arcs = (path.arc_of(seg, idx) if batch else path.arc_start[seg]) + np.asarray(s, dtype=np.float64)
        nows = self.nows(idx, now)
        held = self.held
        if self.mode == "lockstep":
            if not batch:
                ids = np.full(idx.size, id(path.waypoints), dtype=np.int64)
            else:   # the flights' waypoints arrays (ids), once per batch of paths
                if self._paths[0] is not path:
                    self._paths = (path, np.array([id(p.waypoints) for p in path.paths], dtype=np.int64))
                ids = self._paths[1][idx]
            quiet = held.quiet(idx, ids, wind, nows, arcs)
            todo = np.flatnonzero(~quiet)
        else:
            todo = range(idx.size)
        for j in todo:
            f = int(idx[j])
            wp = (path[f] if batch else path).waypoints
            t = float(nows[j])
            p = self.provider(f)
            held.held(f, p, wp, t, p.update(wp, wind[j], t, float(arcs[j])))
        return held.term[idx].tolist()
    def smooth(self, idx, U) -> None:
        """The plans ``U`` (A, N) of flights ``idx`` replaced by their smoothing (``savgol_*``), in place."""
        if self.smoothers is not None:
            for j, f in enumerate(idx):
                U[j] = self.smoothers[f].smooth(U[j])

    def finish(self, idx, accel, state, wind, a0, now=None):
        """After the solve: the commands ``accel`` (A,) with the grid's policy where it flies (``ValueProvider``
        .policy); the flown acceleration, last command, filter history and step count moved on; returns the
        commands."""
        accel = np.array(accel, dtype=float)
        if self.providers is not None:
            idx = np.asarray(idx, dtype=np.int64)
            h = self.held
            js = np.flatnonzero(h.span[idx])   # (elsewhere no policy flies: ValueProvider.policy gives None)
            if js.size:
                fs, ts = idx[js], self.nows(idx, now)[js]
                # ValueProvider.policy_grid on the noted spans: flying within its span with the grid usable
                on = (h.span_t[fs, 0] <= ts) & (ts < h.span_t[fs, 1]) & h.usable[fs]
                for f, t in zip(fs[~on].tolist(), ts[~on].tolist()):   # the flights that end here
                    p = self.providers[f]
                    p.policy_grid(t)
                    h.span[f] = p.stall.policy_span is not None
                at = js[on]
                if at.size:   # the flying policies at once (ValueProvider.policy's commands)
                    acts = grid_policies(list(h.grid[fs[on]]), np.asarray(state, dtype=float)[at],
                                         np.asarray(wind, dtype=float)[at], self.airspeed, self.config.a_max)
                    for j, a in zip(at.tolist(), acts):
                        if a is not None:
                            accel[j] = a
        return self.move_on(idx, accel, a0)

    def move_on(self, idx, accel, a0):
        """Flights ``idx`` given the commands ``accel`` (A,): their flown acceleration (from ``a0``), last command,
        filter history and step count moved on; returns ``accel``."""
        veh, dt = self.config.rollout_vehicle, self.config.control_dt
        self.flown[idx] = veh.achieved(a0, accel, dt) if veh.active else accel
        self.last[idx] = accel
        if self.smoothers is not None:
            for j, f in enumerate(idx):
                self.smoothers[f].given(accel[j])
        self.steps[idx] += 1
        return accel

    @property
    def rewarms(self) -> np.ndarray:
        """Each flight's warm-ups after its first."""
        return self.warm.rewarms.copy()

    def close(self) -> None:
        if self.providers is not None:
            for p in self.providers:
                if p is not None:
                    p.close()
