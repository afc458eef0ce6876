"""The cost-to-go term's stall detector and the grid's policy flights: :class:`StallPolicy`, one per
:class:`~mppi_guidance_ros.core.cost_to_go.ValueProvider` (its ``stall``).

The term is suspended for ``stall_hold`` seconds when the virtual target has advanced less than
``stall_rate * stall_window`` metres along the path over the last ``stall_window`` seconds: where the grid
promises a manoeuvre that no sampled rollout finds (its interpolation is optimistic by about a cell), the
vehicle would wait for it; without the term the stage costs' progress term moves it on (the wind
envelope's trapezoid at 0.9 V towards 180 deg hovered at the last corner otherwise). Where the path's grid
is ready, the grid's own policy flies that manoeuvre for the first ``stall_policy`` seconds of the
suspension (:meth:`ValueProvider.policy <mppi_guidance_ros.core.cost_to_go.ValueProvider.policy>`, which
:meth:`MPPI.command <mppi_guidance_ros.core.mppi.MPPI.command>` applies instead of its own command): the
suspension alone still stalled there in 2 of 8 seeds, holding into the wind at the corner for the 20 s
the study allows. The settings are :class:`~mppi_guidance_ros.core.cost_to_go.CostToGoSettings`'
``stall_*`` fields.

(Not the mission's stall watchdog, :class:`~mppi_guidance_ros.core.stall_watchdog.StallWatchdog`, which reports a
stalled mission and may end it.)
"""

from __future__ import annotations


class StallPolicy:
    """The stall detector of the cost-to-go term and its policy flights; see the module docstring.

    ``suspensions`` and ``policy_flights`` count them; ``suspended_until`` [s] is the current suspension's
    end (``None``: the term is not suspended), ``policy_span`` ``(from, until)`` [s] the current policy
    flight (``None``: none flies)."""

    def __init__(self, settings):
        self.settings = settings
        self._progress = []       # (time, arc length of the target) over the last stall_window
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
        self._progress = []

    def restart(self):
        """Forget the progress history, a suspension and a policy flight (the counts stay): a new start of the
        controller (``MPPI.reset``) is not judged by the progress before it."""
        self._progress = []
        self.suspended_until = self.suspended_since = None
        self.policy_span = None

    def status(self) -> tuple[str, str]:
        """``(level, message)`` of a suspended term: ``policy`` while the grid's policy flies, else
        ``suspended`` (:meth:`ValueProvider.status <mppi_guidance_ros.core.cost_to_go.ValueProvider.status>`)."""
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
            self._progress = []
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
