"""Real time of ``mppi_controller``: its parameters, and :class:`RealtimeControl` (the mode, the solve worker,
the deadline policy's reduced-K instances, the statistics and their diagnostics).

Its parts: :mod:`.solve_worker` (the worker thread), :mod:`.deadline` (the deadline policy),
:mod:`.latency` (latency compensation, the warm start across dropped poses), :mod:`.stats` (rolling statistics).
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque

from .deadline import SOLVE_BUDGET, DeadlineAdapter, fitting_samples
from .inputs import PENDING
from .latency import median_latency, predict_pose, shift_sequence, ticks_after
from .solve_worker import SWITCH_INTERVAL, SolveWorker
from .stats import RollingStats

MODES = ("auto", "lockstep", "realtime")
DEADLINE_POLICIES = ("none", "adapt")


def realtime_specs():
    """The real-time parameters of ``mppi_controller`` (docs/NODES.md, "Real time")."""
    from .params import ParamSpec  # noqa: PLC0415

    return [
        ParamSpec("mode", "auto", "lockstep: solve in the callback, every pose in stamp order (the simulator's "
                  "step handshake; deterministic); realtime: solve in one worker thread on the newest pose; "
                  "auto: realtime unless use_sim_time, and realtime as soon as poses are seen not to wait "
                  "for the commands", "", choices=MODES, read_only=True),
        ParamSpec("deadline_policy", "none", "realtime: none, or adapt (shrink iterations, then the active "
                  "samples K, to meet control_dt; grow back with slack)", "", choices=DEADLINE_POLICIES),
        ParamSpec("min_samples", 512, "adapt: the fewest active samples K (fewer flew the trapezoid badly at N = 100 "
                  "on the CPU: K = 128, 4.4 m cross-track error)", "", 1, 1 << 24),
        ParamSpec("warmup_max_time", 0.1, "realtime: a cold start's warm-up iterations are also bounded by this "
                  "time (from the measured time per iteration)", "s", 1e-4, 60.0),
        ParamSpec("latency_compensation", True, "realtime: solve from the pose predicted forward by the median "
                  "latency of the recent solved commands (pose stamp to publish, node clock), under the command "
                  "in effect and the wind estimate, so that the new sequence starts when it takes effect", ""),
        ParamSpec("max_command_age", 0.5, "realtime: diagnostics ERROR when the newest command answers a pose "
                  "older than this (node clock)", "s", 1e-3, 3600.0),
    ]


class RealtimeControl:
    """The real-time side of ``mppi_controller``: mode, worker, deadline policy and statistics.

    In ``lockstep`` it only keeps statistics (the node solves in its callback, as before). In
    ``realtime`` the node hands each due solve to :meth:`submit`; one :class:`SolveWorker`
    thread runs it on the newest inputs while the executor keeps taking messages and running
    the watchdog; the command is published from the executor thread when the solve is done.
    """

    def __init__(self, node):
        self.node = node
        p = node.params
        self.lock = node._solver_lock
        self.mode = p["mode"]
        use_sim_time = bool(node.get_parameter("use_sim_time").value)
        if self.mode == "auto":
            self.mode = "lockstep" if use_sim_time else "realtime"
            if use_sim_time:
                node.inputs.on_not_lockstep = self._not_lockstep
        self.worker = None
        self.solve_times = RollingStats(200)   # [s] every solve
        self.solve_latency = RollingStats(50)  # [s] pose stamp -> publish of the recent solved commands
        self.compensated_s = 0.0               # [s] the last solve's latency compensation
        self.ticks_skipped = 0                 # control ticks the warm start was shifted over (poses dropped)
        self._job_ns = None                    # stamp of the pose the worker solved last (its warm start's)
        self.misses = 0                        # solved commands published later than control_dt after their pose
        self.misses_avoided = 0                # adapt: solves whose full-size time would have missed
        self.first_miss_ns = None              # node clock of the first miss
        self._miss_walls = deque(maxlen=64)    # steady time of recent misses
        self.reset_requested = False
        self.adapter = None
        self.instances = {}                    # K -> MPPI at reduced sizes (adapt)
        self.active = None                     # the MPPI instance in use (realtime)
        self.t_iter_full = None                # [s] measured time of one iteration at the full K
        self.hold_note = None                  # the start-up verdict: why control_dt cannot be held
        self.last_level = 0
        self._next_tick_ns = None              # realtime: the next control tick (stamp time)
        if self.mode == "realtime":
            self._start_realtime()

    # -- mode ----------------------------------------------------------------
    INPUT_DEPTH = 5  # realtime: history of the odom / target / estimate subscriptions (50 ms at 100 Hz)

    @classmethod
    def input_depth(cls, node) -> int | None:
        """The input history for the node's mode: shallow when it starts in real time (no backlog
        to work through), the stream default (100) otherwise."""
        mode = node.params["mode"]
        if mode == "realtime" or (mode == "auto" and not node.get_parameter("use_sim_time").value):
            return cls.INPUT_DEPTH
        return None

    @property
    def realtime(self) -> bool:
        return self.mode == "realtime"

    def _start_realtime(self) -> None:
        self.mode = "realtime"
        self.node.inputs.realtime = True
        # The executor thread must get the GIL back quickly while the worker computes (Python's
        # default switch interval, 5 ms, is half a 100-Hz control period).
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        self.worker = SolveWorker(self.node, self._done)

    def _not_lockstep(self, why: str) -> None:
        self.node.get_logger().warning(f"mode auto: {why}: the odometry does not wait for the commands (not a "
                                       "lockstep simulator); solving in real time on the newest pose from now on")
        self._start_realtime()
        if self.node.mppi is not None:
            self.on_new_mppi()

    def stop(self) -> None:
        if self.worker is not None:
            self.worker.stop()

    # -- the solver instances --------------------------------------------------
    def on_new_mppi(self) -> None:
        """A (new) full-size MPPI: forget reduced instances, measure one iteration (realtime)."""
        self.instances = {}
        self.active = self.node.mppi
        if self.realtime and self.t_iter_full is None and self.node._pending is None and not self.worker.busy:
            self._submit(self._probe, ("probe",))  # else the first solve measures (a 1-iteration cold start)

    def config_changed(self) -> None:
        self.instances = {}
        self.active = self.node.mppi
        if self.adapter is not None:
            self._make_adapter()

    def cold_start(self) -> None:
        """Forget the warm start of every instance: now when the worker is idle (called on the
        executor thread, the only one that submits), else before the worker's next solve."""
        if self.worker is not None and self.worker.busy:
            self.reset_requested = True
            return
        self.reset_requested = False
        for m in [self.node.mppi, *self.instances.values()]:
            if m is not None:
                m.reset()

    def _make_adapter(self) -> None:
        p, c = self.node.params, self.node.config
        self.adapter = DeadlineAdapter(c.samples, c.iterations, SOLVE_BUDGET * c.control_dt, p["min_samples"])
        if self.t_iter_full is not None:
            self.adapter.start_at(self.t_iter_full)

    def _instance(self, k: int):
        """The MPPI of ``k`` active samples (the node's own at the full K), built on first use. It flies the
        node's cost-to-go provider (:meth:`_share_cost_to_go`): its own, built with it, is never used."""
        node = self.node
        if k == node.config.samples:
            return node.mppi
        inst = self.instances.get(k)
        if inst is None:
            from dataclasses import replace  # noqa: PLC0415

            from ..core.mppi import MPPI  # noqa: PLC0415

            v = node.params
            inst = MPPI(replace(node.config, samples=k), node.cost, node.mppi.path, v["airspeed"], v["look_ahead"],
                        device=node.device, seed=v["seed"] + k, backend=node.mppi.backend, cost_to_go_mode="lockstep")
            self._share_cost_to_go(inst)
            self.instances[k] = inst
        return inst

    def _share_cost_to_go(self, inst) -> None:
        """One cost-to-go provider per controller: every size flies the full-size instance's, so one grid
        serves them all, computed in its worker process (never in the solve thread) and reported on
        /diagnostics. Called again before every solve: a provider that the full-size instance replaced
        (new cost settings) is followed before the reduced sizes are dropped."""
        full = self.node.mppi
        if inst is not full and full is not None and inst.cost_to_go is not full.cost_to_go:
            inst.cost_to_go = full.cost_to_go

    @staticmethod
    def _carry_over(m, seq, steps: int) -> None:
        """Start ``m`` from the warm start ``seq`` of ``steps`` control steps (else it cold-starts: bounded
        warm-up)."""
        m.set_sequence(seq)
        m.steps = max(1, steps)

    # -- solving ---------------------------------------------------------------
    def due(self, ns: int) -> bool:
        """Realtime: is the pose ``ns`` on a control tick? Ticks lie on a grid of ``control_dt``
        (from the first solve), and a pose within a quarter period before a tick takes it: the
        stamps of a real vehicle jitter, and a pose period equal to control_dt must not halve the rate."""
        if self.node._last_solve_ns is None or self._next_tick_ns is None:
            return True
        return ns >= self._next_tick_ns - self.node._ctrl_ns // 4

    def _ticked(self, ns: int) -> None:
        ctrl = self.node._ctrl_ns
        nxt = self._next_tick_ns
        self._next_tick_ns = ns + ctrl if nxt is None else max(nxt + ctrl, ns + ctrl - ctrl // 4)

    def submit(self, ns: int, state, target, wind, keep_rollouts: bool, loiter: bool = False):
        """Hand a due solve to the worker (realtime); the answer is :data:`PENDING`. ``loiter``: a
        solve on the loiter circle after the mission (answered through the node's mission end)."""
        held = self.node._accel  # the command in effect until this solve's answer arrives
        tag = ("loiter", ns, keep_rollouts, float(state[2])) if loiter else ("solve", ns, keep_rollouts)
        self._submit(lambda: self._job(ns, state, target, wind, keep_rollouts, held), tag)
        return PENDING

    def compensation(self) -> float:
        """[s] how far ahead of its pose the next solve starts: the median latency of the recent
        solved commands (0 when off, or before a few solves have been measured), at most
        ``max_command_age``."""
        return median_latency(self.solve_latency, self.node.params)

    def _predict(self, state, held: float, wind, delay: float):
        return predict_pose(state, held, wind, self.node.params["airspeed"], self.node.config.a_max, delay)

    def _align_warm_start(self, inst, ns: int) -> None:
        """The warm start was shifted by one control step after the last solve; when this pose is
        more than one control period later (poses dropped while solving), shift it by the rest so
        that its first element is this tick's."""
        prev, self._job_ns = self._job_ns, ns
        if prev is None or inst.steps == 0:
            return
        extra = ticks_after(ns, prev, self.node._ctrl_ns) - 1
        if extra <= 0:
            return
        self._carry_over(inst, shift_sequence(inst.sequence(), extra), inst.steps)
        self.ticks_skipped += extra

    def _submit(self, fn, tag) -> None:
        def job():
            with self.lock:
                return tag, fn()

        if not self.worker.submit(job):  # cannot happen: the inputs hold poses while busy
            raise RuntimeError("mppi_controller: solve submitted while the worker is busy")
        self.node.inputs.busy = True

    def _job(self, ns, state, target, wind, keep_rollouts, held=0.0):
        node = self.node
        base = node.config
        if self.reset_requested:
            self.reset_requested = False
            self._job_ns = None
            node.mppi.reset()
            for inst in self.instances.values():
                inst.reset()
        if node.mppi is not self.active and self.active is not None and self.active not in self.instances.values():
            self.active = node.mppi   # replaced (device fallback): start over at the full size
        k, iters = (base.samples, base.iterations) if self.adapter is None else self.adapter.level
        inst = self._instance(k)
        if inst.path is not node.mppi.path:  # the loiter circle, or the mission path back
            inst.set_path(node.mppi.path)
        prev = self.active or node.mppi
        if inst is not prev:
            self._carry_over(inst, prev.sequence(), prev.steps)
        self.active = inst
        want = (iters, base.warmup_iterations)
        measure = inst.steps == 0 and self.t_iter_full is None and k == base.samples
        if measure:
            want = (iters, 1)  # nothing measured yet: one iteration, timed
        elif self.t_iter_full is not None:
            # a cold start's warm-up within warmup_max_time; a re-warm in flight (rewarm_wind) within 60 % of
            # the control period, so that it keeps the deadline
            t_iter = self.t_iter_full * k / base.samples
            bound = node.params["warmup_max_time"] if inst.steps == 0 else 0.6 * base.control_dt
            want = (iters, max(1, min(base.warmup_iterations, int(bound / t_iter))))
        cfg = inst.config
        if (cfg.iterations, cfg.warmup_iterations) != want:
            from dataclasses import replace  # noqa: PLC0415

            inst.update_config(replace(cfg, iterations=want[0], warmup_iterations=want[1]))
        self._share_cost_to_go(inst)   # (after update_config, which keeps a provider of its own cost's settings)
        cold = inst.steps == 0
        self._align_warm_start(inst, ns)
        delay = 0.0 if cold else self.compensation()
        if delay > 0.0:
            state = (*self._predict(state, held, wind, delay), *state[3:])   # (the flown acceleration kept)
        self.compensated_s = delay
        node.mppi, full = inst, node.mppi
        try:
            res = node._solve(state, target, wind, keep_rollouts)
        finally:
            # the node's ``mppi`` stays the full-size instance (unless _solve replaced it after a device error)
            if node.mppi is inst and inst is not full:
                node.mppi = full
        warm = cold or getattr(inst, "warm_step", False)
        return res, k, want[1] if warm else want[0], cold, (res.solve_time_s if measure and res is not None else None)

    def _probe(self):
        """Time one iteration at the full size on a state at the path's start (then reset)."""
        from dataclasses import replace  # noqa: PLC0415

        import numpy as np  # noqa: PLC0415

        from ..core.path import TargetState  # noqa: PLC0415

        m = self.node.mppi
        wp = np.asarray(m.path.waypoints, dtype=float)
        state = np.array([wp[0, 0], wp[0, 1], math.atan2(wp[1, 1] - wp[0, 1], wp[1, 0] - wp[0, 0])])
        cfg = m.config
        m.update_config(replace(cfg, iterations=1, warmup_iterations=1))
        times = []
        try:
            for _ in range(4):  # the first pays allocations / caches; the best of the others
                m.reset()
                times.append(m.command(state, TargetState(0, 0.0)).solve_time_s)
        finally:
            m.update_config(cfg)
            m.reset()
        return min(times[1:])

    def _done(self, result) -> None:
        """On the executor thread: a job finished."""
        node = self.node
        node.inputs.busy = False
        if isinstance(result, Exception):
            node.counters.bump("solver_error", f"MPPI worker failed ({type(result).__name__}: {result}); "
                               "commanding zero", level="error")
            node.inputs.resume()
            return
        tag, value = result
        if tag[0] == "probe":
            self._probe_done(value)
        else:
            ns, keep = tag[1], tag[2]
            res, k, iters, cold, t_iter = value
            if t_iter is not None and self.t_iter_full is None:
                self._probe_done(t_iter)
            node._solve_done(ns, res, keep, loiter_yaw=tag[3] if tag[0] == "loiter" else None)
            if res is not None:
                self._observe(ns, res.solve_time_s, k, iters, cold)
        if node.context.ok():
            node.inputs.resume()

    def _probe_done(self, t_iter: float) -> None:
        node = self.node
        c = node.config
        self.t_iter_full = t_iter
        t_step = t_iter * c.iterations
        budget = SOLVE_BUDGET * c.control_dt
        if node.params["deadline_policy"] == "adapt":
            self._make_adapter()
        if t_step <= budget:
            node.get_logger().info(f"real time: one MPPI iteration takes {1e3 * t_iter:.2f} ms on {node.device} "
                                   f"({node.backend}), K={c.samples} N={c.horizon}: fits control_dt {c.control_dt} s")
            return
        fit = fitting_samples(c.samples, t_iter, budget / max(1, c.iterations))
        what = (f"samples:={fit} (about {1e3 * t_iter * fit / c.samples:.1f} ms per iteration)" if fit
                else "a shorter horizon or a longer control_dt")
        self.hold_note = (f"K={c.samples} x N={c.horizon} x {c.iterations} iteration(s) takes "
                          f"{1e3 * t_step:.1f} ms per step on {node.device} ({node.backend}), more than "
                          f"{SOLVE_BUDGET:.0%} of control_dt {c.control_dt} s: this cannot hold "
                          f"{1.0 / c.control_dt:.0f} Hz. Use {what}, or the fast preset (samples:=1024 "
                          f"horizon:=20 control_dt:=0.05 lambda:={0.2 * c.lambda_:g}), or deadline_policy:=adapt, "
                          "or a CUDA device")
        if self.adapter is not None:
            k, it = self.adapter.level
            self.hold_note += f" (adapt: starting at K={k}, {it} iteration(s))"
        node.get_logger().warning(f"real time: {self.hold_note}")

    def _observe(self, ns: int, solve_s: float, k: int, iters: int, cold: bool = False) -> None:
        node = self.node
        c = node.config
        self._ticked(ns)
        self.solve_times.add(solve_s)
        lat = node.inputs.latency.last
        if lat is not None:
            self.solve_latency.add(lat)
        if lat is not None and lat > c.control_dt:
            self.misses += 1
            self._miss_walls.append(time.monotonic())
            if self.first_miss_ns is None:
                self.first_miss_ns = node.get_clock().now().nanoseconds
            if self.last_level < 1:
                node.publish_diagnostics(None)  # say so now, not at the next period
        if self.adapter is None or cold:  # a warm-up is no measure of the steady work
            return
        full = c.samples * c.iterations
        if solve_s * full / max(1, k * iters) > c.control_dt >= solve_s:
            self.misses_avoided += 1
        self.adapter.observe(solve_s)

    # -- diagnostics -------------------------------------------------------------
    def level(self) -> tuple[int, str]:
        """Real-time level and reason: 0 ok, 1 WARN, 2 ERROR (lockstep: always 0)."""
        if not self.realtime:
            return 0, ""
        node = self.node
        c = node.config
        inputs = node.inputs
        if inputs.last_ns is not None and not inputs.complete and not inputs.odom_stale:
            age = (node.get_clock().now().nanoseconds - inputs.last_ns) / 1e9
            if node.params["max_command_age"] < age <= node.params["max_stamp_jump"]:
                return 2, (f"command answers a pose {1e3 * age:.0f} ms old (max_command_age "
                           f"{node.params['max_command_age']} s)")
        now = time.monotonic()
        recent = sum(1 for w in self._miss_walls if now - w <= max(1.0, node.params["diagnostics_period"]))
        if recent:
            return 1, f"deadline missed {recent}x in the last second (control_dt {c.control_dt} s)"
        p95 = self.solve_times.percentile(95)
        if p95 is not None and len(self.solve_times) >= 5 and p95 > c.control_dt:
            return 1, f"solve time p95 {1e3 * p95:.1f} ms exceeds control_dt {c.control_dt} s"
        return 0, ""

    def values(self) -> dict:
        node = self.node
        inputs = node.inputs
        v = {"mode": self.mode, "deadline_policy": node.params["deadline_policy"],
             "deadline_misses": self.misses, "poses_dropped": inputs.poses_dropped}
        v.update(self.solve_times.values("solve_time"))
        v.update(inputs.latency.values("latency"))
        v["latency_compensation_ms"] = 1e3 * self.compensated_s
        v["warm_start_ticks_skipped"] = self.ticks_skipped
        if inputs.last_ns is not None:
            age = max(0, node.get_clock().now().nanoseconds - inputs.last_ns) / 1e9
            if age <= node.params["max_stamp_jump"]:  # else the stamps are of another time base
                v["command_age_ms"] = 1e3 * age
        if self.first_miss_ns is not None:
            v["first_miss_at"] = f"{self.first_miss_ns / 1e9:.6f}"  # [s, node clock] (full precision)
        if self.adapter is not None:
            k, it = self.adapter.level
            v.update({"samples_active": k, "iterations_active": it, "misses_avoided": self.misses_avoided,
                      "adapt_shrinks": self.adapter.shrinks, "adapt_grows": self.adapter.grows})
        if self.t_iter_full is not None:
            v["iteration_ms_full"] = 1e3 * self.t_iter_full
        if self.hold_note:
            v["real_time_note"] = self.hold_note
        return v
