"""Real-time fleet batches on arrival (nodes/fleet_realtime.py): a pose that comes between two control periods is
solved at once, not at a timer's phase; poses that come while the worker solves are solved in the batch right after;
no pose is solved twice; while inactive the inputs are taken and dropped and no batch starts; ``MPPI_FLEET_BATCH=tick``
keeps the timer at ``control_dt``."""

from __future__ import annotations

import sys
import threading
import time

import pytest
from geometry_msgs.msg import AccelStamped, PointStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg

from ros_fixtures import RosHarness, make_odom, make_path, make_point, params

from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS
from mppi_guidance_ros.nodes.fleet_realtime import BATCH_ENV, POLL_PERIOD
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode

NAMES = ["uav1", "uav2", "uav3"]
R_LA = 5.0
S = 1_000_000_000
BASE = dict(samples=32, horizon=8, control_dt=0.01, warmup_iterations=2, device="cpu", backend="array", seed=3,
            vehicles=NAMES, mode="realtime", use_sim_time=False, on_complete="zero", use_wind_estimate=False,
            odom_timeout=60.0, latency_compensation=False, rewarm_wind=0.0, plan_margin=0.0,
            **{"cost.type": "complex", "cost.cost_to_go": 0.0})


class Rig:
    """A real-time fleet node whose batched solve takes ``solve_s`` (recorded: vehicles, stamps, wall times), the
    vehicles' publishers and the commands they get (stamp, receive time)."""

    def __init__(self, h, solve_s=0.0, **over):
        self.h = h
        self.node = h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, **over}))
        self.fleet = fleet = self.node.fleet
        if over.get("lifecycle"):
            self.node.trigger_configure()
            self.node.trigger_activate()
        self.pubs, self.cmds = {}, {n: [] for n in NAMES}
        pr = h.probe
        for i, n in enumerate(NAMES):
            self.pubs[n] = (pr.create_publisher(Odometry, f"{n}/odom", STREAM_QOS),
                            pr.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS))
            pr.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS).publish(make_path([(0.0, 10.0 * i),
                                                                                      (500.0, 10.0 * i)]))
            pr.create_subscription(AccelStamped, f"{n}/cmd/lateral_accel",
                                   lambda m, n=n: self.cmds[n].append((m.header.stamp.sec * S + m.header.stamp.nanosec,
                                                                       time.monotonic())), STREAM_QOS)
        h.spin_until(lambda: all(v.path is not None for v in fleet.vehicles)
                     and all(p.get_subscription_count() for n in NAMES for p in self.pubs[n]), what="paths, graph")
        self.batches = []   # (start, end [monotonic], [(vehicle, stamp)], thread name)
        inner = fleet._solve_groups

        def timed(items, publish=True):
            t0 = time.monotonic()
            if solve_s:
                time.sleep(solve_s)
            out = inner(items, publish)
            self.batches.append((t0, time.monotonic(), [(i, e[0]) for i, e in items],
                                 threading.current_thread().name))
            return out

        fleet._solve_groups = timed
        self.sent = {}   # (vehicle, stamp) -> monotonic publish time
        self.k = 0

    def pose(self, n, ns=None):
        """Vehicle ``n``'s odometry and target of stamp ``ns`` (now), published at once."""
        i = NAMES.index(n)
        ns = self.node.get_clock().now().nanoseconds if ns is None else ns
        x = 0.1 * self.k
        self.k += 1
        self.pubs[n][0].publish(make_odom(ns, x, 10.0 * i, 0.0))
        self.pubs[n][1].publish(make_point(ns, x + R_LA, 10.0 * i))
        self.sent[(i, ns)] = time.monotonic()
        return ns

    def fly(self, seconds, names=NAMES, period=0.01):
        """Every vehicle of ``names`` at 100 Hz, each at its own phase (a third of a period apart), the executor
        spun in between."""
        t0 = time.monotonic()
        nxt = {n: t0 + j * period / len(names) for j, n in enumerate(names)}
        while time.monotonic() - t0 < seconds:
            for n in names:
                if time.monotonic() >= nxt[n]:
                    self.pose(n)
                    nxt[n] += period
            self.h.executor.spin_once(timeout_sec=0.0005)


def test_a_pose_that_comes_between_control_periods_is_solved_at_once_not_at_the_next_tick():
    """control_dt 0.2 s: a timer would start a pose's solve up to 200 ms after it came (100 ms on average); on arrival
    the batch starts within a poll of the pose being taken and its command goes out one solve (20 ms) later."""
    with RosHarness() as h:
        r = Rig(h, solve_s=0.02, control_dt=0.2)
        assert r.fleet.rt.on_arrival and r.fleet.rt._poll.timer_period_ns == int(POLL_PERIOD * 1e9)
        waits = []
        for k, delay in enumerate((0.013, 0.071, 0.137, 0.05, 0.181)):   # at phases of our own, 0.25 s apart
            h.spin_for(delay)
            n = NAMES[k % 3]
            ns = r.pose(n)
            h.spin_until(lambda: any(c[0] == ns for c in r.cmds[n]), timeout=2.0, what="the command")
            rx = next(t for s, t in r.cmds[n] if s == ns)
            waits.append(rx - r.sent[(k % 3, ns)])
            h.spin_for(0.25 - delay)
        starts = [b[0] - r.sent[b[2][0]] for b in r.batches]
        assert len(r.batches) == 5 and all(len(b[2]) == 1 for b in r.batches)
        assert {b[3] for b in r.batches} == {"fleet_solve"}
        # publish -> batch start: transport and a poll, not up to a control period
        assert sorted(starts)[2] < 0.01 and max(starts) < 0.06, starts
        assert min(waits) >= 0.02 and sorted(waits)[2] < 0.035 and max(waits) < 0.09, waits


def test_poses_that_come_while_the_worker_solves_are_solved_right_after_and_never_twice():
    """Solves of 25 ms against poses every 10 ms: each batch starts as the one before ends (work-conserving), with
    the newest pose of every vehicle that came meanwhile; no (vehicle, stamp) is solved twice, every command answers
    the newest pose its vehicle had when the batch started, and none is older than its vehicle's previous one."""
    with RosHarness() as h:
        r = Rig(h, solve_s=0.025)
        rt = r.fleet.rt
        inner_submit, starts = rt._submit, []   # who started each batch: the end of the one before (_done), or not

        def submit(drain=True):
            started = inner_submit(drain)
            if started:
                starts.append(sys._getframe(1).f_code.co_name)
            return started

        rt._submit = submit
        r.fly(2.0)
        h.spin_for(0.1)
        b = r.batches
        assert len(b) >= 40, len(b)            # ~25-ms batches in 2 s: a timer at 10 ms would start one as often
        solved = [iv for x in b for iv in x[2]]
        assert len(solved) == len(set(solved)), "a pose solved twice"
        # the next starts at once: from the end of the one before, not from a later poll or timer ...
        assert starts[5:].count("_done") >= 0.95 * len(starts[5:]), starts
        # ... a few ms later (the executor's wake-up, the commands out; a 10-ms timer would make it 5 ms on average)
        gaps = sorted(b[k + 1][0] - b[k][1] for k in range(5, len(b) - 1))
        assert gaps[len(gaps) // 2] < 0.006 and gaps[int(0.9 * len(gaps))] < 0.012, gaps
        assert max(len(x[2]) for x in b) == 3   # every vehicle's pose came during the last solve
        for i, n in enumerate(NAMES):
            stamps = [s for s, _ in r.cmds[n]]
            assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps), n
        dropped = sum(v.inputs.poses_dropped for v in r.fleet.vehicles)
        assert dropped >= 50, dropped           # 2-3 poses a vehicle per batch: the older ones replaced
        for t0, _, items, _ in b[5:]:           # the newest pose sent a period before it started
            for i, ns in items:
                newer = [s for (j, s), t in r.sent.items() if j == i and s > ns and t < t0 - 0.012]
                assert not newer, (i, ns, newer)


def test_poses_at_their_own_phases_wait_less_than_for_a_tick(monkeypatch):
    """Three vehicles at 50 Hz a third of a period apart, control_dt 0.02 s, the plain solve (a few ms): against a
    timer at control_dt (each pose waits for the next tick: on average half a period, whatever the timer's phase)
    batches on arrival answer each pose sooner, by about half a period on average, and solve each pose once."""
    mean = {}
    for mode in ("tick", "arrival"):
        monkeypatch.setenv(BATCH_ENV, mode)
        with RosHarness() as h:
            r = Rig(h, control_dt=0.02)
            assert r.fleet.rt.on_arrival == (mode == "arrival")
            r.fly(2.0, period=0.02)
            h.spin_for(0.1)
            lat = [x for v in r.fleet.vehicles for x in list(v.inputs.latency.window)[10:]]
            assert len(lat) >= 200, len(lat)
            mean[mode] = sum(lat) / len(lat)
            solved = [iv for x in r.batches for iv in x[2]]
            assert len(solved) == len(set(solved))
    assert mean["arrival"] < mean["tick"] - 0.004, mean


def test_while_inactive_the_poll_is_off_inputs_are_dropped_and_no_batch_starts():
    with RosHarness() as h:
        r = Rig(h, lifecycle=True)
        node, fleet = r.node, r.fleet
        rt = fleet.rt
        r.fly(0.3)
        h.spin_for(0.05)
        assert r.batches and (not rt._poll.is_canceled() or rt.worker.busy)
        node.trigger_deactivate()
        n0, taken0 = len(r.batches), fleet.drain.taken
        h.spin_for(0.05)
        r.fly(0.3)
        h.spin_for(0.1)
        assert rt._poll.is_canceled()
        assert len(r.batches) == n0 and not fleet.pending     # nothing solved, nothing kept for later
        assert fleet.drain.taken - taken0 >= 0.3 / 0.01 * 3 * 2 * 0.8   # the inputs taken (and dropped)
        last = {v.index: v.inputs.last_input_ns[0] for v in fleet.vehicles}
        node.trigger_activate()
        h.spin_for(0.1)                                        # the backstop re-arms the poll
        assert not rt._poll.is_canceled() and len(r.batches) == n0
        assert {v.index: v.inputs.last_input_ns[0] for v in fleet.vehicles} == last   # nothing old handed over
        r.fly(0.2)
        h.spin_for(0.05)
        assert len(r.batches) > n0


def test_a_lost_wake_up_of_the_worker_is_recovered_by_the_backstop():
    """The worker's guard condition does not wake the executor (its trigger lost): the backstop hands the result
    back and the batches go on."""
    with RosHarness() as h:
        r = Rig(h)
        rt = r.fleet.rt
        rt.worker._gc.trigger = lambda: None
        r.fly(0.5)
        h.spin_for(0.05)
        assert len(r.batches) >= 20 and all(len(r.cmds[n]) >= 20 for n in NAMES), len(r.batches)


def test_the_tick_setting_keeps_the_timer_at_control_dt(monkeypatch):
    monkeypatch.setenv(BATCH_ENV, "tick")
    with RosHarness() as h:
        r = Rig(h, solve_s=0.002, control_dt=0.05)
        rt = r.fleet.rt
        assert not rt.on_arrival and rt._poll is None and rt._timer.timer_period_ns == 50_000_000
        r.fly(1.0)
        h.spin_for(0.1)
        starts = [b[0] for b in r.batches]
        assert 12 <= len(starts) <= 24, len(starts)   # one a tick at most
        gaps = sorted(starts[k + 1] - starts[k] for k in range(len(starts) - 1))
        assert gaps[len(gaps) // 2] == pytest.approx(0.05, abs=0.01), gaps
        timers = len(list(r.node.timers))
        r.node.set_parameters([__import__("rclpy").parameter.Parameter("control_dt", value=0.02)])
        h.spin_for(0.2)
        assert rt._timer.timer_period_ns == 20_000_000   # control_dt changed: the tick follows
        assert len(list(r.node.timers)) == timers        # the old timer destroyed, not left cancelled


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_vehicle_subscribes_to_its_odometry_only_once_its_path_has_come(mode):
    """A simulator that waits for its odometry's subscribers (``start_subscribers``) must not count the fleet's before
    the fleet can guide that vehicle: the fleet subscribes to a vehicle's odometry, target and estimate when its
    first usable path arrives (a rejected path leaves them unsubscribed)."""
    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, "mode": mode, "vehicles": NAMES[:2]}))
        pr = h.probe
        odom = {n: pr.create_publisher(Odometry, f"{n}/odom", STREAM_QOS) for n in NAMES[:2]}
        target = {n: pr.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS) for n in NAMES[:2]}
        paths = {n: pr.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS) for n in NAMES[:2]}
        v1, v2 = node.fleet.vehicles
        h.spin_until(lambda: all(p.get_subscription_count() for p in paths.values()), what="the path subscriptions")
        paths["uav2"].publish(make_path([(0.0, 0.0)]))   # one waypoint: rejected
        paths["uav1"].publish(make_path([(0.0, 0.0), (500.0, 0.0)]))
        h.spin_until(lambda: v1.path is not None and odom["uav1"].get_subscription_count() == 1
                     and target["uav1"].get_subscription_count() == 1, what="uav1's path and its input subscriptions")
        h.spin_for(0.5)
        assert v2.path is None and v2.view.counters.counts.get("path_rejected", 0) >= 1
        assert odom["uav2"].get_subscription_count() == 0 and target["uav2"].get_subscription_count() == 0
        assert v1.inputs.subscribed and not v2.inputs.subscribed
        assert "uav2: no path yet" in node.fleet.health()[1]
        paths["uav2"].publish(make_path([(0.0, 10.0), (500.0, 10.0)]))
        h.spin_until(lambda: v2.path is not None and odom["uav2"].get_subscription_count() == 1,
                     what="uav2's path and its odometry subscription")
        paths["uav2"].publish(make_path([(0.0, 20.0), (500.0, 20.0)]))   # a new path: no second subscription
        h.spin_until(lambda: v2.path is not None and float(v2.path.waypoints[0][1]) == 20.0, what="uav2's new path")
        h.spin_for(0.3)
        assert odom["uav2"].get_subscription_count() == 1


def test_a_realtime_fleet_with_the_cost_to_go_term_commands_every_vehicle_while_its_grids_are_computed():
    """Real time: each vehicle's grid comes from its own worker process; while a request is pending the batch's
    per-step rules (core/value_provider.py ProviderBatch) must take the provider as it is, and every vehicle is
    commanded, with no solver error, before and after its first grid."""
    with RosHarness() as h:
        r = Rig(h, control_dt=0.05, **{"cost.type": "robust", "cost.cost_to_go": 3.0})
        fleet = r.fleet
        r.fly(1.0, period=0.05)
        assert fleet.solver_errors == 0 and not fleet._failing and not r.node.counters.counts.get("solver_error")
        assert all(len(r.cmds[n]) >= 5 for n in NAMES), {n: len(c) for n, c in r.cmds.items()}
        provs = [fleet._steps.provider(v.index) for v in fleet.vehicles]
        h.spin_until(lambda: (r.fly(0.2, period=0.05), all(p.grid is not None for p in provs))[1], timeout=60.0,
                     what="every vehicle's first grid")
        n0 = {n: len(c) for n, c in r.cmds.items()}
        r.fly(0.5, period=0.05)
        assert fleet.solver_errors == 0 and not fleet._failing
        assert all(len(r.cmds[n]) > n0[n] for n in NAMES)
