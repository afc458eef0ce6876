"""The cost-to-go grid of the current path and wind estimate, for one controller and for a batch of flights.

:class:`ValueProvider` keeps the grid (:mod:`~mppi_guidance_ros.core.cost_to_go`) of the path's window
(:mod:`~mppi_guidance_ros.core.path_window`) in the wind estimate, requests a new one when the path, the wind or the
window moves on (computed after a modelled delay in the lockstep runner and the campaign engines, in a worker process in
the nodes: :mod:`~mppi_guidance_ros.core.value_worker`), and runs the stall detector and the grid's policy flights
(:mod:`~mppi_guidance_ros.core.stall_policy`). :class:`ProviderBatch` finds, for a batched solver's flights at once,
the ones whose provider a control step changes nothing in.
"""

from __future__ import annotations

import math

import numpy as np

from .cost_to_go import PEAK_ONLY, CostToGoSettings, _solve_job
from .path_window import exit_radius, next_window, path_window
from .stall_policy import ProgressLog, StallPolicy
from .validation import ConfigError
from .value_worker import SupervisedWorker, WorkerLimits

# ValueProvider.status()'s levels as /diagnostics levels (0 OK, 1 WARN, 2 ERROR; a level not named is OK)
STATUS_LEVEL = {"off": 1, "slow": 1, "failed": 2}


def _same_path(a, b) -> bool:
    """Whether two waypoint arrays are the same path (the same object, called every control step, or equal)."""
    return a is b or (a.shape == b.shape and np.array_equal(a, b))



class ValueProvider:
    """The cost-to-go grid for the current path and wind estimate, recomputed when either moves.

    A grid covers a window of the path ahead of the virtual target (module docstring, "What a grid
    covers"): the next window's grid is requested when the target is past the middle of the current one
    (one that ends before the path's end), and a new wind estimate's grid is of the current window while
    the target is before its middle. Where the window ends at a turn (:attr:`PathWindow.turn`: a hairpin's
    vertex, an out-and-back's turn), the window after it does not depend on the target: its grid is requested
    as soon as the window's own is in, held in :attr:`next`, and takes over once the target reaches the window's
    ``handover`` (a hairpin is flown on the grid of the leg after it, not on the peak alone while that grid is
    computed). A grid is also requested when the path differs from the grid's, or
    the wind estimate is more than ``wind_tolerance`` from the grid's wind *and* has held within
    ``wind_tolerance / 2`` for ``settle`` seconds (an observer converging from zero is not asked for a
    grid of every value it passes) or has been off for ``4 settle`` seconds (a gusty estimate that never
    holds still).

    The term is suspended (:meth:`update` gives ``None``) while the virtual target stalls, and the
    grid's own policy may fly meanwhile (:meth:`policy`): :attr:`stall`, a
    :class:`~mppi_guidance_ros.core.stall_policy.StallPolicy`, decides.

    ``mode``: ``lockstep`` computes a requested grid at once but hands it out only ``delay`` seconds
    (of the caller's clock) after the request, as a real-time worker would (deterministic); ``worker``
    computes it in a separate process and hands it out when done, so that the control loop never waits
    on it (:class:`~mppi_guidance_ros.core.value_worker.SupervisedWorker`, started with the provider, at
    ``nice`` 10: a dead worker is reaped and replaced, a hung one reported and replaced, within
    ``limits``, a :class:`~mppi_guidance_ros.core.value_worker.WorkerLimits`); ``device`` as ``worker``, the grid
    computed by the process's GPU grid thread with every other provider's requests
    (:class:`~mppi_guidance_ros.core.value_service.DeviceGridHandle`: a fleet's many vehicles). One request is in flight
    at a time. :meth:`status` says which grid is in use, for which wind, and why there is none.
    ``solve`` (lockstep mode): what computes a grid, with :func:`_solve_job`'s arguments (the batched
    solvers' :class:`~mppi_guidance_ros.core.mppi_steps.GridMemo`, which shares grids between flights); it may
    return an object with ``result()`` (computed meanwhile, waited for when the grid is handed out: the same
    grid at the same step). ``progress``: where the stall detector keeps its progress history
    (:class:`~mppi_guidance_ros.core.stall_policy.StallPolicy`; the batched solvers' rows of one log)."""

    def __init__(self, settings: CostToGoSettings, airspeed: float, a_max: float, look_ahead: float,
                 mode: str = "lockstep", limits: WorkerLimits | None = None, solve=None, progress=None):
        if mode not in ("lockstep", "worker", "device"):
            raise ConfigError(f"cost_to_go mode: expected lockstep, worker or device, got {mode!r}")
        self.settings = settings
        self.airspeed, self.a_max, self.look_ahead = float(airspeed), float(a_max), float(look_ahead)
        self.mode = mode
        self.limits = limits
        self._solve = solve or _solve_job
        self.grid = None          # the last grid computed
        self.next = None          # the grid of the window after the grid's turn, until the target reaches it
        self._next_failed = None  # the window whose next window's grid was refused (not asked for again)
        self._pending_next = False   # whether the pending request is of the window after the grid's turn
        self.term = None          # what the last update handed out: the grid, PEAK_ONLY or None
        self.off_reason = None    # why that was None: "refused" (this path's grid) or "suspended"
        self.error = None         # why the last request failed (a ConfigError's text), if it did
        self._pending = None      # ((ready_time, grid) or the worker, waypoints, wind, window)
        self._usable = False      # whether the last update's grid prices the target's part of this path
        self._worker = None
        self.requests = 0
        self._anchor = None       # (wind, since): the estimate's recent value and since when it held
        self._off_since = None    # when the estimate first differed from the grid's by > tolerance
        self.stall = StallPolicy(settings, progress)   # the stall detector and the grid's policy flights
        self.seconds, self.iterations = [], []   # of the grids computed
        if mode != "lockstep":
            self._start_worker()

    def _start_worker(self):
        if self.mode == "device":
            from .value_service import DeviceGridHandle  # noqa: PLC0415

            self._worker = DeviceGridHandle(self.limits)   # the process's GPU grid thread
            return
        self._worker = SupervisedWorker(self.limits)   # spawned now: its imports are done before the first request

    @property
    def worker(self):
        """The :class:`~mppi_guidance_ros.core.value_worker.SupervisedWorker` (worker mode; else ``None``)."""
        return self._worker

    def _stale(self, waypoints, wind, ref) -> bool:
        if ref is None:
            return True
        ref_wp, ref_wind = ref
        if not _same_path(ref_wp, waypoints):
            return True
        return math.hypot(wind[0] - ref_wind[0], wind[1] - ref_wind[1]) > self.settings.wind_tolerance

    def update(self, waypoints, wind, now: float, arc: float | None = None):
        """Call once per control step with the path's waypoints, the wind estimate, the time [s] and the
        virtual target's arc length along the path [m]; returns the grid to use, :data:`PEAK_ONLY` while
        the path's first grid is computed, or ``None`` (the term is off: suspended, or the grid was
        refused)."""
        waypoints = np.asarray(waypoints, dtype=float)
        wind = (float(wind[0]), float(wind[1]))
        idle = self._worker is None or self._worker.poll()   # (a dead or hung worker is noticed here)
        if self._pending is not None:
            when, wp, w, win = self._pending
            if self.mode == "lockstep":
                if now >= when[0]:
                    self._install(when[1], wp, w, win)
            elif idle:
                try:
                    g = when.result()
                except ConfigError as exc:   # the job's, or how the worker failed: keep flying without the term
                    g = exc
                self._install(g, wp, w, win)
        self._hand_over(waypoints, arc)
        st = self.settings
        if self._anchor is None or math.hypot(wind[0] - self._anchor[0][0],
                                              wind[1] - self._anchor[0][1]) > 0.5 * st.wind_tolerance:
            self._anchor = (wind, now)
        if self._pending is None:
            current = None if self.grid is None else (self.grid.path, self.grid.wind)
            if self.error is not None:
                current = self.error[1]
            if not self._stale(waypoints, wind, current):
                self._off_since = None
                if self._due(waypoints, arc):   # the target is past the middle of the grid's window
                    self._request(waypoints, wind, now, arc)
            else:
                new_path = current is None or not _same_path(current[0], waypoints)
                if self._off_since is None:
                    self._off_since = now
                held = now - self._anchor[1] >= st.settle
                if held or now - self._off_since >= 4 * st.settle or (new_path and current is not None):
                    self._off_since = None
                    self._request(waypoints, wind, now, arc)
        ours = self.grid is not None and _same_path(self.grid.path, waypoints)
        # (a window's grid prices the rollouts up to three quarters of the way along it: PathWindow.covers)
        usable = ours and (arc is None or self.grid.window is None or self.grid.window.covers(float(arc)))
        if self.grid is not None and not ours:
            self.stall.forget_progress()  # a grid of another path prices nothing useful
        if usable:
            term = self.grid
        elif ours or self.error is None or not _same_path(self.error[1][0], waypoints):
            term = PEAK_ONLY     # this path's first grid, or its next window's, is on the way
        else:
            term = None          # this path's grid was refused: the term is off (status says why)
        self.off_reason = None if term is not None else "refused"
        self._usable = usable
        if term is not None and arc is not None and self.stall.suspended(now, float(arc), usable):
            term, self.off_reason = None, "suspended"
        self.term = term
        return term

    def _due(self, waypoints, arc) -> bool:
        """Whether the next window's grid is due: the target at ``arc`` past the middle of this path's grid's
        window (one that ends before the path's end), or the window ends at a turn and the grid of the one after
        it is neither held nor refused."""
        g = self.grid
        if not (arc is not None and g is not None and g.window is not None and _same_path(g.path, waypoints)
                and g.window.due(float(arc))):
            return False
        return not g.window.turn or (self.next is None and self._next_failed is not g.window)

    def _hand_over(self, waypoints, arc) -> None:
        """The held :attr:`next` grid becomes the grid once the target reaches the turn's handover (dropped where the
        path changed)."""
        nx, g = self.next, self.grid
        if nx is None:
            return
        if g is None or not _same_path(nx.path, waypoints) or not _same_path(g.path, waypoints):
            self.next = None
        elif arc is not None and float(arc) >= g.window.handover:
            self.grid, self.next = nx, None

    def _window(self, waypoints, arc):
        """The window of a request: the current grid's while the target is before its middle (a new wind estimate),
        the one after its turn where it ends at one (:func:`~mppi_guidance_ros.core.path_window.next_window`), else
        the window at the target (:func:`~mppi_guidance_ros.core.path_window.path_window`)."""
        from .path import Path  # noqa: PLC0415

        g = self.grid
        st = self.settings
        if g is not None and g.window is not None and _same_path(g.path, waypoints):
            if not self._due(waypoints, arc):
                return g.window
            if g.window.turn:
                return next_window(Path(waypoints), g.window, st.reach, self.look_ahead, st.distance_weight)
        return path_window(Path(waypoints), 0.0 if arc is None else float(arc), st.reach, self.look_ahead,
                           st.distance_weight)

    def policy(self, state, wind, now: float) -> float | None:
        """The command [m/s^2] of the grid's own policy (:meth:`ValueGrid.policy`) while it flies: for
        ``stall_policy`` seconds from a stall that found this path's grid ready (the target advanced
        less than ``stall_rate`` m/s over ``stall_window`` s: MPPI holds on where the grid knows a
        manoeuvre that no sampled rollout finds, e.g. the turn-around into a strong tail wind at a sharp
        corner, beyond the horizon); ``None`` otherwise, or where the grid knows nothing (MPPI's command
        stands; also while the target is past the part of the path that the grid covers). Call after
        :meth:`update` of the same step."""
        g = self.policy_grid(now)
        return None if g is None else g.policy(state[0], state[1], state[2], wind, self.airspeed, self.a_max)

    def policy_grid(self, now: float):
        """The grid whose policy flies at ``now`` (:meth:`policy`'s; a policy flight that is over ends here), or
        ``None``; the batched solvers look many flights' policies up at once
        (:func:`~mppi_guidance_ros.core.cost_to_go.grid_policies`)."""
        return self.grid if self.stall.flying(now, self._usable) else None

    def restart(self):
        """Forget the stall detector's progress history, a suspension and a policy flight (the grids stay):
        a new start of the controller (``MPPI.reset``) is not judged by the progress before it."""
        self.stall.restart()

    def _request(self, waypoints, wind, now, arc=None):
        self.requests += 1
        win = self._window(waypoints, arc)
        g = self.grid
        self._pending_next = (g is not None and g.window is not None and g.window.turn and win is not g.window
                              and _same_path(g.path, waypoints))
        if self.mode == "lockstep":
            try:
                g = self._solve(win.waypoints, wind, self.airspeed, self.a_max,
                                exit_radius(win, self.look_ahead, self.settings.cell), self.settings)
            except ConfigError as exc:
                g = exc
            self._pending = ((now + self.settings.delay, g), waypoints, wind, win)
            if self.settings.delay <= 0:
                self._install(g, waypoints, wind, win)
            return
        if self._worker is None:
            self._start_worker()
        self._worker.submit(_solve_job, win.waypoints, wind, self.airspeed, self.a_max,
                            exit_radius(win, self.look_ahead, self.settings.cell),
                            self.settings)
        self._pending = (self._worker, waypoints, wind, win)

    def _install(self, g, wp, w, win):
        self._pending = None
        if hasattr(g, "result"):   # lockstep with a ``solve`` that computes in the background: wait for it now
            try:
                g = g.result()
            except ConfigError as exc:
                g = exc
        if self._pending_next:   # the window after the grid's turn: held until the target reaches the handover
            self._pending_next = False
            cur = self.grid
            if cur is None or not _same_path(cur.path, wp):
                pass     # the path changed meanwhile: the window is of no use
            elif isinstance(g, ConfigError):
                self._next_failed = cur.window
            else:
                g.path, g.window = wp, win
                self.next = g
                self.seconds.append(g.seconds)
                self.iterations.append(g.iterations)
            return
        if isinstance(g, ConfigError):
            self.error = (str(g), (wp, w))
            self.grid = None
        else:
            self.error = None
            g.path, g.window = wp, win   # the path the window is of, and the window
            self.grid = g
            self.seconds.append(g.seconds)
            self.iterations.append(g.iterations)

    def status(self) -> tuple[str, str]:
        """``(level, message)``: ``ok``, ``computing`` (no grid for the path yet: the peak alone; or a
        new one on the way), ``policy`` (no progress: the grid's policy flies, :meth:`policy`),
        ``suspended`` (no progress: :class:`~.stall_policy.StallPolicy`), ``off`` (the last request failed:
        the message says why), and in worker mode ``slow`` (a grid computing longer than ``job_warn``) or
        ``failed`` (the worker died or hung: replaced, or given up). :data:`STATUS_LEVEL` maps them to
        /diagnostics levels."""
        computing = ("computing", "cost-to-go: computing the path's grid (until it is ready the term prices the "
                                  "rollouts' peak path distance alone)")
        health = ("ok", "") if self._worker is None else self._worker.health()
        if health[0] == "failed":
            return health
        if self.off_reason == "refused":
            return "off", self.error[0]
        if health[0] == "slow":
            return health
        if self.off_reason == "suspended":
            return self.stall.status()
        if self.term is PEAK_ONLY or self.grid is None:
            return computing     # (PEAK_ONLY also after another path's grid was refused)
        g = self.grid
        msg = (f"cost-to-go: grid for wind ({g.wind[0]:.2f}, {g.wind[1]:.2f}) m/s, {g.shape[1]} x {g.shape[2]} x "
               f"{g.shape[0]} cells, {g.iterations} iterations, {g.seconds:.2f} s")
        if g.window is not None and not g.window.whole:
            msg += f", of the path from {g.window.start:.0f} to {g.window.end:.0f} m"
        if self._worker is not None and self._worker.respawns:
            msg += f"; the worker was replaced {self._worker.respawns} times"
        return ("computing" if self._pending is not None else "ok"), msg

    def report(self) -> dict:
        """What the provider did: requests, suspensions (and how many of them flew the grid's policy) and
        each grid's compute seconds and iterations."""
        return {"requests": self.requests, "suspensions": self.stall.suspensions,
                "policy_flights": self.stall.policy_flights,
                "seconds": [round(t, 3) for t in self.seconds], "iterations": list(self.iterations)}

    def close(self):
        """Stop the worker now: a grid still being computed is dropped (a large one takes long, and a node
        that shuts down must not wait for it); see :meth:`SupervisedWorker.close`."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
            self._pending = None
            self._pending_next = False


class ProviderBatch:
    """The lockstep :class:`ValueProvider` s of ``n`` flights (a batched solver's, all of one ``settings``): which of
    them a control step changes nothing in, found for all at once (:meth:`quiet`), so that only the others' providers
    run :meth:`ValueProvider.update`. ``log``: their stall detectors' progress histories
    (:class:`~mppi_guidance_ros.core.stall_policy.ProgressLog`; a provider's :meth:`row` is its ``progress``).

    After a flight's :meth:`ValueProvider.update`, :meth:`held` notes from its provider what its next update depends
    on (the branches of :meth:`ValueProvider.update`); the next step is *quiet* where, with the same waypoints array,
    a later time and the new wind estimate and target, every one of those branches goes as it went: no pending grid
    due, the wind estimate's anchor held (within half the tolerance), no request (the grid's wind within the
    tolerance and the window not due; or still waiting for the estimate to settle), the grid's window as usable as it
    was, the stall detector still suspended or, recording the step's progress (:meth:`ProgressLog.record`), finding
    no stall. Such an update returns the term it returned last and changes nothing but the progress history. A
    distance to compare with a tolerance that lies within :data:`MARGIN` of it is not trusted to NumPy's ``hypot``
    (``update`` uses ``math.hypot``): that flight's provider runs its update.

    :attr:`term` is each flight's last term, :attr:`gen` counts where it changed (another object), :attr:`span`
    says where the grid's policy flies (:meth:`ValueProvider.policy` has something to do), :attr:`span_t` the
    policy flight's ``(from, until)`` there and :attr:`grid` the provider's grid (what
    :meth:`ValueProvider.policy_grid` reads, noted by :meth:`held`: they change only in an update and where a
    policy flight ends)."""

    MARGIN = 1e-9

    def __init__(self, n: int, settings: CostToGoSettings):
        self.n = n = int(n)
        st = self.settings = settings
        self.log = ProgressLog(n)
        self.half, self.tol = 0.5 * st.wind_tolerance, float(st.wind_tolerance)
        self.m_half, self.m_tol = self.MARGIN * (1.0 + self.half), self.MARGIN * (1.0 + self.tol)
        self.settle, self.settle4 = float(st.settle), 4 * st.settle
        self.window, self.rate = float(st.stall_window), float(st.stall_rate)
        self.valid = np.zeros(n, dtype=bool)     # a hold is noted
        self.wp = [None] * n                     # the waypoints array of the last update
        self.wp_id = np.zeros(n, dtype=np.int64)
        self.now = np.full(n, -np.inf)           # the last update's time
        self.when = np.full(n, np.inf)           # a pending grid's hand-out
        self.anchor = np.zeros((n, 2))
        self.anchor_t = np.zeros(n)
        self.kind = np.zeros(n, dtype=np.int8)   # 0 pending; 1 the grid's wind within the tolerance; 2 off, waiting;
        self.ref = np.zeros((n, 2))              # 3 no grid yet, waiting
        self.off_since = np.zeros(n)
        self.due = np.full(n, np.inf)            # the arc from which the next window is due
        self.cover = np.full(n, np.inf)          # the arc up to which the window is usable
        self.promote = np.full(n, np.inf)        # the arc from which the held next window's grid takes over
        self.ours = np.zeros(n, dtype=bool)
        self.usable = np.zeros(n, dtype=bool)
        self.stall = np.zeros(n, dtype=np.int8)  # 0 not fed; 1 fed, recording; 2 suspended until ``until``
        self.until = np.zeros(n)
        self.term = np.full(n, None, dtype=object)
        self.gen = np.zeros(n, dtype=np.int64)
        self.span = np.zeros(n, dtype=bool)
        self.span_t = np.zeros((n, 2))                 # where span: the policy flight's (from, until) [s]
        self.grid = np.full(n, None, dtype=object)     # the provider's grid after its last update

    def row(self, f: int):
        """Flight ``f``'s progress history (its provider's ``progress``)."""
        return self.log.row(f)

    def forget(self, f) -> None:
        """Flight(s) ``f``: their next update runs (a reset, a new provider)."""
        self.valid[f] = False
        self.span[f] = False

    def held(self, f: int, p: ValueProvider, waypoints, now: float, term) -> None:
        """Note flight ``f``'s provider ``p`` after its update at ``now`` with the path ``waypoints`` (the array given
        to it), which returned ``term``."""
        if term is not self.term[f]:
            self.gen[f] += 1
        self.term[f] = term
        g, st = p.grid, p.stall
        self.span[f] = st.policy_span is not None
        if st.policy_span is not None:
            self.span_t[f] = st.policy_span
        self.grid[f] = g
        ours = g is not None and _same_path(g.path, waypoints)
        ok = (p._worker is None and p.mode == "lockstep" and p._anchor is not None
              and isinstance(waypoints, np.ndarray) and waypoints.dtype == np.float64 and (g is None or ours))
        kind, when, ref, off = 0, math.inf, (0.0, 0.0), 0.0
        if p._pending is not None:   # (lockstep: ((hand-out time, grid), ...); worker: (the worker, ...), not quiet)
            when = float(p._pending[0][0]) if p.mode == "lockstep" else math.inf
        else:
            current = None if g is None else (g.path, g.wind)
            if p.error is not None:
                current = p.error[1]
            if current is not None and not _same_path(current[0], waypoints):
                ok = False    # a new path: requested at once
            elif p._off_since is None:
                kind, ok = 1, ok and current is not None
                ref = current[1] if current is not None else ref
            else:
                kind, off = (2, float(p._off_since)) if current is not None else (3, float(p._off_since))
                ref = current[1] if current is not None else ref
        win = g.window if ours else None
        due = cover = promote = math.inf
        if win is not None and not win.final:
            due = win.start + 0.5 * win.length
            if win.turn:   # (ValueProvider._due: the next window at once, until its grid is held or refused)
                due = math.inf if p.next is not None or p._next_failed is win else -math.inf
                promote = win.handover if p.next is not None else math.inf
            cover = win.cover
        stall = 0
        if p.off_reason != "refused" and self.rate > 0:
            stall = 1 if st.suspended_until is None else 2
        self.valid[f] = ok
        self.wp[f] = waypoints
        self.wp_id[f] = id(waypoints)
        self.now[f], self.when[f] = now, when
        self.anchor[f] = p._anchor[0] if p._anchor is not None else (math.nan, math.nan)
        self.anchor_t[f] = p._anchor[1] if p._anchor is not None else math.nan
        self.kind[f], self.ref[f], self.off_since[f] = kind, ref, off
        self.due[f], self.cover[f], self.promote[f] = due, cover, promote
        self.ours[f], self.usable[f] = ours, p._usable
        self.stall[f], self.until[f] = stall, (st.suspended_until if stall == 2 else 0.0)

    def quiet(self, rows, wp_id, wind, now, arc):
        """Where (A,) bool the update of flights ``rows`` (A,) with the waypoints arrays of ids ``wp_id`` (A,), wind
        estimates ``wind`` (A, 2), times ``now`` (A,) and targets' arcs ``arc`` (A,) is quiet (the class docstring);
        their steps' progress is recorded and their terms are :attr:`term`'s."""
        v = self.valid[rows] & (wp_id == self.wp_id[rows]) & (now > self.now[rows]) & (now < self.when[rows])
        wx, wy = wind[:, 0], wind[:, 1]
        a = self.anchor[rows]
        v &= np.hypot(wx - a[:, 0], wy - a[:, 1]) <= self.half - self.m_half
        kind = self.kind[rows]
        r = self.ref[rows]
        d = np.hypot(wx - r[:, 0], wy - r[:, 1])
        fresh = (kind == 1) & (d <= self.tol - self.m_tol) & (arc < self.due[rows])
        waiting = (((kind == 2) & (d > self.tol + self.m_tol)) | (kind == 3)) & \
            (now - self.anchor_t[rows] < self.settle) & (now - self.off_since[rows] < self.settle4)
        v &= (kind == 0) | fresh | waiting
        v &= (self.ours[rows] & (arc <= self.cover[rows])) == self.usable[rows]
        v &= arc < self.promote[rows]
        sk = self.stall[rows]
        v &= (sk != 2) | (now < self.until[rows])
        rec = np.flatnonzero(v & (sk == 1))
        if rec.size:
            ok = self.log.record(rows[rec], now[rec], arc[rec], self.window, self.rate)
            v[rec[~ok]] = False
        self.now[rows[v]] = now[v]
        return v
