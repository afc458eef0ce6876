"""Stall watchdog: along-path progress below a bound for a set time -> WARN, then ERROR.

Pure logic (no ROS): the controller node feeds it the time and the virtual target's arc
position and publishes :meth:`StallWatchdog.update`'s :class:`StallStatus` on ``/diagnostics``.

Definition. The *progress rate* at time ``t`` is the arc length the virtual target advanced over
the last ``window`` seconds, divided by the time actually covered: ``(s(t) - s(t_0)) / (t - t_0)``
with ``t_0`` the latest sample at or before ``t - window`` (so at least one window is covered). The vehicle is *stalled* while that
rate is below ``min_rate`` [m/s]; ``stalled_for`` is the time since the rate was last at or above
the bound (0 while progressing). Levels: ``OK`` below ``warn_after`` seconds of stall, ``WARN``
from ``warn_after``, ``ERROR`` from ``error_after``. Until one full ``window`` has been seen
(start, reset) the rate is unknown and the level is ``OK``; a completed mission is ``OK``.

The watchdog only *reports*; what the controller does on ERROR is the node's business (and is
documented with the node). A sample with a time earlier than the last one (a simulation reset,
a time jump backwards) restarts the watchdog; a non-finite time or arc raises ``ValueError``.
Levels use the numeric values of ``diagnostic_msgs/DiagnosticStatus`` (0 OK, 1 WARN, 2 ERROR).

Usage::

    wd = StallWatchdog(StallConfig(min_rate=1.0, warn_after=3.0, error_after=10.0))
    status = wd.update(t, arc_position(path, target_state))
    if status.level >= WARN: ...   # status.message says why, status.rate and .stalled_for give numbers
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .validation import ConfigError, positive

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}


@dataclass(frozen=True)
class StallConfig:
    """``min_rate`` [m/s] along-path progress bound; ``window`` [s] over which the rate is measured;
    ``warn_after`` / ``error_after`` [s] of continuous stall before WARN / ERROR."""

    min_rate: float = 1.0
    window: float = 2.0
    warn_after: float = 3.0
    error_after: float = 10.0

    def validated(self, where: str = "stall") -> "StallConfig":
        for n in ("min_rate", "window", "warn_after", "error_after"):
            positive(getattr(self, n), f"{where}.{n}")
        if self.error_after < self.warn_after:
            raise ConfigError(f"{where}.error_after: {self.error_after} must be >= warn_after {self.warn_after}")
        return self


@dataclass(frozen=True)
class StallStatus:
    level: int                 # OK / WARN / ERROR (diagnostic_msgs levels)
    message: str
    rate: float | None         # measured progress rate [m/s]; None until one window is seen
    stalled_for: float         # [s] of continuous stall (0 while progressing)
    arc: float                 # the last arc position [m]

    @property
    def level_name(self) -> str:
        return LEVEL_NAMES[self.level]


def arc_position(path, target) -> float:
    """Arc length [m] from the first waypoint to the virtual target ``(seg, s)``."""
    return float(path.arc_start[int(target.seg)] + float(target.s))


class StallWatchdog:
    """See the module docstring. ``update(t, arc, complete=False) -> StallStatus``; ``reset()``."""

    def __init__(self, config: StallConfig | None = None):
        self.config = (config or StallConfig()).validated()
        self.reset()

    def reset(self):
        self._samples = deque()         # (t, arc), oldest first, spanning about one window
        self._t_first = None
        self._stall_since = None
        self.status = StallStatus(OK, "no progress data yet", None, 0.0, 0.0)

    def update(self, t: float, arc: float, complete: bool = False) -> StallStatus:
        t, arc = float(t), float(arc)
        if not (math.isfinite(t) and math.isfinite(arc)):
            raise ValueError(f"stall watchdog: time and arc must be finite, got t={t!r}, arc={arc!r}")
        c = self.config
        if self._samples and t < self._samples[-1][0]:
            self.reset()
        if self._t_first is None:
            self._t_first = t
        self._samples.append((t, arc))
        while len(self._samples) > 2 and self._samples[1][0] <= t - c.window:
            self._samples.popleft()
        if complete:
            self._stall_since = None
            self.status = StallStatus(OK, "mission complete", None, 0.0, arc)
            return self.status
        if t - self._t_first < c.window:
            self.status = StallStatus(OK, f"measuring progress (first {c.window:g} s)", None, 0.0, arc)
            return self.status
        t0, s0 = self._samples[0]
        rate = (arc - s0) / (t - t0) if t > t0 else 0.0
        if rate >= c.min_rate:
            self._stall_since = None
            self.status = StallStatus(OK, f"progress {rate:.2f} m/s", rate, 0.0, arc)
            return self.status
        if self._stall_since is None:
            self._stall_since = t
        stalled = t - self._stall_since
        level = ERROR if stalled >= c.error_after else WARN if stalled >= c.warn_after else OK
        msg = (f"along-path progress {rate:.2f} m/s below {c.min_rate:g} m/s for {stalled:.1f} s"
               + (" (stalled)" if level == ERROR else " (slow)" if level == WARN else ""))
        self.status = StallStatus(level, msg, rate, stalled, arc)
        return self.status
