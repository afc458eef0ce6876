"""The rclpy nodes one by one, in-process, over real topics and parameters."""

from __future__ import annotations

import math
import os
import random

import numpy as np
import pytest

from ros_fixtures import PAPER_MPPI, REPO, RosHarness, params  # noqa: I001  (sets the ROS environment first)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from mppi_guidance_ros.core import DisturbanceObserver, Path, PursuitGuidance, VirtualTarget  # noqa: E402
from mppi_guidance_ros.core.backend import cuda_status  # noqa: E402
from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import quaternion_to_yaw  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp, stamp_ns, yaw_to_quaternion  # noqa: E402
from mppi_guidance_ros.nodes.params import ParameterError  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: E402
from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: E402

LINE = [0.0, 0.0, 50.0, 50.0]
FAST_MPPI = params(**PAPER_MPPI, samples=64, horizon=10, control_dt=0.05, warmup_iterations=1, device="cpu")


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


def odom(ns: int, x: float, y: float, yaw: float, frame: str = "map") -> Odometry:
    m = Odometry()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = frame
    m.child_frame_id = "base_link"
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = yaw_to_quaternion(yaw)
    return m


def point(ns: int, x: float, y: float) -> PointStamped:
    m = PointStamped()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = "map"
    m.point.x, m.point.y = x, y
    return m


def vector(ns: int, x: float, y: float) -> Vector3Stamped:
    m = Vector3Stamped()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = "map"
    m.vector.x, m.vector.y = x, y
    return m


# --------------------------------------------------------------------------- conversions
def test_yaw_quaternion_round_trip_is_exact():
    rng = random.Random(0)
    for _ in range(20000):
        yaw = rng.uniform(-math.pi, math.pi)
        z, w = yaw_to_quaternion(yaw)
        assert abs(z * z + w * w - 1.0) < 1e-15
        assert quaternion_to_yaw(0.0, 0.0, z, w) == yaw
    for yaw in (0.0, math.pi, -math.pi, 1e-300):
        assert quaternion_to_yaw(0.0, 0.0, *yaw_to_quaternion(yaw)) == yaw
    # A general quaternion (roll 0.3 about x, then yaw 1.2): the yaw of its ZYX Euler angles.
    cr, sr, cy, sy = math.cos(0.15), math.sin(0.15), math.cos(0.6), math.sin(0.6)
    assert quaternion_to_yaw(sr * cy, sr * sy, cr * sy, cr * cy) == pytest.approx(1.2)


# --------------------------------------------------------------------------- simulator
def test_simulator_lockstep_publishes_clock_odom_wind_and_waits_for_the_command(h):
    sim = h.add(UavSimulatorNode, parameter_overrides=params(
        **{"wind.model": "constant", "wind.x": -2.0, "wind.y": 1.0, "initial.yaw": 0.5}))
    odoms, winds = h.listen(Odometry, "odom", STREAM_QOS), h.listen(Vector3Stamped, "wind/true", STREAM_QOS)
    clocks = h.listen(Clock, "/clock")
    h.spin_until(lambda: odoms and winds, what="first state")
    m = odoms[0]
    assert (m.header.frame_id, m.child_frame_id, stamp_ns(m.header.stamp)) == ("map", "base_link", 0)
    q = m.pose.pose.orientation
    assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == 0.5
    # twist: ground velocity (airspeed along the heading + wind) expressed in base_link
    vx, vy = 10 * math.cos(0.5) - 2.0, 10 * math.sin(0.5) + 1.0
    assert m.twist.twist.linear.x == pytest.approx(math.cos(0.5) * vx + math.sin(0.5) * vy)
    assert m.twist.twist.linear.y == pytest.approx(-math.sin(0.5) * vx + math.cos(0.5) * vy)
    assert (winds[0].vector.x, winds[0].vector.y, winds[0].header.frame_id) == (-2.0, 1.0, "map")
    h.spin_for(0.1)
    assert len(odoms) == 1  # lockstep: nothing happens without a command
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    cmd = AccelStamped()
    cmd.header.frame_id = "base_link"
    set_stamp(cmd.header.stamp, 10_000_000)  # a command for another step is ignored
    cmd.accel.linear.y = 5.0
    pub.publish(cmd)
    h.spin_for(0.1)
    assert len(odoms) == 1 and sim.counters.counts.get("cmd_other_step") == 1
    set_stamp(cmd.header.stamp, 0)
    cmd.accel.linear.y = 100.0  # beyond a_max: saturated at 30
    pub.publish(cmd)
    h.spin_until(lambda: len(odoms) == 2, what="second state")
    assert stamp_ns(odoms[1].header.stamp) == 10_000_000
    assert odoms[1].twist.twist.angular.z == pytest.approx(30.0 / 10.0)
    assert sim.counters.counts.get("cmd_saturated") == 1
    h.spin_until(lambda: any(stamp_ns(c.clock) == 10_000_000 for c in clocks), what="/clock at 0.01 s")


@pytest.mark.parametrize("start", ["auto", "at_once"])
def test_realtime_simulator_owning_the_clock_starts_with_the_first_command(h, start):
    """realtime_start auto (the simulator owns /clock): the clock stands at 0 and the initial state is republished
    until the first command, then the vehicle flies; at_once: it flies from the start without one."""
    sim = h.add(UavSimulatorNode, parameter_overrides=params(mode="realtime", realtime_start=start))
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    h.spin_for(0.4)
    if start == "at_once":
        assert sim.sim.steps > 10
        return
    assert sim.sim.steps == 0 and len(odoms) >= 3 and {stamp_ns(m.header.stamp) for m in odoms} == {0}
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    cmd = AccelStamped()
    cmd.header.frame_id = "base_link"
    set_stamp(cmd.header.stamp, 0)
    cmd.accel.linear.y = 3.0
    pub.publish(cmd)
    h.spin_until(lambda: sim.sim.steps > 5, what="the flight started by the first command")
    assert odoms[-1].pose.pose.position.x > 0.0


def test_realtime_start_on_the_first_command_needs_the_simulators_clock(h):
    with pytest.raises(Exception, match="realtime_start: first_command needs publish_clock true"):
        h.add(UavSimulatorNode, parameter_overrides=params(mode="realtime", realtime_start="first_command",
                                                             publish_clock=False, use_sim_time=False))
    sim = h.add(UavSimulatorNode, node_name="wall", parameter_overrides=params(mode="realtime", publish_clock=False,
                                                                                  use_sim_time=False))
    assert not sim.hold_start   # auto on the node clock: at once


def test_simulator_command_timeout_reuses_then_holds_zero(h):
    sim = h.add(UavSimulatorNode, parameter_overrides=params(command_timeout=0.02, command_hold_time=0.02))
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    pub = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    h.spin_until(lambda: odoms, what="first state")
    h.spin_for(0.1)
    assert sim.sim.steps == 0 and len(odoms) >= 2  # no command yet: the state is republished, no step
    cmd = AccelStamped()
    cmd.accel.linear.y = 2.0
    pub.publish(cmd)  # stamp 0
    h.spin_until(lambda: sim.sim.steps >= 6, what="steps after the timeouts")
    c = sim.counters.counts
    assert c.get("cmd_timeout_reused", 0) >= 1 and c.get("cmd_timeout_zero", 0) >= 1
    assert sim._accel == 0.0


def test_simulator_refuses_bad_parameters_at_start_and_at_run_time(h):
    with pytest.raises(Exception, match="airspeed"):
        h.add(UavSimulatorNode, node_name="bad", parameter_overrides=params(airspeed=-1.0))
    with pytest.raises(Exception, match="wind.model"):
        h.add(UavSimulatorNode, node_name="bad2", parameter_overrides=params(**{"wind.model": "hurricane"}))
    with pytest.raises(ParameterError, match="wind.mean"):
        h.add(UavSimulatorNode, node_name="bad3", parameter_overrides=params(**{"wind.mean": [1.0]}))
    sim = h.add(UavSimulatorNode)
    res = sim.set_parameters([Parameter("sim_dt", value=0.02)])[0]
    assert not res.successful and "read-only" in res.reason.lower()
    res = sim.set_parameters([Parameter("wind.f_min", value=5.0)])[0]
    assert not res.successful and "f_max" in res.reason
    assert sim.get_parameter("wind.f_min").value == 0.02
    res = sim.set_parameters([Parameter("wind.model", value="constant"), Parameter("wind.x", value=3.0)])[0]
    assert res.successful and sim.sim.wind(0.0) == (3.0, 0.0)
    d = sim.describe_parameter("airspeed")
    assert "m/s" in d.description and d.floating_point_range[0].from_value == 0.1
    assert sim.describe_parameter("mode").read_only


# --------------------------------------------------------------------------- ndo
def test_ndo_updates_on_every_odom_and_matches_the_core(h):
    h.add(NdoEstimatorNode, parameter_overrides=params(stamp_period=0.01))
    est = h.listen(Vector3Stamped, "wind/estimate", STREAM_QOS)
    pub = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    h.spin_until(lambda: pub.get_subscription_count() > 0, what="ndo subscription")
    ref = DisturbanceObserver(10.0, 20.0, 20.0)
    x, y, psi = 0.0, 0.0, 0.3
    expected = []
    for k in range(20):
        x += 0.1 * math.cos(psi) - 0.03
        y += 0.1 * math.sin(psi)
        psi += 0.01
        expected.append(ref.update(x, y, psi, k * 0.01))
        pub.publish(odom(k * 10_000_000, x, y, psi))
        h.spin_until(lambda k=k: len(est) == k + 1, what=f"estimate {k}")
    assert [stamp_ns(m.header.stamp) for m in est] == [k * 10_000_000 for k in range(20)]
    assert [(m.vector.x, m.vector.y) for m in est] == expected
    # a repeated stamp republishes without a second update; NaN and a bad quaternion are rejected
    pub.publish(odom(19 * 10_000_000, x, y, psi))
    bad = odom(20 * 10_000_000, float("nan"), y, psi)
    pub.publish(bad)
    bad = odom(20 * 10_000_000, x, y, psi)
    bad.pose.pose.orientation.w = 3.0
    pub.publish(bad)
    h.spin_until(lambda: len(est) == 21, what="republished estimate")
    h.spin_for(0.05)
    assert len(est) == 21 and (est[-1].vector.x, est[-1].vector.y) == expected[-1]


# --------------------------------------------------------------------------- virtual target
def test_virtual_target_runs_the_core_update_latches_path_and_completes(h):
    vt = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=LINE))
    targets = h.listen(PointStamped, "virtual_target", STREAM_QOS)
    paths = h.listen(PathMsg, "path", LATCHED_QOS)  # a late joiner still gets the path
    done = h.listen(Bool, "guidance/complete", LATCHED_QOS)
    h.spin_until(lambda: paths and done, what="latched path and completion flag")
    assert [(p.pose.position.x, p.pose.position.y) for p in paths[0].poses] == [(0.0, 0.0), (50.0, 50.0)]
    assert done[-1].data is False
    pub = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    h.spin_until(lambda: pub.get_subscription_count() > 0, what="subscription")
    ref = VirtualTarget(Path([[0, 0], [50, 50]]), 5.0)
    k = 0
    for k, (x, y) in enumerate(zip(np.linspace(0, 50, 30), np.linspace(1, 49, 30))):
        pub.publish(odom(k * 10_000_000, float(x), float(y), 0.78))
        ref.update(float(x), float(y))
        if ref.complete(float(x), float(y)):
            break
        h.spin_until(lambda k=k: len(targets) == k + 1, what=f"target {k}")
        assert (targets[-1].point.x, targets[-1].point.y) == ref.point
        assert stamp_ns(targets[-1].header.stamp) == k * 10_000_000
    h.spin_until(lambda: vt.complete and done[-1].data, what="completion")
    n = len(targets)
    pub.publish(odom((k + 1) * 10_000_000, 50.0, 50.0, 0.78))
    h.spin_for(0.05)
    assert len(targets) == n  # no targets after completion
    # a bad path is refused and the old one kept; a good one restarts the target
    wp = h.probe.create_publisher(PathMsg, "waypoints_in", LATCHED_QOS)
    bad = PathMsg()
    bad.header.frame_id = "map"
    bad.poses = paths[0].poses[:1]
    wp.publish(bad)
    h.spin_until(lambda: vt.counters.counts.get("path_rejected"), what="rejected path")
    good = PathMsg()
    good.header.frame_id = "map"
    good.poses = list(reversed(paths[0].poses))
    wp.publish(good)
    h.spin_until(lambda: len(paths) >= 2 and done[-1].data is False, what="new path")
    assert (paths[-1].poses[0].pose.position.x, vt.target.state.seg, vt.target.state.s) == (50.0, 0, 0.0)


# --------------------------------------------------------------------------- controllers
def test_pursuit_waits_for_pose_and_target_of_the_same_stamp(h):
    h.add(PursuitGuidanceNode)
    cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
    h.spin_until(lambda: po.get_subscription_count() and pt.get_subscription_count(), what="subscriptions")
    po.publish(odom(0, 0.0, 0.0, 0.0))
    pt.publish(point(10_000_000, 3.0, 4.0))  # another step's target
    h.spin_for(0.05)
    assert not cmds
    pt.publish(point(0, 3.0, 4.0))
    h.spin_until(lambda: cmds, what="command")
    ref = PursuitGuidance(2.0, 10.0, 5.0, 30.0).command(0.0, 0.0, 0.0, 3.0, 4.0)
    assert cmds[0].accel.linear.y == ref and stamp_ns(cmds[0].header.stamp) == 0
    assert cmds[0].header.frame_id == "base_link"
    po.publish(odom(0, 0.0, 0.0, 0.0))  # a republished state gets the same command again
    h.spin_until(lambda: len(cmds) == 2, what="repeated command")
    assert cmds[1].accel.linear.y == ref


def _path_msg(flat):
    from mppi_guidance_ros.nodes.virtual_target import path_message, waypoints_from_flat  # noqa: PLC0415

    from builtin_interfaces.msg import Time  # noqa: PLC0415

    return path_message(Path(waypoints_from_flat(flat)), "map", Time())


def diag_keys(arr) -> set:
    return {kv.key for kv in arr.status[0].values}


def test_mppi_controller_syncs_three_inputs_holds_between_ticks_and_publishes_outputs(h):
    ctrl = h.add(MppiControllerNode, parameter_overrides=FAST_MPPI + params(
        use_wind_estimate=True, publish_candidates=True, candidates_count=5, diagnostics_period=0.01,
        odom_timeout=60.0))  # one pose, then seconds of waiting: not a staleness test
    cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    opt = h.listen(PathMsg, "mppi_controller/optimal_path")
    cand = h.listen(MarkerArray, "mppi_controller/candidate_trajectories")
    diags = h.listen(DiagnosticArray, "/diagnostics")
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
    pw = h.probe.create_publisher(Vector3Stamped, "wind/estimate", STREAM_QOS)
    pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
    h.spin_until(lambda: po.get_subscription_count() and pw.get_subscription_count() and
                 ctrl.opt_pub.get_subscription_count() and ctrl.cand_pub.get_subscription_count(),
                 what="graph")
    po.publish(odom(0, 0.0, 0.0, 0.0))
    pt.publish(point(0, 3.5, 3.5))
    h.spin_for(0.05)
    assert not cmds  # no wind estimate (and no path) yet
    pw.publish(vector(0, 1.0, 0.0))
    h.spin_for(0.05)
    assert not cmds and ctrl._pending is not None  # waits for the path, keeps the inputs
    pp.publish(_path_msg(LINE))
    h.spin_until(lambda: cmds and opt and cand and diags and "ess" in diag_keys(diags[-1]), what="command and outputs")
    assert stamp_ns(cmds[0].header.stamp) == 0 and ctrl.solves == 1
    assert len(opt[0].poses) == 11 and len(cand[0].markers) == 5
    keys = diag_keys(diags[-1])  # (the solve runs in the worker: a periodic status may come first)
    assert {"backend", "solve_time_ms", "ess", "min_cost", "age.odom"} <= keys
    # 0.01 s later: between control ticks (control_dt 0.05): the held command, no new solve
    for ns in (10_000_000,):
        po.publish(odom(ns, 0.1, 0.0, 0.0))
        pt.publish(point(ns, 3.6, 3.6))
        pw.publish(vector(ns, 1.0, 0.0))
    h.spin_until(lambda: len(cmds) == 2, what="held command")
    assert cmds[1].accel.linear.y == cmds[0].accel.linear.y and ctrl.solves == 1
    # an absurd wind estimate is rejected (above the airspeed), NaN odometry too
    pw.publish(vector(50_000_000, 40.0, 0.0))
    po.publish(odom(50_000_000, float("nan"), 0.0, 0.0))
    h.spin_until(lambda: ctrl.counters.counts.get("wind_rejected") and ctrl.counters.counts.get("odom_rejected"),
                 what="rejections")
    assert len(cmds) == 2


def test_mppi_parameters_structural_read_only_tunables_validated_and_applied(h):
    ctrl = h.add(MppiControllerNode, parameter_overrides=FAST_MPPI)
    pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
    pp.publish(_path_msg(LINE))
    h.spin_until(lambda: ctrl.mppi is not None, what="path")
    res = ctrl.set_parameters([Parameter("samples", value=128)])[0]
    assert not res.successful and "read-only" in res.reason.lower()
    res = ctrl.set_parameters([Parameter("lambda", value=-1.0)])[0]
    assert not res.successful
    res = ctrl.set_parameters([Parameter("cost.type", value="fancy")])[0]
    assert not res.successful and "cost.type" in res.reason
    zero = [Parameter(n, value=0.0) for n in ("cost.path_distance", "cost.target_distance", "cost.heading_error",
                                              "cost.progress", "cost.cost_to_go")]
    res = ctrl.set_parameters_atomically(zero + [Parameter("cost.type", value="weights")])  # all weights zero
    assert not res.successful and "zero" in res.reason
    assert ctrl.get_parameter("cost.type").value == "pursuit" and ctrl.mppi.cost.pursuit_effort == 1.0
    res = ctrl.set_parameters([Parameter("lambda", value=5.0), Parameter("noise_sigma", value=3.0)])[0]
    assert res.successful and (ctrl.mppi.config.lambda_, ctrl.mppi.config.noise_sigma) == (5.0, 3.0)
    # set_parameters checks one parameter at a time; a consistent set goes in atomically
    res = ctrl.set_parameters_atomically([Parameter("cost.type", value="weights"),
                                          Parameter("cost.path_distance", value=2.0)])
    assert res.successful and ctrl.mppi.cost.path_distance == 2.0
    assert ctrl.describe_parameter("horizon").read_only and ctrl.describe_parameter("device").read_only
    # the wind terms compose from the node too (the robust preset is built from them)
    res = ctrl.set_parameters_atomically([Parameter("cost.progress", value=2.0),
                                          Parameter("cost.progress_reference", value="target"),
                                          Parameter("cost.corridor", value=20.0), Parameter("cost.corridor_width", value=0.5),
                                          Parameter("cost.heading_reference", value="course")])
    c = ctrl.mppi.cost
    assert res.successful and (c.progress, c.progress_reference, c.corridor, c.corridor_width) == (2.0, "target", 20.0, 0.5)
    assert c.heading_reference == "course"
    res = ctrl.set_parameters([Parameter("cost.progress_reference", value="sideways")])[0]
    assert not res.successful and "cost.progress_reference" in res.reason
    # the track reference and the saturated samples, at run time; a non-bool is refused by type
    res = ctrl.set_parameters_atomically([Parameter("cost.heading_reference", value="track"),
                                          Parameter("saturated_samples", value=True)])
    assert res.successful and ctrl.mppi.cost.heading_reference == "track" and ctrl.mppi.config.saturated_samples
    res = ctrl.set_parameters([Parameter("saturated_samples", value=1.0)])[0]
    assert not res.successful and "type" in res.reason.lower() and ctrl.mppi.config.n_saturated == 2
    # the saturated prefixes too; beyond the range, refused with it
    assert ctrl.set_parameters([Parameter("saturated_prefixes", value=3)])[0].successful
    assert ctrl.mppi.config.saturated_prefixes == 3 and ctrl.mppi.config.n_saturated == 8
    res = ctrl.set_parameters([Parameter("saturated_prefixes", value=40)])[0]
    assert not res.successful and ctrl.mppi.config.saturated_prefixes == 3
    # the cost-to-go's stall policy (how long the grid's policy flies from a stall); above 5 s, refused
    res = ctrl.set_parameters_atomically([Parameter("cost.cost_to_go", value=3.0),
                                          Parameter("cost.cost_to_go_stall_policy", value=1.5)])
    assert res.successful and ctrl.mppi.cost.cost_to_go_settings.stall_policy == 1.5
    res = ctrl.set_parameters([Parameter("cost.cost_to_go_stall_policy", value=9.0)])[0]
    assert not res.successful and "cost.cost_to_go_stall_policy" in res.reason
    # the peak's points per step: an integer in [1, 16]
    assert ctrl.mppi.cost.cost_to_go_settings.peak_substeps == 4
    assert ctrl.set_parameters([Parameter("cost.cost_to_go_peak_substeps", value=2)])[0].successful
    assert ctrl.mppi.cost.cost_to_go_settings.peak_substeps == 2
    for bad in (0, 17):
        res = ctrl.set_parameters([Parameter("cost.cost_to_go_peak_substeps", value=bad)])[0]
        assert not res.successful and "cost.cost_to_go_peak_substeps" in res.reason and str(bad) in res.reason
    assert ctrl.mppi.cost.cost_to_go_settings.peak_substeps == 2
    assert ctrl.set_parameters([Parameter("cost.cost_to_go", value=0.0)])[0].successful
    # re-warming on a wind-estimate jump; a negative value is refused with the parameter's name
    assert ctrl.set_parameters([Parameter("rewarm_wind", value=0.5)])[0].successful and ctrl.mppi.config.rewarm_wind == 0.5
    res = ctrl.set_parameters([Parameter("rewarm_wind", value=-1.0)])[0]
    assert not res.successful and "rewarm_wind" in res.reason and ctrl.mppi.config.rewarm_wind == 0.5
    # the plan's margin beyond a_max (a fraction of it, at most 1); above, refused with the name
    assert ctrl.set_parameters([Parameter("plan_margin", value=0.05)])[0].successful
    assert ctrl.mppi.config.a_plan == pytest.approx(1.05 * ctrl.mppi.config.a_max)
    res = ctrl.set_parameters([Parameter("plan_margin", value=1.5)])[0]
    assert not res.successful and "plan_margin" in res.reason and ctrl.mppi.config.plan_margin == 0.05
    # the completion rule: the preset's (weights: stop), then hold at run time; a bad value is refused
    assert ctrl.mppi.cost.completion == "stop"
    assert ctrl.set_parameters([Parameter("cost.completion", value="hold")])[0].successful
    assert ctrl.mppi.cost.completion == "hold"
    res = ctrl.set_parameters([Parameter("cost.completion", value="linger")])[0]
    assert not res.successful and "cost.completion" in res.reason and ctrl.mppi.cost.completion == "hold"


@pytest.mark.skipif(cuda_status()[0], reason="CUDA is usable here")
def test_mppi_device_cuda_without_cuda_refuses_to_start_and_auto_falls_back(h):
    with pytest.raises(Exception, match="cuda"):
        h.add(MppiControllerNode, node_name="gpu", parameter_overrides=FAST_MPPI[:-1] + params(device="cuda"))
    ctrl = h.add(MppiControllerNode, parameter_overrides=FAST_MPPI[:-1] + params(device="auto"))
    assert ctrl.device == "cpu"


# --------------------------------------------------------------------------- params files
@pytest.mark.parametrize("cls,name", [(UavSimulatorNode, "uav_simulator"), (NdoEstimatorNode, "ndo_estimator"),
                                      (VirtualTargetNode, "virtual_target"), (MppiControllerNode, "mppi_controller"),
                                      (PursuitGuidanceNode, "pursuit_guidance")])
def test_shipped_params_files_load_in_any_namespace(cls, name):
    import yaml  # noqa: PLC0415

    path = os.path.join(REPO, "config", f"{name}.yaml")
    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    (key, body), = data.items()
    assert key == f"/**/{name}"

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    expected = dict(flat(body["ros__parameters"]))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", path, "-r", "__ns:=/uav9"])
    try:
        extra = params(device="cpu") if name == "mppi_controller" else []
        node = cls(context=ctx, parameter_overrides=extra)
        try:
            for k, v in expected.items():
                if name == "mppi_controller" and k == "device":
                    continue
                got = node.get_parameter(k).value
                assert (list(got) if isinstance(got, (list, tuple)) or hasattr(got, "tolist") else got) == v, k
            # every parameter is in the file, except the empty-by-default keep-out zone list
            assert set(expected) - {"use_sim_time"} == set(node.params.values) - {"cost.keep_out.zones"}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_incompatible_qos_publisher_is_reported_by_the_graph_check(h):
    from rclpy.qos import qos_profile_sensor_data  # noqa: PLC0415

    class FastCheck(NdoEstimatorNode):
        qos_check_period = 0.05

    ndo = h.add(FastCheck)
    h.probe.create_publisher(Odometry, "odom", qos_profile_sensor_data)  # best effort, as many drivers
    h.spin_until(lambda: ndo.counters.counts.get("qos_incompatible") == 1, what="QoS warning")
    h.spin_for(0.2)
    assert ndo.counters.counts["qos_incompatible"] == 1  # warned once per publisher
