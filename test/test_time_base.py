"""Time bases (docs/NODES.md, "Stamps and time bases"): one bad stamp never locks a node out.

* a lone outlier in a running stream is rejected and forgotten (no reset);
* real time: one odometry message stamped t = 1 s, then 50 Hz odometry stamped with the wall
  clock: every node follows the wall-clock stream at once (the outlier was far from the node
  clock), WARNs through ``time_base_reset``, and answers;
* sim time: a pose stamped 1000 s before ``/clock``, then poses on ``/clock``: followed at once;
* a restarted simulator (``/clock`` and the stamps start again from 0): the node clock's
  backward jump resets every node (WARN), which then answers the new stamps;
* a source whose stamps start again on another base, without any clock telling: adopted after
  ``TIME_BASE_ADOPT_COUNT`` consistent stamps in a row, once the old stream has been quiet for
  ``LIVE_TIME``; random stamps are not.
"""

from __future__ import annotations

import random
import time

import pytest

from ros_fixtures import (PAPER_MPPI, RosHarness, diag_level, diag_status, make_odom, make_path, make_point,  # noqa: I001
                          params)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from mppi_guidance_ros.nodes.conventions import CLOCK_QOS, LATCHED_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp, stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.input_checks import (LIVE_TIME, TIME_BASE_ADOPT_COUNT, StampRun,  # noqa: E402
                                                  stamp_verdict, time_base_change)
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: E402

MS = 1_000_000
S = 1_000_000_000
JUMP = 10 * S
FAST_MPPI = dict(**PAPER_MPPI, samples=32, horizon=5, control_dt=0.05, warmup_iterations=1, device="cpu")


# --------------------------------------------------------------------------- the rule itself
def test_a_lone_outlier_starts_a_run_that_the_next_good_stamp_forgets():
    run, why = time_base_change(5000 * S, 10 * S, JUMP, 0, None)
    assert why is None and run.count == 1
    assert stamp_verdict(10 * S + 20 * MS, 10 * S, JUMP) == "new"  # the base is alive


def test_consistent_rejected_stamps_are_adopted_after_the_count_and_random_ones_never():
    run = None
    for k in range(TIME_BASE_ADOPT_COUNT):
        run, why = time_base_change(k * 20 * MS, 100 * S, JUMP, 0, run)
        assert (why == "sustained") == (k == TIME_BASE_ADOPT_COUNT - 1)
    rng = random.Random(1)
    run, adopted = None, 0
    for _ in range(2000):  # random stamps, all older than the base: they almost never agree
        run, why = time_base_change(rng.randrange(0, 100 * S), 100 * S, JUMP // 1000, 0, run)
        adopted += why is not None
    assert adopted == 0


def test_a_stamp_near_the_clock_replaces_a_base_far_from_it_but_never_one_ahead_of_the_clock():
    now = 1_800_000_000 * S
    assert time_base_change(now - 5 * MS, 1 * S, JUMP, now, None)[1] == "clock"
    assert time_base_change(now + 2 * JUMP, 1 * S, JUMP, now, None)[1] is None
    run = None
    for k in range(3 * TIME_BASE_ADOPT_COUNT):  # consistent, but ahead of the clock
        run, why = time_base_change(now + 2 * JUMP + k * MS, 1 * S, JUMP, now, run)
        assert why is None
    run = StampRun(5)
    assert not run.extend(5, JUMP) and run.extend(6, JUMP) and run.count == 2


# --------------------------------------------------------------------------- through the nodes
@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


class Rig:
    """The NDO, the target manager and a controller (pursuit or MPPI) on one namespace, fed
    odometry (and, for the controller, targets) by the probe; their answers recorded."""

    def __init__(self, h, controller=PursuitGuidanceNode, extra=()):
        self.h = h
        self.ndo = h.add(NdoEstimatorNode)
        self.target = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=[0.0, 0.0, 500.0, 0.0]))
        self.ctrl = h.add(controller, parameter_overrides=list(extra))
        self.nodes = (self.ndo, self.target, self.ctrl)
        self.est = h.listen(Vector3Stamped, "wind/estimate", STREAM_QOS)
        self.tgt = h.listen(PointStamped, "virtual_target", STREAM_QOS)
        self.cmd = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        self.diags = h.listen(DiagnosticArray, "/diagnostics")
        self.po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        self.clock = h.probe.create_publisher(Clock, "/clock", CLOCK_QOS)
        if hasattr(self.ctrl, "mppi"):
            pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
            h.spin_until(lambda: pp.get_subscription_count(), what="path subscription")
            pp.publish(make_path([(0.0, 0.0), (500.0, 0.0)]))
            h.spin_until(lambda: self.ctrl.mppi is not None, what="path")
        h.spin_until(lambda: self.po.get_subscription_count() >= 3, what="graph")

    def sim_time(self):
        for n in self.nodes:
            n.set_parameters([Parameter("use_sim_time", value=True)])

    def tick(self, ns):
        c = Clock()
        set_stamp(c.clock, ns)
        self.clock.publish(c)
        self.h.spin_until(lambda: all(n.get_clock().now().nanoseconds == ns for n in self.nodes), what="sim time")

    def pose(self, ns, x=0.0):
        self.po.publish(make_odom(ns, x, 0.0, 0.0))

    def answered(self, ns):
        """Every node answered the pose stamped ``ns`` (estimate, target, command)."""
        return all(any(stamp_ns(m.header.stamp) == ns for m in out) for out in (self.est, self.tgt, self.cmd))

    def wait_answered(self, ns, what):
        self.h.spin_until(lambda: self.answered(ns), timeout=10.0, what=what)

    def warned(self):
        return all(diag_level(diag_status(self.diags, n.get_name())) >= 1 for n in self.nodes)


@pytest.mark.parametrize("controller,extra", [(PursuitGuidanceNode, []),
                                              (MppiControllerNode, params(**FAST_MPPI))], ids=["pursuit", "mppi"])
def test_real_time_one_pose_stamped_t_1s_then_wall_clock_odometry_is_followed_at_once(h, controller, extra):
    rig = Rig(h, controller, extra)
    rig.pose(1 * S)  # the outlier: accepted (nothing better yet)
    h.spin_until(lambda: rig.ndo._last_ns == 1 * S and rig.target._last_ns == 1 * S, what="outlier taken")
    t0 = rig.ctrl.get_clock().now().nanoseconds
    stamps = [t0 + k * 20 * MS for k in range(10)]  # 50 Hz on the wall clock
    for k, ns in enumerate(stamps):
        rig.pose(ns, 0.2 * k)
        h.spin_for(0.02)
    for ns in stamps:
        rig.wait_answered(ns, f"answers to the wall-clock pose {ns}")
    for n in rig.nodes:
        assert n.time_base_resets == 1, n.get_name()
        assert not any(k.endswith("_stamp_ahead") for k in n.counters.counts), (n.get_name(), n.counters.counts)
    for n in rig.nodes:
        n.publish_diagnostics(None)
    h.spin_until(rig.warned, what="WARN from every node (time_base_reset)")


def test_sim_time_a_pose_1000_s_before_the_clock_does_not_stop_the_run(h):
    rig = Rig(h)
    rig.sim_time()
    T = 2000 * S
    rig.tick(T)
    rig.pose(T - 1000 * S)
    h.spin_until(lambda: rig.ndo._last_ns == T - 1000 * S, what="stray pose taken")
    for k in range(5):  # lockstep: one pose per tick, each must be answered before the next
        ns = T + k * 10 * MS
        rig.tick(ns)
        rig.pose(ns, 0.1 * k)
        rig.wait_answered(ns, f"an answer at sim time {ns}")
    assert all(n.time_base_resets == 1 for n in rig.nodes)


def test_a_restarted_simulator_resets_every_node_with_a_warning_and_is_followed(h):
    rig = Rig(h, MppiControllerNode, params(**FAST_MPPI))
    rig.sim_time()
    for k in range(1, 30):  # 0.3 s of flight
        ns = 5 * S + k * 10 * MS
        rig.tick(ns)
        rig.pose(ns, 0.1 * k)
        rig.wait_answered(ns, "the first run")
    assert all(n.time_base_resets == 0 for n in rig.nodes)
    for k in range(1, 4):  # the simulator restarts: /clock and the stamps begin again near 0
        ns = k * 10 * MS
        rig.tick(ns)
        rig.pose(ns, 0.1 * k)
        rig.wait_answered(ns, "the restarted run")
    for n in rig.nodes:
        assert n.time_base_resets == 1, n.get_name()
        assert n.counters.counts.get("time_base_reset") == 1
    assert rig.target.target.state.seg == 0 and not rig.target.complete
    for n in rig.nodes:
        n.publish_diagnostics(None)
    h.spin_until(rig.warned, what="WARN from every node")


def test_a_source_restarting_on_its_own_base_is_adopted_after_consistent_stamps(h):
    rig = Rig(h)  # wall clock; the source's stamps are not on it (a stand-in sim on its own time)
    for k in range(1, 6):
        ns = 50 * S + k * 10 * MS
        rig.pose(ns, 0.1 * k)
        rig.wait_answered(ns, "the first base")
    # the restarted source publishes on (100 Hz): adopted once the old stream has been quiet for LIVE_TIME
    t0 = time.monotonic()
    base2, k = [], 1
    while not base2 or not rig.answered(base2[-1]):
        assert time.monotonic() - t0 < LIVE_TIME + 3.0, "the new base was not adopted"
        base2.append(3 * S + k * 10 * MS)
        rig.pose(base2[-1])
        h.spin_for(0.01)
        k += 1
    adopted = time.monotonic() - t0
    assert LIVE_TIME - 0.1 < adopted < LIVE_TIME + 1.0, adopted
    assert not rig.answered(base2[0])  # the first stamps of the new base were rejected, then adopted
    assert all(n.time_base_resets == 1 for n in rig.nodes)
    # a lone outlier on the new base: rejected and forgotten
    rig.pose(900 * S)
    nxt = base2[-1] + 10 * MS
    rig.pose(nxt)
    rig.wait_answered(nxt, "the pose after a lone outlier")
    assert not rig.answered(900 * S) and all(n.time_base_resets == 1 for n in rig.nodes)
