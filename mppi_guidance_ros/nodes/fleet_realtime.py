"""Fleet mode in real time (:mod:`.fleet`; ``mode: realtime``, or ``auto`` without ``use_sim_time``).

Each tick (a steady timer at ``control_dt``) first reads every vehicle's inputs that came since the last one
(:mod:`.fleet_inputs`: taken from the subscriptions, not executor callbacks); a vehicle's due pose waits as its
newest (a newer one replaces it, ``poses_dropped``), and the tick hands the newest due pose of every vehicle to
one worker thread for one batched solve (the executor keeps ticking and running the watchdog); the commands are
published from the executor thread when it is done. Each vehicle's solve starts from its pose predicted forward by
the median latency of its recent commands (``latency_compensation``), its warm start shifted by the control ticks
since its last solve. Diagnostics: the tick's solve time, deadline misses (a command out later than
``control_dt`` after its pose), per-vehicle latency; WARN / ERROR as the single controller (docs/NODES.md,
"Real time").
"""

from __future__ import annotations

import sys
import time
from collections import deque

from rclpy.clock import Clock, ClockType

from .diagnostics import DIAG_ERROR, DIAG_OK, DIAG_WARN
from .latency import median_latency, predict_pose, ticks_after
from .solve_worker import SWITCH_INTERVAL, SolveWorker
from .stats import RollingStats


class FleetRealtime:
    """The real-time side of a :class:`~mppi_guidance_ros.nodes.fleet.FleetControl`: the tick timer, the worker,
    the warm-start alignment and latency compensation of each vehicle, and the real-time statistics."""

    def __init__(self, fleet):
        self.fleet = fleet
        self.node = node = fleet.node
        for v in fleet.vehicles:
            v.inputs.realtime = True
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        self.worker = SolveWorker(node, self._done, name="fleet_solve")
        self.tick_times = RollingStats(200)   # [s] the worker's batched solves
        self.misses = 0                       # commands published later than control_dt after their pose
        self.first_miss_ns = None
        self._miss_walls = deque(maxlen=256)
        self.ticks_skipped = 0
        self.last_level = 0                   # the real-time level last published (a rise goes out at once)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # (in every lifecycle state: while inactive the tick only takes the inputs and drops them, as gated
        # callbacks do; nodes/fleet_inputs.py)
        self._tick_timer = node.create_timer(node.config.control_dt, self._on_tick, clock=self._steady, always=True)
        self._tick_period = node.config.control_dt

    def _on_tick(self) -> None:
        """Steady timer, executor thread: every vehicle's inputs that came since the last tick (the fleet's
        :class:`~.fleet_inputs.InputDrain`), then the newest due pose of every vehicle to the worker, one batch."""
        fleet = self.fleet
        if abs(self.node.config.control_dt - self._tick_period) > 1e-12:  # control_dt changed at run time
            self._tick_timer.cancel()
            self._tick_period = self.node.config.control_dt
            self._tick_timer = self.node.create_timer(self._tick_period, self._on_tick, clock=self._steady,
                                                      always=True)
        if not self.node.active:   # lifecycle: nothing runs (the inputs that came are dropped)
            if fleet.drain is not None:
                fleet.drain.drain()
            return
        self.worker.poll()
        if fleet.drain is not None:
            fleet.drain.drain()
        if not fleet.pending or self.worker.busy:
            return
        items = fleet.take_pending()
        held = {i: fleet.vehicles[i].accel for i, _ in items}
        self.worker.submit(lambda: self._job(items, held))

    def _job(self, items, held):
        """Worker thread: warm starts aligned, poses predicted by each vehicle's latency, one batched solve."""
        fleet, node = self.fleet, self.node
        with node._solver_lock:
            t0 = time.perf_counter()
            ctrl_ns = int(round(node.config.control_dt * 1e9))
            ready, shifts = [], []
            for i, e in items:
                v = fleet.vehicles[i]
                if v.path is None:
                    continue
                if v.reset_requested:
                    fleet.cold_start(v)
                ns, state = e[0], e[1]
                if v.steps > 0 and v.job_ns is not None:
                    extra = ticks_after(ns, v.job_ns, ctrl_ns) - 1
                    if extra > 0:
                        shifts.append((v, extra))
                        self.ticks_skipped += extra
                v.job_ns = ns
                delay = median_latency(v.solve_latency, node.params) if v.steps > 0 else 0.0
                if delay > 0.0:
                    state = predict_pose(state, held[i], e[3], node.params["airspeed"], node.config.a_max, delay)
                ready.append((i, (ns, state, e[2], e[3], e[4])))
            fleet.shift_sequences(shifts)
            out = fleet.solve(ready, publish=False) if ready else []
            return ready, out, time.perf_counter() - t0

    def _done(self, result) -> None:
        """Executor thread: publish the batch's commands."""
        fleet, node = self.fleet, self.node
        if isinstance(result, Exception):
            fleet.worker_failed(result)
            return
        items, out, took = result
        self.tick_times.add(took)
        fleet.count_tick(len(items), took)
        now = node.get_clock().now().nanoseconds
        dt = node.config.control_dt
        missed = False
        for (i, e), accel in zip(items, out):
            v = fleet.vehicles[i]
            v.setpoints.publish(e[0], accel, e[1][2])
            v.inputs.publish_command(e[0], accel)
            lat = (now - e[0]) / 1e9
            if 0 <= lat <= node.params["max_stamp_jump"]:
                v.solve_latency.add(lat)
                if lat > dt:
                    missed = True
        if missed:
            self.misses += 1
            self._miss_walls.append(time.monotonic())
            if self.first_miss_ns is None:
                self.first_miss_ns = now
            if self.last_level < 1:
                node.publish_diagnostics(None)  # say so now, not at the next period
        fleet.publish_optimal_later()

    def level(self) -> tuple[int, str]:
        """Real-time level and reason: an old command (ERROR), recent deadline misses or a slow batch (WARN)."""
        node = self.node
        now = node.get_clock().now().nanoseconds
        for v in self.fleet.vehicles:
            i = v.inputs
            if v.live and i.last_ns is not None:
                age = (now - i.last_ns) / 1e9
                if node.params["max_command_age"] < age <= node.params["max_stamp_jump"]:
                    return DIAG_ERROR, (f"{v.name}: command answers a pose {1e3 * age:.0f} ms old (max_command_age "
                                        f"{node.params['max_command_age']} s)")
        t = time.monotonic()
        recent = sum(1 for w in self._miss_walls if t - w <= max(1.0, node.params["diagnostics_period"]))
        if recent:
            return DIAG_WARN, f"deadline missed {recent}x in the last second (control_dt {node.config.control_dt} s)"
        p95 = self.tick_times.percentile(95)
        if p95 is not None and len(self.tick_times) >= 5 and p95 > node.config.control_dt:
            return DIAG_WARN, f"batched solve p95 {1e3 * p95:.1f} ms exceeds control_dt {node.config.control_dt} s"
        return DIAG_OK, ""

    def health(self) -> tuple[int, str, dict]:
        """The real-time level, its reason and the values of /diagnostics; the level is remembered as the one
        last published."""
        values = self.tick_times.values("tick_solve_time")
        values.update({"deadline_misses": self.misses, "warm_start_ticks_skipped": self.ticks_skipped})
        if self.first_miss_ns is not None:
            values["first_miss_at"] = f"{self.first_miss_ns / 1e9:.6f}"
        for v in self.fleet.vehicles:
            values.update(v.inputs.latency.values(f"{v.name}.latency"))
            values[f"{v.name}.poses_dropped"] = v.inputs.poses_dropped
        level, why = self.level()
        self.last_level = level
        return level, why, values

    def stop(self) -> None:
        self.worker.stop()
