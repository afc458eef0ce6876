"""What an MPPI controller keeps from one control step to the next besides its plan and its noise stream.

* the warm-up rule (:class:`WarmUpRule`): a step runs ``warmup_iterations`` after a reset, and with
  ``rewarm_wind`` where the wind estimate moved that far from the last warm-up's;
* the acceleration the rollouts' vehicle flies now (the roll model's start, ``roll_*``) and the command given
  last (the command-rate term's ``a_-1``);
* the plan's Savitzky-Golay filter with its history of commands (``savgol_*``,
  :class:`~mppi_guidance_ros.core.smoothing.PlanSmoother`);
* the cost-to-go grid's provider (:class:`~mppi_guidance_ros.core.cost_to_go.ValueProvider`), and the grid's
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

from .cost_to_go import ValueProvider, _solve_job
from .path import PathBatch
from .smoothing import PlanSmoother


class WarmUpRule:
    """Whether a control step runs ``warmup_iterations``: the first step after a reset, and with ``rewarm_wind``
    > 0 a step whose wind estimate is more than ``rewarm_wind`` m/s from the estimate of the last warm-up. The
    plan was optimised for the wind it was warmed up with; when the estimate moves fast (the observer
    converging from zero at the start, a gust front) one update per step leaves it behind: on the wind
    envelope's line in winds towards 135 deg MPPI robust kept turning the wrong way for a step and flew
    0.54 m off where NPFG flew 0.34 m (docs/RESULTS.md)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.wind = None     # the wind estimate of the last warm-up
        self.rewarms = 0     # warm-ups after the first

    def decide(self, steps: int, wind, rewarm_wind: float) -> bool:
        """The rule for the step after ``steps`` steps since the reset, at the wind estimate ``wind``."""
        w = (float(wind[0]), float(wind[1]))
        if self.wind is None and steps > 0:
            self.wind = w   # a sequence handed over from another instance: its wind is this one's
        if steps == 0:
            warm = True
        elif rewarm_wind > 0 and math.hypot(w[0] - self.wind[0], w[1] - self.wind[1]) > rewarm_wind:
            warm = True
            self.rewarms += 1
        else:
            warm = False
        if warm:
            self.wind = w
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
    each flight's own worker process, started with its provider, as a node's controller: real time), each as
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
        self.warm = [WarmUpRule() for _ in range(self.n)]
        c = config
        self.smoothers = [PlanSmoother(c.savgol_window, c.savgol_order) for _ in range(self.n)] \
            if c.savgol_window else None
        self.memo = self._memo() if cost.cost_to_go else None
        self.providers = [None] * self.n if cost.cost_to_go else None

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

    def _memo(self) -> GridMemo:
        return GridMemo(max(32, 2 * self.n), GRID_THREADS, self.grids)

    def provider(self, f: int) -> ValueProvider:
        p = self.providers[f]
        if p is None:
            p = ValueProvider(self.cost.cost_to_go_settings, self.airspeed, self.config.a_max, self.look_ahead,
                              self.mode, solve=self.memo)
            self.providers[f] = p
        return p

    def reset(self, f: int) -> None:
        """Flight ``f`` starts again (``MPPI.reset``): no steps, no flown acceleration or last command, the
        filter's history empty, the provider's stall detector restarted (its grids stay)."""
        self.steps[f] = self.iters[f] = 0
        self.flown[f] = self.last[f] = 0.0
        self.warm[f].reset()
        if self.smoothers is not None:
            self.smoothers[f].reset()
        if self.providers is not None and self.providers[f] is not None:
            self.providers[f].restart()

    def now(self, j: int, f: int, now=None) -> float:
        """The cost-to-go's clock of flight ``f`` (``MPPI.command``'s ``now``: by default its steps x control_dt;
        ``now`` one time for every flight, or (A,) one per flight of the call, ``j`` its place there)."""
        if now is None:
            return float(self.steps[f]) * self.config.control_dt
        return float(now[j]) if np.ndim(now) else float(now)

    def begin(self, idx, state, seg, s, wind, path, a0=None, now=None, first: bool = False):
        """Before the solve of flights ``idx`` (A,) at ``state`` (A, 3), targets ``(seg, s)`` (A,), wind estimates
        (A, 2), on ``path`` (a :class:`~mppi_guidance_ros.core.path.Path`, or a
        :class:`~mppi_guidance_ros.core.path.PathBatch` of one per flight): ``(iterations (A,), grids, a0 (A,), u_prev (A,))``: each flight's iteration count (its warm-up
        rule), its cost-to-go grid (a list; ``None`` without the term), the acceleration its vehicle flies now
        (``a0`` (A,) given, e.g. from the truth simulator, or the flown prediction; clipped to ``a_max``) and its
        last command. ``first``: these flights start now (:meth:`reset` where they have flown)."""
        if first:
            for f in idx:
                if self.steps[f]:
                    self.reset(int(f))
        c = self.config
        its = np.empty(len(idx), dtype=np.int64)
        for j, f in enumerate(idx):
            warm = self.warm[f].decide(int(self.steps[f]), wind[j], c.rewarm_wind)
            its[j] = c.warmup_iterations if warm else c.iterations
        grids = None
        if self.providers is not None:
            grids = []
            for j, f in enumerate(idx):
                p = path[f] if isinstance(path, PathBatch) else path
                arc = float(p.arc_start[int(seg[j])]) + float(s[j])
                grids.append(self.provider(f).update(p.waypoints, wind[j], self.now(j, f, now), arc))
        a = self.flown[idx] if a0 is None else np.asarray(a0, dtype=float)
        return its, grids, np.clip(a, -c.a_max, c.a_max), self.last[idx].copy()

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
            for j, f in enumerate(idx):
                a = self.providers[f].policy(state[j], wind[j], self.now(j, f, now))
                if a is not None:
                    accel[j] = a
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
        return np.array([w.rewarms for w in self.warm], dtype=np.int64)

    def close(self) -> None:
        if self.providers is not None:
            for p in self.providers:
                if p is not None:
                    p.close()
