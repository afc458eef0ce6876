"""Fleet mode's ``/diagnostics`` (:mod:`.fleet`): the node's one status over every vehicle, and the check that commands
flow where odometry does."""

from __future__ import annotations

import time

from .diagnostics import DIAG_ERROR, DIAG_OK, DIAG_WARN


class FleetHealth:
    """The health of a :class:`~.fleet.FleetControl` (a base class of it: it reads the fleet's own state)."""

    def flow_health(self) -> tuple[int, list]:
        """ERROR where commands do not flow: a vehicle whose odometry flows (a path, fresh odometry, mission not
        complete) without a command for ``max(max_command_age, 5 control_dt)`` (steady clock), and a fleet where
        paths are set but no vehicle's odometry has come ``odom_timeout`` after its path. ``(level, reasons)``."""
        p, now = self.node.params, time.monotonic()
        limit = max(p["max_command_age"], 5.0 * self.node.config.control_dt)
        out = []
        flying = [v for v in self.vehicles if v.path is not None and not v.inputs.complete]
        for v in flying:
            i = v.inputs
            if v.live and i.first_odom_steady is not None:
                since = max(t for t in (i.last_cmd_steady, i.first_odom_steady, v.path_steady) if t is not None)
                if now - since > limit:
                    what = "no command yet" if i.last_cmd_steady is None else "no command"
                    out.append(f"{v.name}: odometry flows, {what} for {1e3 * (now - since):.0f} ms")
        waiting = [v for v in flying if v.inputs.last_rx_ns[0] is None and now - v.path_steady > p["odom_timeout"]]
        if flying and len(waiting) == len(flying):
            out.append(f"no vehicle's odometry has come: {len(flying)} with a path, for "
                       f"{min(now - v.path_steady for v in flying):.1f} s or more")
        return (DIAG_ERROR if out else DIAG_OK), out

    def health(self):
        node = self.node
        level, parts = DIAG_OK, []
        values = {"device": self.device, "backend": node.backend, "vehicles": len(self.vehicles),
                  "samples": node.config.samples, "horizon": node.config.horizon, "ticks": self.ticks,
                  "partial_ticks": self.partial_ticks, "last_batch": self.last_batch}
        if self.device_note:
            values["device_note"] = self.device_note
        if self.solve_times:
            values["tick_solve_time_ms"] = 1e3 * self.solve_times[-1]
            values["tick_solve_time_mean_ms"] = 1e3 * sum(self.solve_times) / len(self.solve_times)
        for v in self.vehicles:
            lv, msg, vals = v.inputs.health()
            if v.path is None and lv <= DIAG_WARN:   # (its inputs are subscribed to once its path has come)
                lv, msg = DIAG_WARN, "no path yet"
            values.update({f"{v.name}.{k}": x for k, x in vals.items()})
            values[f"{v.name}.solves"] = v.solves
            if v.ess is not None:
                values[f"{v.name}.ess"] = v.ess
            if lv > DIAG_OK:
                parts.append(f"{v.name}: {msg}")
            level = max(level, lv)
        flow_level, flow = self.flow_health()
        if flow:
            parts[:0] = flow
            level = max(level, flow_level)
        if self.fallback_reason:
            values["fallback_reason"] = self.fallback_reason
            level = max(level, DIAG_WARN)
            parts.insert(0, "running on the CPU after a CUDA error")
        if self._failing:
            level = DIAG_ERROR
            parts.insert(0, "solver error: commanding zero")
        values["mode"] = "realtime" if self.realtime else "lockstep"
        if self.rt is not None:
            rt_level, why, rt_values = self.rt.health()
            values.update(rt_values)
            if why:
                parts.insert(0, why)
            level = max(level, rt_level)
        return level, "; ".join(parts) or "ok", values
