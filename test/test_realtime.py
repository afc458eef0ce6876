"""Real time (docs/NODES.md, "Real time"): the controller answers the newest pose from one worker
thread, its own computation never makes odometry stale, overruns show on /diagnostics, the
deadline policy holds the rate, and the realtime simulator waits for its subscribers, stamps
with the node clock and refuses stale commands.

Every test runs on the wall clock with real threads; the slow solves are sleeps of a known
length around the real solver (so a loaded 2-core machine changes little), and the bounds have
wide margins: counts and deadlines, never exact rates.
"""

from __future__ import annotations

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PointStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from ros_fixtures import (PAPER_MPPI, RosHarness, diag_level, diag_status, diag_values, make_accel, make_odom, make_path,
                          make_point, params)

from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS
from mppi_guidance_ros.nodes.conversions import stamp_ns
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode
from mppi_guidance_ros.nodes.deadline import DeadlineAdapter, fitting_samples
from mppi_guidance_ros.nodes.stats import RollingStats
from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode

SMALL = dict(**PAPER_MPPI, samples=64, horizon=10, warmup_iterations=1, device="cpu", backend="array", mode="realtime",
             use_sim_time=False, diagnostics_period=0.2)


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


# --------------------------------------------------------------------------- pure parts
def test_rolling_stats_keep_the_last_n_and_give_nearest_rank_percentiles():
    st = RollingStats(100)
    for x in range(1, 1001):          # only 901..1000 stay
        st.add(x)
    s = st.summary()
    assert s["count"] == 100 and st.total == 1000
    assert (s["p50"], s["p95"], s["p99"], s["max"]) == (950, 995, 999, 1000)
    assert st.values("lat") == {"lat_p50_ms": 950e3, "lat_p95_ms": 995e3, "lat_p99_ms": 999e3, "lat_max_ms": 1000e3}
    assert RollingStats(5).summary() == {"count": 0} and RollingStats(5).values("x") == {}


def test_deadline_adapter_shrinks_iterations_first_then_samples_to_the_floor_and_grows_back():
    a = DeadlineAdapter(4096, 3, budget_s=0.01, min_samples=256, grow_after=5, grow_margin=0.7)
    assert a.levels == [(4096, 3), (4096, 2), (4096, 1), (2048, 1), (1024, 1), (512, 1), (256, 1)]
    assert a.observe(0.0104) == (4096, 2)         # an overrun: one level, iterations first
    assert a.observe(0.005) is None               # fits, but 3/2 x 5 ms > 0.7 x budget: no growth
    assert a.observe(0.080) == (4096, 1)          # one overrun (a load spike?): one level
    assert a.observe(0.080) == (256, 1)           # two in a row: the work that fits (4096 x 7/80 -> 256)
    assert a.observe(0.5) is None and a.level == (256, 1)   # never below the floor
    for _ in range(4):
        assert a.observe(0.001) is None           # slack, not yet grow_after solves in a row
    assert a.observe(0.001) == (512, 1) and a.grows == 1
    a.start_at(0.004)                             # 4 ms per iteration at K = 4096: one iteration fits 7 ms
    assert a.level == (4096, 1)
    a.start_at(0.010)
    assert a.level == (2048, 1)
    assert fitting_samples(4096, 0.060, 0.006) == 256 and fitting_samples(4096, 0.001, 0.006) == 4096
    assert fitting_samples(4096, 10.0, 0.006, floor=64) is None


# --------------------------------------------------------------------------- the controller
class Rig:
    """An MPPI controller on the wall clock with a path on the line y = x; the test feeds poses
    and targets stamped with the node clock; the solve is slowed to ``slow(K)`` seconds."""

    def __init__(self, h, slow=None, path=((0.0, 0.0), (500.0, 500.0)), **over):
        self.h = h
        self.node = h.add(MppiControllerNode, parameter_overrides=params(**dict(SMALL, **over)))
        self.cmds, self.rx = [], []
        h.probe.create_subscription(AccelStamped, "cmd/lateral_accel", self._on_cmd, STREAM_QOS)
        self.diags = h.listen(DiagnosticArray, "/diagnostics")
        self.po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        self.pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
        self.pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
        h.spin_until(lambda: self.po.get_subscription_count() and self.pt.get_subscription_count(), what="graph")
        self.pp.publish(make_path(list(path)))
        h.spin_until(lambda: self.node.mppi is not None and (self.node.rt.t_iter_full is not None
                                                            or not self.node.rt.realtime), what="path, probe")
        if slow is not None:
            orig = self.node._solve

            def slowed(state, target, wind, keep):
                t0 = time.perf_counter()
                time.sleep(slow(self.node.mppi.config.samples))
                res = orig(state, target, wind, keep)
                if res is not None:
                    res.solve_time_s = time.perf_counter() - t0
                return res

            self.node._solve = slowed
        self.k = 0
        self.sent = {}  # pose stamp -> (x, y, yaw)

    def _on_cmd(self, msg):
        self.cmds.append(msg)
        self.rx.append(self.node.get_clock().now().nanoseconds)

    def now(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def fly(self, seconds: float, period: float = 0.01, until=None) -> None:
        """Publish a pose and its target every ``period`` (wall) for ``seconds``, spinning between."""
        end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < end and not (until and until()):
            if time.monotonic() >= nxt:
                ns = self.now()
                d = 0.07 * self.k
                self.po.publish(make_odom(ns, d, d, math.pi / 4))
                self.sent[ns] = (d, d, math.pi / 4)
                self.pt.publish(make_point(ns, d + 3.5, d + 3.5))
                self.k += 1
                nxt += period
            self.h.executor.spin_once(timeout_sec=0.002)


def test_a_slow_solve_drops_poses_and_answers_the_newest_so_latency_stays_bounded(h):
    """80-ms solves against 100-Hz poses: the old queue-in-order controller's latency grew ~70 ms
    per pose; now the worker takes the newest pose each time."""
    rig = Rig(h, slow=lambda k: 0.08, control_dt=0.01)
    rig.fly(5.0, until=lambda: rig.node.solves >= 12)
    node = rig.node
    assert node.rt.mode == "realtime" and node.rt.worker is not None
    assert node.solves >= 6, node.solves
    assert node.inputs.poses_dropped >= 2 * (node.solves - 2), node.inputs.poses_dropped  # ~7 a solve
    lat = [(rx - stamp_ns(c.header.stamp)) / 1e9 for c, rx in zip(rig.cmds, rig.rx)]
    # ~0.08-0.1 s each (the queue-in-order controller: 0.08 s more every command), never a backlog
    assert sorted(lat)[len(lat) // 2] < 0.25 and lat[-1] < 0.5 and max(lat) < 1.0, lat
    stamps = [stamp_ns(c.header.stamp) for c in rig.cmds]
    assert stamps == sorted(set(stamps))                  # every command answers a newer pose
    assert node.rt.misses >= 3                            # each of them missed control_dt


def test_a_solve_longer_than_odom_timeout_does_not_make_odometry_stale_or_reset_mppi(h):
    """The cold-start loop: a 0.35-s solve with odom_timeout 0.1 s must not block the executor (the
    watchdog would call odometry stale, MPPI would be reset and the next solve would again be a cold start)."""
    rig = Rig(h, slow=lambda k: 0.35, control_dt=0.01, odom_timeout=0.1, warmup_iterations=5)
    resets = []
    orig_reset = rig.node.mppi.reset
    rig.node.mppi.reset = lambda: (resets.append(1), orig_reset())
    rig.fly(4.0, until=lambda: rig.node.solves >= 3)
    c = rig.node.counters.counts
    assert rig.node.solves >= 2
    assert "odom_stale" not in c and "odom_recovered" not in c, c
    assert not resets and rig.node.mppi.steps >= 2       # warm-started, no cold start after the first


def test_overrun_warns_within_a_second_of_the_first_miss_then_errors_when_commands_get_old(h):
    slow = {"s": 0.03}
    rig = Rig(h, slow=lambda k: slow["s"], control_dt=0.01, max_command_age=0.3, diagnostics_period=5.0)
    node = rig.node
    seen = {}

    def watch():
        st = diag_status(rig.diags, node.get_name())
        lvl = diag_level(st)
        if node.rt.first_miss_ns is not None and lvl >= 1 and "warn" not in seen:
            seen["warn"] = (rig.now() - node.rt.first_miss_ns) / 1e9
        return "warn" in seen

    rig.fly(3.0, until=watch)
    assert "warn" in seen and seen["warn"] < 1.0, seen   # diagnostics_period is 5 s: published at the miss
    vals = diag_values(diag_status(rig.diags, node.get_name()))
    assert int(vals["deadline_misses"]) >= 1 and float(vals["solve_time_p95_ms"]) > 10.0
    assert {"latency_p50_ms", "latency_p99_ms", "command_age_ms", "poses_dropped"} <= set(vals)
    slow["s"] = 0.9  # now every command answers a pose older than max_command_age
    rig.fly(4.0, until=lambda: diag_level(diag_status(rig.diags, node.get_name())) == 2)
    st = diag_status(rig.diags, node.get_name())
    assert diag_level(st) == 2 and "max_command_age" in st.message


@pytest.mark.parametrize("policy", ["adapt", "none"])
def test_adapt_shrinks_the_samples_until_the_deadline_holds(h, policy):
    """Work proportional to K (8 us per sample: 33 ms at K = 4096 against control_dt 0.02 s, poses
    at 100 Hz): adapt finds a K that fits and the commands meet control_dt; without it they cannot."""
    rig = Rig(h, slow=lambda k: 8e-6 * k, samples=4096, control_dt=0.02, deadline_policy=policy, min_samples=64)
    node = rig.node
    rig.fly(1.0)                                   # settle
    solves0, n0, t0 = node.solves, len(rig.cmds), time.monotonic()
    rig.fly(1.5)
    rate = (node.solves - solves0) / (time.monotonic() - t0)
    lat = sorted((rx - stamp_ns(c.header.stamp)) / 1e9 for c, rx in zip(rig.cmds[n0:], rig.rx[n0:]))
    median = lat[len(lat) // 2]
    if policy == "none":
        assert node.rt.adapter is None and median > 0.02 and rate < 32, (median, rate)  # >= 33 ms a solve
        return
    k_active, _ = node.rt.adapter.level
    assert k_active <= 1024, node.rt.adapter.levels  # 0.6 x 20 ms budget: at most ~1400 samples
    assert median < 0.02, lat                      # the median command meets control_dt
    assert rate >= 0.3 * 50, rate                  # 50 Hz wanted; a floor for a loaded 2-core machine (load 7 seen)
    vals = diag_values(diag_status(rig.diags, node.get_name()))
    # the last /diagnostics names a level the adapter has (the worker may have moved one level since)
    assert int(vals["samples_active"]) in {k for k, _ in node.rt.adapter.levels} and "misses_avoided" in vals


def test_lockstep_mode_solves_in_the_callback_and_reports_no_latency(h):
    rig = Rig(h, mode="lockstep", control_dt=0.05)
    rig.fly(0.3)
    node = rig.node
    assert node.rt.mode == "lockstep" and node.rt.worker is None and node.solves >= 2
    assert node.inputs.poses_dropped == 0 and not node.inputs.busy


# --------------------------------------------------------------------------- the simulator
def _rt_sim(h, **over):
    p = dict(mode="realtime", use_sim_time=False, publish_clock=False, command_timeout=1.0, duration=0.0,
             diagnostics_period=0.1)
    p.update(over)
    return h.add(UavSimulatorNode, parameter_overrides=params(**p))


def test_realtime_simulator_waits_for_its_subscribers_then_starts_after_start_timeout(h, capfd):
    sim = _rt_sim(h, start_subscribers=2, start_timeout=0.6)
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    t0 = time.monotonic()
    h.spin_until(lambda: sim.odom_pub.get_subscription_count() >= 1, what="one subscriber")
    h.spin_for(0.2)
    assert not odoms and not sim.started              # one of two: waits
    h.spin_until(lambda: odoms, timeout=5.0, what="start after start_timeout")
    assert time.monotonic() - t0 >= 0.55 and sim.counters.counts["start_timeout"] == 1
    assert "starting anyway" in capfd.readouterr().err
    # stamped with the node clock (no /clock of its own), increasing
    h.spin_until(lambda: len(odoms) >= 5, what="states")
    stamps = [stamp_ns(o.header.stamp) for o in odoms]
    assert stamps == sorted(set(stamps)) and abs(stamps[-1] - sim.get_clock().now().nanoseconds) < 0.5e9


def test_realtime_simulator_starts_at_once_with_enough_subscribers_and_says_so(h, capfd):
    sim = _rt_sim(h, start_subscribers=1, start_timeout=60.0)
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    h.spin_until(lambda: odoms, timeout=5.0, what="start")
    assert sim.started and "start_timeout" not in sim.counters.counts
    assert "odom has 1 subscriber(s) (start_subscribers 1): starting" in capfd.readouterr().err


def test_realtime_simulator_treats_a_command_answering_an_old_pose_as_stale(h, capfd):
    sim = _rt_sim(h, command_max_age=0.1, command_hold_time=0.0)
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: len(odoms) >= 30 and pub.get_subscription_count(), what="states")
    old = stamp_ns(odoms[0].header.stamp)              # >= 0.29 s before the newest state
    pub.publish(make_accel(old, 5.0))
    h.spin_until(lambda: sim.counters.counts.get("cmd_stale", 0) >= 3, what="stale command")
    assert sim._accel == 0.0                            # command_hold_time 0: zero, never the stale 5.0
    assert "command_max_age 0.1 s): stale" in capfd.readouterr().err
    n = len(odoms)
    pub.publish(make_accel(stamp_ns(odoms[-1].header.stamp), 2.0))   # answers the newest pose: applied
    h.spin_until(lambda: any(abs(o.twist.twist.angular.z * 10.0 - 2.0) < 1e-9 for o in odoms[n:]),
                 what="fresh command applied")
    lat = sim.latency_stats()
    assert lat["count"] >= 1 and {"p50", "p95", "p99", "max", "median"} <= set(lat)


# --------------------------------------------------------------------------- latency: compensation, warm start
@pytest.mark.parametrize("compensate", [True, False])
def test_latency_compensation_solves_from_the_pose_predicted_by_the_median_latency(h, compensate):
    """30-ms solves: each command goes out ~30 ms after its pose. With compensation the solve starts
    from the pose advanced by the recent median latency under the command in effect (an arc of
    V x delay); without, from the pose itself."""
    rig = Rig(h, slow=lambda k: 0.03, control_dt=0.01, latency_compensation=compensate)
    node = rig.node
    seen = []
    node.result_hook = lambda ns, res: seen.append((ns, res.optimal_trajectory[0].copy(), node.rt.compensated_s))
    rig.fly(4.0, until=lambda: len(seen) >= 12)
    assert len(seen) >= 8, len(seen)
    v = node.params["airspeed"]
    for ns, start, delay in seen[6:]:
        x, y, yaw = rig.sent[ns]
        moved = math.hypot(start[0] - x, start[1] - y)
        if not compensate:
            assert delay == 0.0 and moved < 1e-12, (delay, moved)
            continue
        assert 0.02 < delay < 0.5, delay                    # the ~30-ms solve, and the transport
        # an arc of length V * delay at a turn rate of at most a_max / V: its chord is within 1 %
        assert abs(moved - v * delay) <= 0.01 * v * delay, (moved, v * delay)
    vals = diag_values(diag_status(rig.diags, node.get_name())) if diag_status(rig.diags, node.get_name()) else {}
    if vals:
        assert "latency_compensation_ms" in vals and "warm_start_ticks_skipped" in vals


def test_a_solve_after_dropped_poses_starts_from_the_warm_start_shifted_by_the_elapsed_ticks(h):
    """MPPI shifts its sequence by one control step after each solve; a solve of a pose n control
    periods later must start from the last solution shifted by n, not by one."""
    rig = Rig(h, slow=lambda k: 0.035, control_dt=0.01, latency_compensation=False)
    node = rig.node
    results, starts = [], []
    node.result_hook = lambda ns, res: results.append((ns, res.control_sequence.copy()))
    inner = node._solve

    def capture(state, target, wind, keep):
        starts.append((node.rt._job_ns, node.mppi.sequence()))
        return inner(state, target, wind, keep)

    node._solve = capture
    rig.fly(4.0, until=lambda: len(results) >= 10)
    assert node.rt.ticks_skipped >= 5, node.rt.ticks_skipped
    by_ns = dict(results)
    checked = 0
    for (ns_prev, seq_prev), (ns, start) in zip(results, starts[1:]):
        n = int(round((ns - ns_prev) / node._ctrl_ns))
        if ns_prev not in by_ns or n < 2:
            continue
        want = list(seq_prev[n:]) + [seq_prev[-1]] * min(n, len(seq_prev))
        assert start.tolist() == pytest.approx(want[:len(seq_prev)], abs=1e-12), n
        checked += 1
    assert checked >= 3, checked


def test_loiter_in_real_time_solves_on_the_worker_and_keeps_answering(h):
    """After guidance/complete (on_complete loiter) the solves run on the worker thread as on the
    path: the executor keeps taking poses while a 40-ms solve runs, and the commands keep coming."""
    from std_msgs.msg import Bool  # noqa: PLC0415

    import threading  # noqa: PLC0415

    threads = set()
    rig = Rig(h, slow=lambda k: (threads.add(threading.current_thread().name), 0.04)[1], control_dt=0.01,
              on_complete="loiter")
    node = rig.node
    done = h.probe.create_publisher(Bool, "guidance/complete", LATCHED_QOS)
    h.spin_until(lambda: done.get_subscription_count(), what="complete subscription")
    rig.fly(0.5)
    done.publish(Bool(data=True))
    rig.fly(3.0, until=lambda: node.mission_end.active)
    assert node.mission_end.active
    threads.clear()
    solves0, n0 = node.solves, len(rig.cmds)
    t0 = time.monotonic()
    rig.fly(1.5)
    assert node.solves - solves0 >= 5, node.solves - solves0      # 40-ms solves: ~25 in 1.5 s
    assert threads == {"mppi_solve"}, threads                     # never on the executor thread
    lat = [(rx - stamp_ns(c.header.stamp)) / 1e9 for c, rx in zip(rig.cmds[n0:], rig.rx[n0:])]
    assert len(lat) >= 5 and max(lat) < 0.5, lat
    assert time.monotonic() - t0 < 3.0


# --------------------------------------------------------------------------- command timing in the simulator
def test_simulator_step_with_a_command_arriving_within_it_is_two_exact_arcs():
    from mppi_guidance_ros.core.dynamics import step  # noqa: PLC0415
    from mppi_guidance_ros.core.simulator import Simulator  # noqa: PLC0415
    from mppi_guidance_ros.core.wind import ConstantWind  # noqa: PLC0415

    sim = Simulator(10.0, 0.01, (1.0, 2.0, 0.3), wind=ConstantWind(3.0, -1.0))
    sim.step(4.0, before=-6.0, split=0.25)
    x, y, psi = step(1.0, 2.0, 0.3, -6.0, 3.0, -1.0, 10.0, 0.0025)
    x, y, psi = step(x, y, psi, 4.0, 3.0, -1.0, 10.0, 0.0075)
    assert sim.state.tolist() == pytest.approx([x, y, psi], abs=1e-15)
    assert sim.state[2] == pytest.approx(0.3 + (-6.0 * 0.0025 + 4.0 * 0.0075) / 10.0, abs=1e-15)
    for split in (0.0, 1.0):  # no part before / after: the whole step under the new command
        a, b = Simulator(10.0, 0.01, (1.0, 2.0, 0.3)), Simulator(10.0, 0.01, (1.0, 2.0, 0.3))
        a.step(4.0, before=-6.0, split=split)
        b.step(4.0)
        assert a.state.tolist() == b.state.tolist()


@pytest.mark.parametrize("timing", ["arrival", "tick"])
def test_realtime_simulator_applies_a_new_command_from_its_arrival(h, timing):
    """A command of 5 m/s^2 after zero: under ``arrival`` the first step that turns turns by less
    than a whole step's 5 / V x sim_dt (the zero held until the command arrived), the next by all
    of it; under ``tick`` the first already turns by all of it."""
    sim = _rt_sim(h, command_timing=timing, command_hold_time=10.0)
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: len(odoms) >= 10 and pub.get_subscription_count(), what="states")
    n = len(odoms)
    pub.publish(make_accel(stamp_ns(odoms[-1].header.stamp), 5.0))
    h.spin_until(lambda: len(odoms) >= n + 6, what="states after the command")

    def yaw(o):
        q = o.pose.pose.orientation
        return 2.0 * math.atan2(q.z, q.w)

    turns = [yaw(b) - yaw(a) for a, b in zip(odoms[n - 1:], odoms[n:])]
    full = 5.0 / 10.0 * 0.01
    first = next(i for i, d in enumerate(turns) if abs(d) > 1e-12)
    if timing == "tick":
        assert turns[first] == pytest.approx(full, abs=1e-9), turns
    else:
        assert 0.0 < turns[first] < full - 1e-9, turns     # part of that step still flew the zero
        assert turns[first + 1] == pytest.approx(full, abs=1e-9), turns


def test_the_cost_to_go_term_is_not_suspended_at_the_start_of_a_real_time_flight(h):
    """The start-up measurement of the iteration time runs MPPI.command on a count of control steps; the
    flight then runs on the node's clock. A stall detector that read that jump as a stall would switch the
    cost-to-go term off for the first 5 s of every real-time flight (a 0.7 V crosswind then flies 6-10 m off
    where lockstep flies 2.1 m; CHANGELOG.md, 2026-12-18). Flying on along the line, the term stays on."""
    rig = Rig(h, control_dt=0.02, path=((0.0, 0.0), (30.0, 30.0)), **{"cost.type": "robust", "cost.cost_to_go": 3.0})
    node = rig.node
    assert node.rt.t_iter_full is not None and node.mppi.cost_to_go is not None   # it measured at start
    rig.fly(1.5)
    ctg = node.mppi.cost_to_go
    assert node.solves >= 20, node.solves
    assert ctg.stall.suspensions == 0 and ctg.stall.suspended_until is None and ctg.term is not None, ctg.status()


def test_a_solve_whose_wake_up_is_lost_is_handed_back_by_the_next_poll():
    """SolveWorker.poll: should the guard condition's trigger not wake the executor, the finished result
    would leave the worker busy for good (every later tick skipped); the controller's watchdog and the
    fleet's tick poll it."""
    import time as _time  # noqa: PLC0415

    from mppi_guidance_ros.nodes.solve_worker import SolveWorker  # noqa: PLC0415

    class _Silent:
        def trigger(self):
            pass  # the wake-up that never comes

    class _Node:
        def create_guard_condition(self, cb):
            return _Silent()

    got = []
    w = SolveWorker(_Node(), got.append, name="lost_wakeup")
    try:
        assert w.submit(lambda: 42)
        deadline = _time.monotonic() + 5.0
        while not w._results and _time.monotonic() < deadline:
            _time.sleep(0.01)
        assert w.busy and got == []          # done, but nobody was told
        w.poll()
        assert got == [42] and not w.busy
        assert w.submit(lambda: 43)           # the worker takes jobs again
    finally:
        w.stop()
