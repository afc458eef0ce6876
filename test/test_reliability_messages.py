"""Reliability (docs/RELIABILITY.md), bad messages and stale data, driven through the real nodes over topics.

Every bad input is rejected (or clamped) with a throttled warning naming the field and the
value, counted (``count.*`` in /diagnostics, which turns WARN), nothing is published from
it, and the node keeps its last good state (the next good input gives the answer it would
have given without the bad one).
"""

from __future__ import annotations

import math

import pytest

from ros_fixtures import (PAPER_MPPI, ControllerRig, RosHarness, diag_level, diag_message, diag_status,  # noqa: I001
                          diag_values, make_accel, make_odom, make_path, make_point, make_vector, params)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from mppi_guidance_ros.core import DisturbanceObserver, Path, PursuitGuidance, VirtualTarget  # noqa: E402
from mppi_guidance_ros.nodes.conventions import CLOCK_QOS, LATCHED_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp, stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: E402
from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: E402

MS = 1_000_000
LINE = [[0.0, 0.0], [50.0, 50.0]]
FAST_MPPI = dict(**PAPER_MPPI, samples=64, horizon=10, control_dt=0.05, warmup_iterations=1, device="cpu")
NAN, INF = float("nan"), float("inf")


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


def pose(k: int):
    """The k-th good pose: straight east along y = 0 at 10 m/s, 100 Hz."""
    return make_odom(k * 10 * MS, 0.1 * k, 0.0, 0.0)


# --------------------------------------------------------------------------- a rig per odom consumer
class Rig:
    """One node under test with its odometry publisher, the output it produces per pose and
    a reference for the output of a good pose sequence."""

    def __init__(self, h, kind: str):
        self.h, self.kind = h, kind
        self.diags = h.listen(DiagnosticArray, "/diagnostics")
        common = dict(diagnostics_period=0.01)
        self.extra = []
        if kind == "ndo":
            self.node = h.add(NdoEstimatorNode, parameter_overrides=params(stamp_period=0.01, **common))
            self.out = h.listen(Vector3Stamped, "wind/estimate", STREAM_QOS)
        elif kind == "virtual_target":
            flat = [v for p in LINE for v in p]
            self.node = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=flat, **common))
            self.out = h.listen(PointStamped, "virtual_target", STREAM_QOS)
        elif kind == "pursuit":
            self.node = h.add(PursuitGuidanceNode, parameter_overrides=params(**common))
            self.out = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        else:
            self.node = h.add(MppiControllerNode, parameter_overrides=params(**FAST_MPPI, **common))
            self.out = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        self.po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        self.pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
        self.pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
        h.spin_until(lambda: self.po.get_subscription_count() and self.node.diag_pub.get_subscription_count(),
                     what="graph")
        if kind in ("pursuit", "mppi"):
            h.spin_until(lambda: self.pt.get_subscription_count(), what="target subscription")
        if kind == "mppi":
            self.pp.publish(make_path(LINE))
            h.spin_until(lambda: self.node.mppi is not None, what="path at the controller")

    def feed(self, msg) -> None:
        """Publish an odometry message (and, for a controller, the target of the same stamp)."""
        self.po.publish(msg)
        if self.kind in ("pursuit", "mppi"):
            ns = stamp_ns(msg.header.stamp)
            self.pt.publish(make_point(ns, 5.0, 1.0))

    def feed_good(self, k: int) -> None:
        n = len(self.out)
        self.feed(pose(k))
        self.h.spin_until(lambda: len(self.out) == n + 1, what=f"{self.kind} output for pose {k}")

    def reference(self, ks):
        """The output the node must give after the good poses ``ks`` (None: not checked)."""
        poses = [(0.1 * k, 0.0, 0.0, k * 0.01) for k in ks]
        if self.kind == "ndo":
            ref = DisturbanceObserver(10.0, 20.0, 20.0)
            for x, y, psi, t in poses:
                est = ref.update(x, y, psi, t)
            return est
        if self.kind == "virtual_target":
            ref = VirtualTarget(Path(LINE), 5.0)
            for x, y, _, _ in poses:
                ref.update(x, y)
            return ref.point
        if self.kind == "pursuit":
            x, y, psi, _ = poses[-1]
            return PursuitGuidance(2.0, 10.0, 5.0, 30.0).command(x, y, psi, 5.0, 1.0)
        return None

    def value(self, msg):
        if self.kind == "ndo":
            return (msg.vector.x, msg.vector.y)
        if self.kind == "virtual_target":
            return (msg.point.x, msg.point.y)
        return msg.accel.linear.y


def _set(path: str, value):
    def mutate(m):
        obj = m
        *parents, leaf = path.split(".")
        for p in parents:
            obj = getattr(obj, p)
        setattr(obj, leaf, value)
    return mutate


def _zero_quaternion(m):
    q = m.pose.pose.orientation
    q.x = q.y = q.z = q.w = 0.0


# (case id, mutation of pose 2, counter, text the warning must contain)
ODOM_CASES = [
    ("nan_x", _set("pose.pose.position.x", NAN), "odom_rejected", "pose.pose.position.x=nan"),
    ("inf_y", _set("pose.pose.position.y", -INF), "odom_rejected", "pose.pose.position.y=-inf"),
    ("nan_heading", _set("pose.pose.orientation.z", NAN), "odom_rejected", "non-finite quaternion"),
    ("zero_quaternion", _zero_quaternion, "odom_rejected", "quaternion norm 0 is not 1"),
    ("non_unit_quaternion", _set("pose.pose.orientation.w", 2.0), "odom_rejected", "quaternion norm 2"),
    ("nan_velocity", _set("twist.twist.linear.x", NAN), "odom_rejected", "twist.twist.linear.x=nan"),
    ("inf_yaw_rate", _set("twist.twist.angular.z", INF), "odom_rejected", "twist.twist.angular.z=inf"),
    ("wrong_frame", _set("header.frame_id", "odom"), "odom_rejected", "header.frame_id 'odom' is not 'map'"),
    ("empty_frame", _set("header.frame_id", ""), "odom_rejected", "header.frame_id '' is not 'map'"),
    ("stamp_backwards", lambda m: set_stamp(m.header.stamp, 5 * MS), "odom_stamp_backwards",
     "header.stamp 5000000 ns is older than the last one 10000000 ns"),
    ("stamp_far_ahead", lambda m: set_stamp(m.header.stamp, 10 * MS + 10**15), "odom_stamp_ahead",
     "jumps more than max_stamp_jump 10.0 s ahead"),
]
KINDS = ("ndo", "virtual_target", "pursuit", "mppi")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("case,mutate,counter,text", ODOM_CASES, ids=[c[0] for c in ODOM_CASES])
def test_bad_odometry_is_rejected_counted_warned_and_the_last_good_state_kept(h, capfd, kind, case, mutate,
                                                                             counter, text):
    rig = Rig(h, kind)
    rig.feed_good(0)
    rig.feed_good(1)
    n = len(rig.out)
    bad = pose(2)
    set_stamp(bad.header.stamp, 15 * MS)  # between poses 1 and 2
    mutate(bad)
    rig.feed(bad)
    h.spin_until(lambda: rig.node.counters.counts.get(counter) == 1, what=f"{counter} counted")
    h.spin_for(0.03)
    assert len(rig.out) == n, "something was published from a bad value"
    rig.feed_good(2)  # the next good pose gets the answer it would have got without the bad one
    ref = rig.reference([0, 1, 2])
    if ref is not None:
        assert rig.value(rig.out[-1]) == ref
    assert stamp_ns(rig.out[-1].header.stamp) == 20 * MS
    h.spin_until(lambda: (st := diag_status(rig.diags, rig.node.get_name())) is not None
                 and f"count.{counter}" in diag_values(st), what="the counter in /diagnostics")
    st = diag_status(rig.diags, rig.node.get_name())
    assert diag_values(st)[f"count.{counter}"] == "1"
    assert diag_level(st) == 1 and counter in st.message  # WARN, naming what was rejected
    err = capfd.readouterr().err
    assert text in err, err[-2000:]


def test_warnings_are_throttled_per_counter_and_every_rejection_is_counted(h, capfd):
    rig = Rig(h, "ndo")
    rig.feed_good(0)
    rig.feed_good(1)
    for _ in range(20):
        m = pose(2)
        m.pose.pose.position.x = NAN
        rig.feed(m)
        rig.feed(pose(0))  # stamp going backwards
    c = rig.node.counters.counts
    h.spin_until(lambda: c.get("odom_rejected") == 20 and c.get("odom_stamp_backwards") == 20, what="40 rejections")
    err = capfd.readouterr().err
    # one warning per counter within the throttle window (2 s); one cause does not hide the other
    assert err.count("position.x=nan") == 1 and err.count("is older than the last one") == 1, err[-3000:]
    assert "(x1)" in err
    rig.node.counters.throttle_s = 0.0
    m = pose(2)
    m.pose.pose.position.x = NAN
    rig.feed(m)
    h.spin_until(lambda: c.get("odom_rejected") == 21, what="one more")
    assert "position.x=nan is not finite; ignored (x21)" in capfd.readouterr().err


# --------------------------------------------------------------------------- target, wind, command, path
@pytest.mark.parametrize("kind", ("pursuit", "mppi"))
@pytest.mark.parametrize("bad,text", [((NAN, 0.0, "map"), "point.x=nan"), ((0.0, INF, "map"), "point.y=inf"),
                                      ((5.0, 0.0, "base_link"), "header.frame_id 'base_link' is not 'map'")])
def test_bad_virtual_target_is_rejected_and_no_command_comes_from_it(h, capfd, kind, bad, text):
    rig = Rig(h, kind)
    rig.feed_good(0)
    n = len(rig.out)
    rig.po.publish(pose(1))
    rig.pt.publish(make_point(10 * MS, bad[0], bad[1], bad[2]))
    h.spin_until(lambda: rig.node.counters.counts.get("target_rejected") == 1, what="target rejected")
    h.spin_for(0.03)
    assert len(rig.out) == n
    rig.pt.publish(make_point(10 * MS, 5.0, 0.0))  # the good target of the same pose completes it
    h.spin_until(lambda: len(rig.out) == n + 1, what="command")
    assert text in capfd.readouterr().err


@pytest.mark.parametrize("wind,text", [((NAN, 0.0, "map"), "vector.x=nan"),
                                       ((0.0, -INF, "map"), "vector.y=-inf"),
                                       ((40.0, 0.0, "map"), "|vector| = 40 m/s is above 10 m/s"),
                                       ((8.0, 8.0, "map"), "|vector| = 11.3137 m/s is above 10 m/s"),
                                       ((1.0, 0.0, ""), "header.frame_id '' is not 'map'")])
def test_nan_or_absurd_wind_estimate_is_rejected_at_the_controller(h, capfd, wind, text):
    ctrl = h.add(MppiControllerNode, parameter_overrides=params(**FAST_MPPI, use_wind_estimate=True))
    cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
    pw = h.probe.create_publisher(Vector3Stamped, "wind/estimate", STREAM_QOS)
    pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
    h.spin_until(lambda: po.get_subscription_count() and pw.get_subscription_count() and pt.get_subscription_count(),
                 what="graph")
    pp.publish(make_path(LINE))
    h.spin_until(lambda: ctrl.mppi is not None, what="path")
    po.publish(pose(0))
    pt.publish(make_point(0, 5.0, 0.0))
    pw.publish(make_vector(0, wind[0], wind[1], wind[2]))
    h.spin_until(lambda: ctrl.counters.counts.get("wind_rejected") == 1, what="wind rejected")
    h.spin_for(0.03)
    assert not cmds  # waits for a good estimate of the same stamp
    pw.publish(make_vector(0, 1.0, 0.0))
    h.spin_until(lambda: cmds, what="command with the good estimate")
    assert text in capfd.readouterr().err


@pytest.mark.parametrize("cmd,counter,text", [
    (make_accel(0, NAN), "cmd_rejected", "accel.linear.y=nan is not finite"),
    (make_accel(0, INF), "cmd_rejected", "accel.linear.y=inf is not finite"),
    (make_accel(0, 1.0, "map"), "cmd_rejected", "header.frame_id 'map' is not 'base_link'"),
])
def test_simulator_refuses_a_non_finite_or_foreign_frame_command(h, capfd, cmd, counter, text):
    sim = h.add(UavSimulatorNode, parameter_overrides=params(command_timeout=30.0))
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: odoms and pub.get_subscription_count(), what="first state")
    pub.publish(cmd)
    h.spin_until(lambda: sim.counters.counts.get(counter) == 1, what="refused")
    h.spin_for(0.03)
    assert sim.sim.steps == 0 and len(odoms) == 1  # no step from it
    pub.publish(make_accel(0, 2.0))
    h.spin_until(lambda: sim.sim.steps == 1, what="a good command steps")
    assert sim._accel == 2.0
    assert text in capfd.readouterr().err


def test_simulator_saturates_a_command_far_beyond_the_limit_and_says_so(h, capfd):
    sim = h.add(UavSimulatorNode, parameter_overrides=params(command_timeout=30.0, diagnostics_period=0.01))
    diags = h.listen(DiagnosticArray, "/diagnostics")
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: odoms and pub.get_subscription_count() and sim.diag_pub.get_subscription_count(),
                 what="first state")
    pub.publish(make_accel(0, -1e12))
    h.spin_until(lambda: len(odoms) == 2, what="step")
    assert sim._accel == -30.0 and odoms[1].twist.twist.angular.z == -3.0
    assert "accel.linear.y=-1000000000000.0 m/s^2 is beyond a_max 30.0 m/s^2; saturated to -30.0" in \
        capfd.readouterr().err
    h.spin_until(lambda: (st := diag_status(diags, "uav_simulator")) is not None
                 and diag_values(st).get("count.cmd_saturated") == "1", what="diagnostics")


BAD_PATHS = [
    ("no_poses", make_path([]), "need at least 2 waypoints, got 0"),
    ("one_pose", make_path([(1.0, 2.0)]), "need at least 2 waypoints, got 1"),
    ("repeated_point", make_path([(0.0, 0.0), (10.0, 0.0), (10.0, 0.0), (10.0, 10.0)]), "zero-length segment"),
    ("nan", make_path([(0.0, 0.0), (NAN, 1.0)]), "path.poses[1].pose.position.x=nan is not finite"),
    ("other_frame", make_path([(0.0, 0.0), (10.0, 0.0)], frame="odom"), "header.frame_id 'odom' is not 'map'"),
]


def _pose_frame(msg):
    msg.poses[1].header.frame_id = "odom"
    return msg


BAD_PATHS.append(("pose_in_other_frame", _pose_frame(make_path([(0.0, 0.0), (10.0, 0.0)])),
                  "poses[1]: frame_id 'odom' is not 'map'"))


@pytest.mark.parametrize("case,msg,text", BAD_PATHS, ids=[c[0] for c in BAD_PATHS])
def test_bad_path_is_refused_by_the_controller_and_the_target_and_the_old_path_kept(h, capfd, case, msg, text):
    ctrl = h.add(MppiControllerNode, parameter_overrides=params(**FAST_MPPI))
    vt = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=[0.0, 0.0, 50.0, 50.0]))
    paths = h.listen(PathMsg, "path", LATCHED_QOS)
    h.spin_until(lambda: ctrl.path is not None and paths, what="the target's path at the controller")
    old_ctrl, old_vt = ctrl.path, vt.target.path
    pw = h.probe.create_publisher(PathMsg, "waypoints_in", LATCHED_QOS)
    pw.publish(msg)  # to the target manager
    h.spin_until(lambda: vt.counters.counts.get("path_rejected") == 1, what="refused by virtual_target")
    ctrl._on_path(msg)  # the controller's own subscription is the latched topic of the target; same handler
    assert ctrl.counters.counts.get("path_rejected") == 1
    h.spin_for(0.03)
    assert ctrl.path is old_ctrl and vt.target.path is old_vt and len(paths) == 1  # nothing republished
    assert text in capfd.readouterr().err


def test_bad_path_on_the_controllers_topic_is_refused(h):
    ctrl = h.add(MppiControllerNode, parameter_overrides=params(**FAST_MPPI))
    pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
    h.spin_until(lambda: pp.get_subscription_count(), what="subscription")
    pp.publish(make_path([(0.0, 0.0), (0.0, 0.0)]))
    h.spin_until(lambda: ctrl.counters.counts.get("path_rejected") == 1, what="refused")
    assert ctrl.path is None and ctrl.mppi is None
    pp.publish(make_path(LINE))
    h.spin_until(lambda: ctrl.mppi is not None, what="a good path")


# --------------------------------------------------------------------------- staleness
def _controller_rig(h, cls, extra):
    r = ControllerRig(h, cls, params(diagnostics_period=0.01, **extra))
    return r.node, r.cmds, r.diags, r.po, r.pt


@pytest.mark.parametrize("cls,extra", [(PursuitGuidanceNode, {}), (MppiControllerNode, FAST_MPPI)],
                         ids=["pursuit", "mppi"])
def test_stale_odometry_commands_zero_with_diagnostics_error_until_fresh_data(h, capfd, cls, extra):
    node, cmds, diags, po, pt = _controller_rig(h, cls, dict(extra, odom_timeout=0.15))
    po.publish(make_odom(0, 0.0, 0.0, 0.3))
    pt.publish(make_point(0, 4.0, 3.0))
    h.spin_until(lambda: cmds, what="first command")
    assert cmds[0].accel.linear.y != 0.0
    # no more odometry: after odom_timeout (node clock: wall here) the node commands zero
    h.spin_until(lambda: node.inputs.odom_stale and len(cmds) >= 3, timeout=3.0, what="zero commands")
    assert all(c.accel.linear.y == 0.0 for c in cmds[1:])
    assert stamp_ns(cmds[-1].header.stamp) > 10**18  # stamped with the node clock (wall time here)
    h.spin_until(lambda: diag_level(diag_status(diags, node.get_name())) == 2, timeout=3.0, what="ERROR")
    assert "odometry stale" in diag_message(diag_status(diags, node.get_name()))
    assert "no odometry for" in capfd.readouterr().err
    # fresh data: commanding resumes, diagnostics back to OK
    n = len(cmds)
    po.publish(make_odom(1000 * MS, 10.0, 0.0, 0.3))
    pt.publish(make_point(1000 * MS, 14.0, 3.0))
    h.spin_until(lambda: any(c.accel.linear.y != 0.0 for c in cmds[n:]), what="commands again")
    assert not node.inputs.odom_stale and node.counters.counts["odom_recovered"] == 1
    po.publish(make_odom(1010 * MS, 10.1, 0.0, 0.3))
    pt.publish(make_point(1010 * MS, 14.1, 3.0))
    h.spin_until(lambda: diag_status(diags, node.get_name()) is not None
                 and "odometry stale" not in diag_message(diag_status(diags, node.get_name())), what="not stale")


def test_odometry_staleness_ignores_the_nodes_own_blocking_work(h):
    """A lockstep run's clock and odometry wait for the node while it computes (a solve, a first
    compile): the executor blocked for 4x odom_timeout is not odometry age. (A sim clock that
    stands still while the node is free does go stale: test_time_configs.py.)"""
    import time  # noqa: PLC0415

    node, cmds, diags, po, pt = _controller_rig(h, PursuitGuidanceNode, dict(odom_timeout=0.1))
    node.set_parameters([Parameter("use_sim_time", value=True)])
    clock = h.probe.create_publisher(Clock, "/clock", CLOCK_QOS)
    c = Clock()
    for k in range(2):
        ns = (5000 + 10 * k) * MS
        set_stamp(c.clock, ns)
        clock.publish(c)
        h.spin_until(lambda: node.get_clock().now().nanoseconds == ns, what="sim time")
        po.publish(make_odom(ns, 0.1 * k, 0.0, 0.0))
        pt.publish(make_point(ns, 4.0, 3.0))
        h.spin_until(lambda: len(cmds) == k + 1, what="command")
        if k == 0:
            time.sleep(0.4)  # the node's executor is blocked (its own work): nothing is spun
    h.spin_for(0.05)
    assert not node.inputs.odom_stale and len(cmds) == 2 and cmds[-1].accel.linear.y != 0.0
    assert "odom_stale" not in node.counters.counts


def test_wind_estimate_that_stops_gives_last_estimate_then_no_wind_and_says_so(h, capfd):
    ctrl, cmds, diags, po, pt = _controller_rig(h, MppiControllerNode, dict(
        FAST_MPPI, use_wind_estimate=True, wind_timeout=0.05, wind_hold_time=0.1, odom_timeout=60.0,
        mode="lockstep"))  # every pose answered in stamp order (realtime drops those that queue behind a solve)
    # INFO lines are part of what is checked: another test in this process (the CLI with the ROS
    # engine) may have raised the default logger level to WARN
    from rclpy.logging import LoggingSeverity  # noqa: PLC0415

    ctrl.get_logger().set_level(LoggingSeverity.INFO)
    pw = h.probe.create_publisher(Vector3Stamped, "wind/estimate", STREAM_QOS)
    h.spin_until(lambda: pw.get_subscription_count(), what="wind subscription")
    used = {}
    inner = ctrl.inputs.on_inputs
    ctrl.inputs.on_inputs = lambda ns, p, t, w: used.__setitem__(ns // (10 * MS), w) or inner(ns, p, t, w)

    def step(k, wind=True):
        ns = k * 10 * MS
        if wind:  # the estimate first (as the NDO answers the pose before the controller gets it all)
            pw.publish(make_vector(ns, -2.0, 1.0))
            h.spin_until(lambda: ctrl.inputs.last_input_ns[2] == ns, what=f"estimate {k}")
        po.publish(make_odom(ns, 0.1 * k, 0.0, 0.0))
        pt.publish(make_point(ns, 0.1 * k + 5.0, 0.0))

    for k in range(3):
        step(k)
        h.spin_until(lambda k=k: len(cmds) == k + 1, what=f"command {k}")
    # the estimator stops: poses 3, 4 wait for it; pose 3 + 0.05 s on, the controller flies on
    for k in range(3, 9):
        step(k, wind=False)
    h.spin_until(lambda: 8 in used, what="commands without the estimate")
    assert 3 not in used and 7 not in used  # within wind_timeout the controller waits
    assert used[8] == (-2.0, 1.0)  # the last estimate (age 0.06 s < wind_hold_time)
    for k in range(9, 15):
        step(k, wind=False)
    h.spin_until(lambda: 14 in used, what="more commands")
    assert used[12] == (-2.0, 1.0) and used[13] == (0.0, 0.0) and used[14] == (0.0, 0.0)  # age > 0.1 s: no wind
    c = ctrl.counters.counts
    assert c["wind_stale_hold"] == 5 and c["wind_stale_zero"] == 2
    h.spin_until(lambda: "wind estimate stale" in diag_message(diag_status(diags, "mppi_controller")),
                 what="diagnostics WARN")
    err = capfd.readouterr().err
    assert "reusing the last estimate (-2.000, 1.000) m/s" in err and "flying with no wind" in err
    # the estimator is back: the controller waits for the estimate of each pose again
    step(15)
    h.spin_until(lambda: 15 in used, what="fresh estimate")
    assert used[15] == (-2.0, 1.0) and not ctrl.inputs.wind_stale
    step(16, wind=False)
    h.spin_for(0.05)
    assert 16 not in used
    assert "estimates arrive again" in capfd.readouterr().err and ctrl.counters.counts["wind_recovered"] == 1


def test_lockstep_simulator_without_a_command_reuses_it_then_holds_zero_and_reports_the_vehicle_unguided(h, capfd):
    sim = h.add(UavSimulatorNode, parameter_overrides=params(command_timeout=0.02, command_hold_time=0.035,
                                                             diagnostics_period=0.01))
    diags = h.listen(DiagnosticArray, "/diagnostics")
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: odoms and pub.get_subscription_count() and sim.diag_pub.get_subscription_count(),
                 what="first state")
    pub.publish(make_accel(0, 3.0))
    h.spin_until(lambda: any(stamp_ns(o.header.stamp) == 80 * MS for o in odoms), what="steps on the fallback")
    by_step = {stamp_ns(o.header.stamp) // (10 * MS): o for o in odoms}  # the first state may repeat
    applied = [by_step[k].twist.twist.angular.z * 10.0 for k in range(1, 9)]  # yaw rate x V = command
    assert applied == pytest.approx([3.0] * 4 + [0.0] * 4)  # 3 steps reused (0.035 s), then zero
    err = capfd.readouterr().err
    assert "reusing the last command 3.000 m/s^2" in err and "holding zero" in err
    h.spin_until(lambda: "holding zero" in diag_message(diag_status(diags, "uav_simulator")),
                 what="diagnostics ERROR")
    st = diag_status(diags, "uav_simulator")
    assert diag_level(st) == 2 and "flying unguided" in diag_message(st)
    assert int(diag_values(st)["count.cmd_timeout_zero"]) >= 1
    # a fresh command for the current step ends the fallback
    pub.publish(make_accel(sim.step_ns, 1.0))
    h.spin_until(lambda: sim._fallback is None, what="fresh command")
    assert math.isfinite(sim.sim.state[0])


def test_realtime_simulator_reuses_a_stale_command_then_holds_zero(h):
    sim = h.add(UavSimulatorNode, parameter_overrides=params(mode="realtime", command_timeout=0.025,
                                                             command_hold_time=0.035))
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: odoms and pub.get_subscription_count(), what="first state")
    pub.publish(make_accel(0, 3.0))  # a realtime simulator takes the latest command, whatever its stamp
    h.spin_until(lambda: sim.counters.counts.get("cmd_timeout_zero", 0) >= 3, what="fallback to zero")
    h.spin_for(0.05)
    by_step = {stamp_ns(o.header.stamp) // (10 * MS): o.twist.twist.angular.z * 10.0 for o in odoms}
    applied = [by_step[k] for k in sorted(by_step) if k > 0]
    on = [i for i, a in enumerate(applied) if a == pytest.approx(3.0)]
    # 3 steps while the command is fresh (age <= 0.025 s), 3 more reused (<= 0.035 s), then zero
    assert len(on) == 6 and on == list(range(on[0], on[0] + 6)), applied
    assert all(a == 0.0 for a in applied[on[-1] + 1:])
    c = sim.counters.counts
    assert c["cmd_timeout_reused"] == 3 and c["cmd_timeout_zero"] >= 3


@pytest.mark.parametrize("publish_clock, level", [(False, 2), (True, 0)])
def test_a_realtime_simulator_flying_without_any_command_reports_the_vehicle_unguided(h, publish_clock, level):
    """On the node clock (``realtime_start`` auto: at once) the vehicle flies from the start with zero command: past
    ``command_timeout`` with no command yet the simulator's status is ERROR (flying unguided), not OK. Owning
    ``/clock`` it holds the initial state until the first command: nothing flies, nothing to report."""
    sim = h.add(UavSimulatorNode, parameter_overrides=params(mode="realtime", command_timeout=0.05,
                                                             publish_clock=publish_clock, use_sim_time=False,
                                                             diagnostics_period=0.02))
    diags = h.listen(DiagnosticArray, "/diagnostics")
    h.spin_until(lambda: sim.started and sim.diag_pub.get_subscription_count(), what="the start")
    h.spin_for(0.3)
    h.spin_until(lambda: diag_status(diags, "uav_simulator") is not None, what="a status")
    st = diag_status(diags, "uav_simulator")
    assert diag_level(st) == level, diag_message(st)
    if level:
        assert "flying unguided" in diag_message(st) and sim.sim.t > 0.05
    else:
        assert sim.sim.t == 0.0
