"""The cost-to-go term's stall detector and the grid's policy flights: :class:`StallPolicy`, one per
:class:`~mppi_guidance_ros.core.value_provider.ValueProvider` (its ``stall``).

The term is suspended for ``stall_hold`` seconds when the virtual target has advanced less than
``stall_rate * stall_window`` metres along the path over the last ``stall_window`` seconds: where the grid
promises a manoeuvre that no sampled rollout finds (its interpolation is optimistic by about a cell), the
vehicle would wait for it; without the term the stage costs' progress term moves it on (the wind
envelope's trapezoid at 0.9 V towards 180 deg hovered at the last corner otherwise). Where the path's grid
is ready, the grid's own policy flies that manoeuvre for the first ``stall_policy`` seconds of the
suspension (:meth:`ValueProvider.policy <mppi_guidance_ros.core.value_provider.ValueProvider.policy>`, which
:meth:`MPPI.command <mppi_guidance_ros.core.mppi.MPPI.command>` applies instead of its own command): the
suspension alone still stalled there in 2 of 8 seeds, holding into the wind at the corner for the 20 s
the study allows. The settings are :class:`~mppi_guidance_ros.core.cost_to_go.CostToGoSettings`'
``stall_*`` fields.

(Not the mission's stall watchdog, :class:`~mppi_guidance_ros.core.stall_watchdog.StallWatchdog`, which reports a
stalled mission and may end it.)
"""

from __future__ import annotations

import numpy as np


class StallPolicy:
    """The stall detector of the cost-to-go term and its policy flights; see the module docstring.

    ``suspensions`` and ``policy_flights`` count them; ``suspended_until`` [s] is the current suspension's
    end (``None``: the term is not suspended), ``policy_span`` ``(from, until)`` [s] the current policy
    flight (``None``: none flies). ``progress``: where the progress history is kept (default a list; the batched
    solvers' providers keep theirs in rows of one :class:`ProgressLog`, :meth:`ProgressLog.row`)."""

    def __init__(self, settings, progress=None):
        self.settings = settings
        self._progress = [] if progress is None else progress   # (time, arc of the target) over the last stall_window
        self.suspended_until = None
        self.suspended_since = None
        self.suspensions = 0
        self.policy_span = None
        self.policy_flights = 0

    def suspended(self, now: float, arc: float, with_grid: bool) -> bool:
        """Whether the term is suspended at ``now`` [s] with the target at arc length ``arc`` [m] (call once per
        control step while the term is on). A new suspension with the path's grid ready (``with_grid``) starts
        a policy flight of ``stall_policy`` seconds."""
        st = self.settings
        if not (st.stall_rate > 0 and self._stalled(now, arc)):
            return False
        if self.suspended_since == now and st.stall_policy > 0 and with_grid:   # a new suspension, with a grid
            self.start_policy(now)
        return True

    def start_policy(self, now: float):
        """A policy flight of ``stall_policy`` seconds from ``now`` [s]."""
        self.policy_span = (now, now + self.settings.stall_policy)
        self.policy_flights += 1

    def flying(self, now: float, with_grid: bool) -> bool:
        """Whether the grid's policy flies at ``now`` [s]; a flight that is over, whose clock went back or that
        lost its grid (``with_grid`` false) ends here."""
        span = self.policy_span
        if span is None:
            return False
        if not span[0] <= now < span[1] or not with_grid:
            self.policy_span = None
            return False
        return True

    def forget_progress(self):
        """Start the progress history again (the target's progress on another path's grid judges nothing)."""
        self._progress.clear()

    def restart(self):
        """Forget the progress history, a suspension and a policy flight (the counts stay): a new start of the
        controller (``MPPI.reset``) is not judged by the progress before it."""
        self._progress.clear()
        self.suspended_until = self.suspended_since = None
        self.policy_span = None

    def status(self) -> tuple[str, str]:
        """``(level, message)`` of a suspended term: ``policy`` while the grid's policy flies, else
        ``suspended`` (:meth:`ValueProvider.status <mppi_guidance_ros.core.value_provider.ValueProvider.status>`)."""
        st = self.settings
        why = (f"the target advanced less than {st.stall_rate:g} m/s over {st.stall_window:g} s; "
               f"{self.suspensions} times so far, {self.policy_flights} with the grid's policy")
        if self.policy_span is not None:
            return "policy", (f"cost-to-go: stalled; the grid's policy flies for {st.stall_policy:g} s, then MPPI "
                              f"without the term until {st.stall_hold:g} s ({why})")
        return "suspended", f"cost-to-go: suspended for {st.stall_hold:g} s ({why})"

    def _stalled(self, now, arc) -> bool:
        st = self.settings
        if self.suspended_until is not None:
            if now < self.suspended_until:
                return True
            self.suspended_until = None
            self._progress.clear()
        pr = self._progress
        if pr and (now < pr[-1][0] or arc < pr[-1][1] - 1e-9 or now - pr[-1][0] > st.stall_window):
            # a clock or a target that went back (a reset, a new mission), or a gap longer than the window
            # (no update in between: nothing to judge the progress by, e.g. a clock that jumped from a
            # count of control steps to the node's time): start again
            pr.clear()
        pr.append((now, arc))
        while len(pr) > 2 and pr[1][0] <= now - st.stall_window:
            pr.pop(0)
        if now - pr[0][0] >= st.stall_window and \
                arc - pr[0][1] < st.stall_rate * (now - pr[0][0]):
            self.suspended_until = now + st.stall_hold
            self.suspended_since = now
            self.suspensions += 1
            return True
        return False


class ProgressLog:
    """The progress histories of the stall detectors of ``n`` flights (:class:`StallPolicy`'s ``(time, arc)`` lists)
    in two arrays, a ring of samples per flight: :meth:`row` is flight f's history as the list its
    :class:`StallPolicy` keeps, and :meth:`record` is :meth:`StallPolicy._stalled`'s step (the sample appended, the
    history cut to the window, the stall check) for many flights at once, for the flights whose step changes
    nothing else (the batched solvers' steps: :meth:`~mppi_guidance_ros.core.value_provider.ProviderBatch.quiet`)."""

    def __init__(self, n: int, capacity: int = 64):
        self.n, self.cap = int(n), int(capacity)
        self.t = np.zeros((self.n, self.cap))
        self.arc = np.zeros((self.n, self.cap))
        self.lo = np.zeros(self.n, dtype=np.int64)   # the oldest sample's count (its place: count % cap)
        self.hi = np.zeros(self.n, dtype=np.int64)   # one past the newest's

    def row(self, f: int) -> "ProgressRow":
        return ProgressRow(self, int(f))

    def _grow(self, need: int) -> None:
        cap = self.cap
        while cap < need:
            cap *= 2
        span = int((self.hi - self.lo).max()) if self.n else 0
        k = self.lo[:, None] + np.arange(span)[None, :]
        live = k < self.hi[:, None]
        r = np.broadcast_to(np.arange(self.n)[:, None], k.shape)[live]
        k = k[live]
        for name in ("t", "arc"):
            old, new = getattr(self, name), np.zeros((self.n, cap))
            new[r, k % cap] = old[r, k % self.cap]
            setattr(self, name, new)
        self.cap = cap

    def append(self, f: int, t: float, arc: float) -> None:
        if self.hi[f] - self.lo[f] >= self.cap:
            self._grow(self.cap + 1)
        k = self.hi[f] % self.cap
        self.t[f, k], self.arc[f, k] = t, arc
        self.hi[f] += 1

    def record(self, rows, now, arc, window: float, rate: float):
        """:meth:`StallPolicy._stalled` at ``now`` (A,) with the targets at ``arc`` (A,) for flights ``rows`` (A,)
        that are not suspended: where the step neither starts the history again (a clock or target that went back,
        a gap longer than ``window``) nor finds a stall, the sample is recorded and the history cut as
        ``_stalled`` does; returns where (A,) bool. The others are left as they were (their detector's own step
        does it)."""
        lo, hi = self.lo[rows], self.hi[rows]
        if rows.size and int((hi - lo).max()) + 1 > self.cap:
            self._grow(int((hi - lo).max()) + 1)
        cap = self.cap
        has = hi > lo
        last = (hi - 1) % cap
        lt, la = self.t[rows, last], self.arc[rows, last]
        again = has & ((now < lt) | (arc < la - 1e-9) | (now - lt > window))
        at = hi % cap            # the new sample, past the history (kept only where the step is committed)
        self.t[rows, at], self.arc[rows, at] = now, arc
        hi1 = hi + 1
        cut = now - window
        lo1 = lo.copy()
        while True:
            pop = (hi1 - lo1 > 2) & (self.t[rows, (lo1 + 1) % cap] <= cut)
            if not pop.any():
                break
            lo1 += pop
        t0, a0 = self.t[rows, lo1 % cap], self.arc[rows, lo1 % cap]
        stall = (now - t0 >= window) & (arc - a0 < rate * (now - t0))
        ok = ~(again | stall)
        self.hi[rows[ok]], self.lo[rows[ok]] = hi1[ok], lo1[ok]
        return ok


class ProgressRow:
    """Flight f's progress history in a :class:`ProgressLog`, with the list operations :class:`StallPolicy` uses
    (``len``, truth, ``[i]``, ``append``, ``pop(0)``, ``clear``); items are ``(time, arc)`` tuples of floats."""

    __slots__ = ("log", "f")

    def __init__(self, log: ProgressLog, f: int):
        self.log, self.f = log, f

    def __len__(self) -> int:
        return int(self.log.hi[self.f] - self.log.lo[self.f])

    def __bool__(self) -> bool:
        return bool(self.log.hi[self.f] > self.log.lo[self.f])

    def __getitem__(self, i: int):
        lg, f = self.log, self.f
        n = int(lg.hi[f] - lg.lo[f])
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError("progress index out of range")
        k = (int(lg.lo[f]) + i) % lg.cap
        return float(lg.t[f, k]), float(lg.arc[f, k])

    def __iter__(self):
        return iter([self[i] for i in range(len(self))])

    def append(self, item) -> None:
        self.log.append(self.f, float(item[0]), float(item[1]))

    def pop(self, i: int = -1):
        v = self[i]
        if i == 0:
            self.log.lo[self.f] += 1
        elif i in (-1, len(self) - 1):
            self.log.hi[self.f] -= 1
        else:
            raise IndexError("progress: only the oldest or the newest sample can be removed")
        return v

    def clear(self) -> None:
        self.log.lo[self.f] = self.log.hi[self.f]
