"""Fleet mode in real time (:mod:`.fleet`; ``mode: realtime``, or ``auto`` without ``use_sim_time``).

Work-conserving batching: a batch starts as soon as a due pose is in and the worker is idle, not at a timer's phase.
While the worker idles, a steady poll of :data:`POLL_PERIOD` (1 ms) takes every vehicle's inputs that came since the
last one (:mod:`.fleet_inputs`: from the subscriptions, not executor callbacks) and, when a due pose waits, hands the
newest due pose of every vehicle to one worker thread for one batched solve; the poll is then off. When the batch is
done (:meth:`FleetRealtime._done`, executor thread, woken by the worker's guard condition) its commands go out, the
inputs that came meanwhile are taken and the next batch starts at once if a due pose waits; else the poll is on again.
A pose thus waits at most one solve (and a poll period), where a timer at ``control_dt`` made it wait up to a whole
period before its solve (the vehicles publish at phases of their own). A backstop timer of :data:`BACKSTOP_PERIOD`
(10 ms) takes the inputs while a batch runs (they stay fresh for the odometry watchdog; each vehicle's newest due pose
waits, a newer one replacing it, ``poses_dropped``), hands back a result whose guard condition did not wake the
executor, re-arms the poll, and while inactive takes the inputs and drops them.

How arrivals wake the node: the poll. rclpy gives Python no new-message callback of a subscription (rcl's is used by
its C++ events executor only, which takes no guard conditions: the worker's hand-back needs one), and a
:class:`~rclpy.waitable.Waitable` over the drained subscriptions would wake the executor once for nearly every
message, three streams a vehicle at 100 Hz. Every wake-up of rclpy's SingleThreadedExecutor rebuilds its wait set
over every entity of the node (~80 with 16 vehicles): on the 2-core CPU ~250 us a wake-up with 4 vehicles, ~500 us with
16, so the 1-kHz poll costs the executor 25 % (4 vehicles) to 55 % (16) of a core while the worker idles and no
input comes (``benchmarks/fleet_host.py --batch tick,arrival`` gives the executor's share under traffic). With
``MPPI_FLEET_INPUTS=callbacks`` the executor's callbacks fill the waiting poses and the poll submits them the same way.

Each pose is solved at most once: a due pose waits in the fleet's ``pending`` as its vehicle's newest, a batch takes
every waiting pose out, and a vehicle's inputs take no pose older than or equal to one already taken
(``GuidanceInputs.last_ns``). A vehicle is due ``control_dt`` after its last solved pose (less a quarter period;
between, its held command goes out at once, ``FleetControl.on_inputs``). Batches fall on no fixed grid, but the warm
start and the latency compensation never depended on one: each vehicle's warm start is shifted by the control ticks
between the stamps of its last solved pose and this one (``ticks_after``, less the one the solve itself moves on), and
its solve starts from its pose predicted forward by the median latency of its recent commands (pose stamp to publish,
``latency_compensation``), which batching on arrival only makes shorter.

``control_dt`` changed at run time takes effect at the next pose (the due rule, the warm-start shift and the deadline
read it at each use); the poll's and the backstop's periods do not depend on it (the inputs' queue depth,
:meth:`.InputDrain.depth_for`, stays the one of the start's ``control_dt``). While the node is not active
(``lifecycle``) the poll is off, the backstop takes the inputs and drops them, as gated callbacks do, and no batch
starts; a batch running at deactivation still hands back its result (its publishers are gated), and none follows.

Statistics keep their meaning with a batch for a tick: ``tick_times`` are the worker's batched solves, ``ticks`` the
batches (more of them than control periods where the vehicles' phases differ: each holds the vehicles whose poses came
during the last one), a deadline miss is a batch with a command out later than ``control_dt`` after its pose
(``late_commands`` counts those commands); diagnostics: the batch's solve time and where a batch's time goes
(``tick_<part>_time_<q>_ms`` for the parts of :data:`SPLIT`), deadline misses, per-vehicle latency; WARN / ERROR as
the single controller (docs/NODES.md, "Real time").

``MPPI_FLEET_BATCH=tick`` in the environment restores a steady timer at ``control_dt`` that takes the inputs and starts
a batch at each tick if the worker is idle (a comparison: ``benchmarks/fleet_host.py --batch tick,arrival``).
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque

from rclpy.clock import Clock, ClockType

from .diagnostics import DIAG_ERROR, DIAG_OK, DIAG_WARN
from .latency import median_latency, predict_pose, ticks_after
from .solve_worker import SWITCH_INTERVAL, SolveWorker
from .stats import RollingStats

BATCH_ENV = "MPPI_FLEET_BATCH"   # "tick": a steady timer at control_dt submits instead of the arrivals
SPLIT = ("wait", "prepare", "steps", "device", "finish", "publish")   # a batch's parts (FleetRealtime.split)
POLL_PERIOD = 0.001              # [s, steady] the poll that takes the inputs and starts a batch, while the worker idles
BACKSTOP_PERIOD = 0.01           # [s, steady] the timer that drops the inputs while inactive and re-arms the poll


def batch_on_arrival() -> bool:
    """Whether batches start on arrival (the environment does not ask for the tick timer)."""
    return os.environ.get(BATCH_ENV, "").strip().lower() != "tick"


class FleetRealtime:
    """The real-time side of a :class:`~mppi_guidance_ros.nodes.fleet.FleetControl`: the poll and its backstop (or
    the tick timer), the worker, the warm-start alignment and latency compensation of each vehicle, and the
    real-time statistics."""

    def __init__(self, fleet):
        self.fleet = fleet
        self.node = node = fleet.node
        for v in fleet.vehicles:
            v.inputs.realtime = True
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        self.worker = SolveWorker(node, self._done, name="fleet_solve")
        self.tick_times = RollingStats(200)   # [s] the worker's batched solves
        # [s] where a batch's time goes (SPLIT): the oldest pose's wait from its stamp to the batch's start (node
        # clock), the warm starts and pose predictions, the solver's steps before its launch, the device (copies,
        # launches and the wait for them; on the CPU the solve), the steps after, the publishing of the commands
        self.split = {k: RollingStats(200) for k in SPLIT}
        self.misses = 0                       # batches with a command published later than control_dt after its pose
        self.late_commands = 0                # those commands
        self.first_miss_ns = None
        self.first_batch_ns = None            # [ns, node clock] the first batch's commands went out
        self.misses_settled = 0               # misses more than a second after it (the start-up's compile, grids)
        self._miss_walls = deque(maxlen=256)
        self._late_walls = deque(maxlen=4096)   # (steady time, vehicle index) of each late command
        self.ticks_skipped = 0
        self.last_level = 0                   # the real-time level last published (a rise goes out at once)
        self.on_arrival = batch_on_arrival()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # (in every lifecycle state: while inactive the timer only takes the inputs and drops them, as gated
        # callbacks do; nodes/fleet_inputs.py)
        self._period = BACKSTOP_PERIOD if self.on_arrival else node.config.control_dt
        self._timer = node.create_timer(self._period, self._on_timer, clock=self._steady, always=True)
        self._poll = (node.create_timer(POLL_PERIOD, self._on_poll, clock=self._steady, always=True)
                      if self.on_arrival else None)

    def _on_timer(self) -> None:
        """Steady timer, executor thread (module docstring). On arrival, the poll's backstop: the inputs taken and
        dropped while inactive (the poll off), taken while a batch runs (the poll off), a result whose guard
        condition did not wake the executor handed back, the poll re-armed while the worker idles. ``tick``: every
        control period the inputs, and a batch if the worker is idle."""
        fleet, node = self.fleet, self.node
        if fleet.drain is not None:
            fleet.drain.drain_events()   # paths and guidance/complete (lifecycle-gated as executor callbacks)
        if not self.on_arrival and abs(node.config.control_dt - self._period) > 1e-12:   # control_dt changed
            node.destroy_timer(self._timer)   # (rclpy destroys it once this callback has returned)
            self._period = node.config.control_dt
            self._timer = node.create_timer(self._period, self._on_timer, clock=self._steady, always=True)
        if not node.active:   # lifecycle: nothing runs (the inputs that came are dropped)
            if self._poll is not None:
                self._poll.cancel()
            if fleet.drain is not None:
                fleet.drain.drain()
            return
        self.worker.poll()    # (its _done starts the next batch on arrival)
        if self.on_arrival:
            if not self.worker.busy:
                if self._poll.is_canceled():
                    self._poll.reset()
            elif fleet.drain is not None:
                fleet.drain.drain()   # a long batch: the inputs stay fresh, the newest due pose of each waits
            return
        if fleet.drain is not None:
            fleet.drain.drain()
        if fleet.pending and not self.worker.busy:
            self._submit(drain=False)

    def _on_poll(self) -> None:
        """Steady poll, executor thread, while the worker idles: the inputs that came, and a batch if a due pose
        waits; off while a batch runs (its :meth:`_done` starts the next or re-arms the poll) and while inactive."""
        if not self.node.active:
            self._poll.cancel()   # (the backstop drops the inputs)
            return
        self.worker.poll()
        if self.worker.busy or self._submit():
            self._poll.cancel()

    def _submit(self, drain: bool = True) -> bool:
        """Executor thread, the worker idle: the inputs that came (``drain``), then every waiting due pose to the
        worker in one batch; whether a batch started."""
        fleet = self.fleet
        if drain and fleet.drain is not None:
            fleet.drain.drain()
        if not fleet.pending or self.worker.busy:
            return False
        items = fleet.take_pending()
        held = {i: fleet.vehicles[i].accel for i, _ in items}
        return self.worker.submit(lambda: self._job(items, held))

    def _job(self, items, held):
        """Worker thread: warm starts aligned, poses predicted by each vehicle's latency, one batched solve."""
        fleet, node = self.fleet, self.node
        with node._solver_lock:
            t0 = time.perf_counter()
            if items:
                self.split["wait"].add((node.get_clock().now().nanoseconds - min(e[0] for _, e in items)) / 1e9)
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
            self.split["prepare"].add(time.perf_counter() - t0)
            out = fleet.solve(ready, publish=False) if ready else []
            if ready and fleet.last_split is not None:
                for k, x in zip(SPLIT[2:5], fleet.last_split):
                    self.split[k].add(x)
            return ready, out, time.perf_counter() - t0

    def _done(self, result) -> None:
        """Executor thread: publish the batch's commands; on arrival, then the inputs that came meanwhile and the
        next batch (or the poll on again)."""
        fleet, node = self.fleet, self.node
        if isinstance(result, Exception):
            fleet.worker_failed(result)
            return
        items, out, took = result
        t0 = time.perf_counter()
        self.tick_times.add(took)
        fleet.count_tick(len(items), took)
        now = node.get_clock().now().nanoseconds
        if self.first_batch_ns is None and items:
            self.first_batch_ns = now
        dt = node.config.control_dt
        late = 0
        for (i, e), accel in zip(items, out):
            v = fleet.vehicles[i]
            v.setpoints.publish(e[0], accel, e[1][2])
            v.inputs.publish_command(e[0], accel)
            lat = (now - e[0]) / 1e9
            if 0 <= lat <= node.params["max_stamp_jump"]:
                v.solve_latency.add(lat)
                if lat > dt:
                    late += 1
                    self._late_walls.append((time.monotonic(), i))
        if late:
            self.misses += 1
            self.late_commands += late
            if now - self.first_batch_ns > 1_000_000_000:
                self.misses_settled += 1
            self._miss_walls.append(time.monotonic())
            if self.first_miss_ns is None:
                self.first_miss_ns = now
            if self.last_level < 1:
                node.publish_diagnostics(None)  # say so now, not at the next period
        fleet.publish_optimal_later()
        if items:
            self.split["publish"].add(time.perf_counter() - t0)
        if self.on_arrival and node.active and not self._submit():   # the poses that came meanwhile: the next
            self._poll.reset()                                           # batch at once (work-conserving), or poll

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
        window = max(1.0, node.params["diagnostics_period"])
        recent = sum(1 for w in self._miss_walls if t - w <= window)
        if recent:
            late = set()
            for w, i in reversed(self._late_walls):   # (newest first: stop at the window's start)
                if t - w > window:
                    break
                late.add(i)
            names = [self.fleet.vehicles[i].name for i in sorted(late)]
            shown = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
            return DIAG_WARN, (f"deadline missed {recent}x in the last second (control_dt {node.config.control_dt} s)"
                               + (f"; late commands to {shown}" if names else ""))
        p95 = self.tick_times.percentile(95)
        if p95 is not None and len(self.tick_times) >= 5 and p95 > node.config.control_dt:
            return DIAG_WARN, f"batched solve p95 {1e3 * p95:.1f} ms exceeds control_dt {node.config.control_dt} s"
        return DIAG_OK, ""

    def health(self) -> tuple[int, str, dict]:
        """The real-time level, its reason and the values of /diagnostics; the level is remembered as the one
        last published."""
        values = self.tick_times.values("tick_solve_time")
        for k, st in self.split.items():
            values.update(st.values(f"tick_{k}_time"))
        values.update({"deadline_misses": self.misses, "deadline_misses_after_1s": self.misses_settled,
                       "late_commands": self.late_commands,
                       "warm_start_ticks_skipped": self.ticks_skipped})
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
