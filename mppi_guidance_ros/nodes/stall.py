"""Stall watchdog on /diagnostics: the virtual target's along-path progress (core/stall_watchdog.py), WARN then ERROR."""

from __future__ import annotations

from ..core.validation import ConfigError
from ..core.stall_watchdog import StallConfig, StallWatchdog, arc_position
from .diagnostics import DIAG_ERROR, DIAG_WARN
from .params import ParamSpec


def stall_specs() -> list[ParamSpec]:
    return [
        ParamSpec("stall.min_rate", 0.5, "stall watchdog: along-path progress of the virtual target below this "
                  "(over min(2 s, stall.warn_after) of stamp time) is a stall; 0 turns the watchdog off", "m/s",
                  0.0, 1000.0),
        ParamSpec("stall.warn_after", 3.0, "stall watchdog: /diagnostics WARN after this long stalled", "s",
                  0.01, 3600.0),
        ParamSpec("stall.error_after", 10.0, "stall watchdog: /diagnostics ERROR after this long stalled "
                  "(>= stall.warn_after)", "s", 0.01, 3600.0),
    ]


class StallMonitor:
    """Feeds :class:`~mppi_guidance_ros.core.stall_watchdog.StallWatchdog` from the controller's tracked
    target and raises the node's diagnostics level. It only reports: the controller keeps flying its
    solution (what to do about a stall - a baseline, a loiter, a new path - is the flight stack's call)."""

    def __init__(self):
        self.watchdog: StallWatchdog | None = None
        self.status = None

    def configure(self, v: dict) -> None:
        """From the ``stall.*`` values; raises :class:`ConfigError` naming the parameter."""
        if v["stall.error_after"] < v["stall.warn_after"]:
            raise ConfigError(f"stall.error_after: {v['stall.error_after']} s must be >= stall.warn_after "
                              f"{v['stall.warn_after']} s")
        if v["stall.min_rate"] <= 0.0:
            self.watchdog, self.status = None, None
            return
        cfg = StallConfig(min_rate=v["stall.min_rate"], window=min(2.0, v["stall.warn_after"]),
                          warn_after=v["stall.warn_after"], error_after=v["stall.error_after"])
        self.watchdog = StallWatchdog(cfg)
        self.status = None

    def reset(self) -> None:
        """A new path (or a new mission on it): progress is measured afresh."""
        if self.watchdog is not None:
            self.watchdog.reset()
        self.status = None

    def update(self, ns: int, path, target_state, complete: bool) -> None:
        if self.watchdog is not None and path is not None:
            self.status = self.watchdog.update(ns / 1e9, arc_position(path, target_state), complete)

    def apply(self, level: int, message: str, values: dict) -> tuple[int, str]:
        st = self.status
        if st is None:
            return level, message
        values["stall.rate"] = "unknown" if st.rate is None else float(st.rate)
        values["stall.stalled_for"] = float(st.stalled_for)
        if st.level > 0:
            mine = DIAG_ERROR if st.level >= 2 else DIAG_WARN
            if mine > level:
                return mine, f"stall: {st.message}"
            return level, f"{message}; stall: {st.message}"
        return level, message
