"""The l1_guidance and npfg_guidance nodes in-process: same-stamp inputs, the core's command,
the path and wind estimate, diagnostics, and the shipped params files."""

from __future__ import annotations

import math
import os

import pytest
from ros_fixtures import REPO, RosHarness, make_odom, make_path, make_point, make_vector, params  # noqa: I001

import rclpy  # noqa: E402
from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402

from mppi_guidance_ros.core.l1_guidance import L1Guidance  # noqa: E402
from mppi_guidance_ros.core.npfg import NPFG  # noqa: E402
from mppi_guidance_ros.core.path import Path  # noqa: E402
from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.l1_guidance import L1GuidanceNode  # noqa: E402
from mppi_guidance_ros.nodes.npfg_guidance import NpfgGuidanceNode  # noqa: E402


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


def _wire(h, node, path=False):
    cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
    pw = h.probe.create_publisher(Vector3Stamped, "wind/estimate", STREAM_QOS)
    pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
    h.spin_until(lambda: po.get_subscription_count() and pt.get_subscription_count()
                 and pw.get_subscription_count(), what="subscriptions")
    return cmds, po, pt, pw, pp


def test_l1_node_uses_the_wind_estimate_of_the_same_stamp(h):
    node = h.add(L1GuidanceNode, parameter_overrides=params(use_wind_estimate=True))
    cmds, po, pt, pw, _ = _wire(h, node)
    yaw = -math.asin(0.9)
    po.publish(make_odom(0, 0.0, 0.0, yaw))
    pt.publish(make_point(0, 4.0, 3.0))
    h.spin_for(0.05)
    assert not cmds                      # waits for the estimate of that stamp
    pw.publish(make_vector(0, 0.0, 9.0))
    h.spin_until(lambda: cmds, what="command")
    ref = L1Guidance(10.0, 30.0).command(0.0, 0.0, yaw, 4.0, 3.0, (0.0, 9.0))
    assert cmds[0].accel.linear.y == ref
    assert ref != L1Guidance(10.0, 30.0).command(0.0, 0.0, yaw, 4.0, 3.0)   # the wind matters


def test_npfg_node_waits_for_the_path_then_follows_the_targets_segment(h):
    node = h.add(NpfgGuidanceNode, parameter_overrides=params(use_wind_estimate=True, period=2.0))
    cmds, po, pt, pw, pp = _wire(h, node)
    # Before any path: no command (the pose waits, counted).
    po.publish(make_odom(0, 21.0, 1.0, 0.5))
    pt.publish(make_point(0, 24.0, 8.0))           # on segment 1 of the trapezoid
    pw.publish(make_vector(0, -3.0, 2.0))
    h.spin_for(0.1)
    assert not cmds and node.counters.counts.get("waiting_for_path", 0) >= 1
    pp.publish(make_path([(0.0, 0.0), (20.0, 0.0), (30.0, 20.0), (0.0, 20.0)]))
    h.spin_until(lambda: cmds, what="command after the path")
    trap = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
    from mppi_guidance_ros.core.npfg import NPFGConfig  # noqa: PLC0415

    ref = NPFG(trap, 10.0, 30.0, NPFGConfig(period=2.0), look_ahead=5.0).update(21.0, 1.0, 0.5, 1, (-3.0, 2.0),
                                                                 math.hypot(4.0, 8.0))
    assert cmds[0].accel.linear.y == pytest.approx(ref.accel, abs=1e-12)
    assert node._last.track_error == pytest.approx(ref.track_error)
    level, _, values = node.health()
    assert values["bearing_feasibility"] == 1.0 and "track_error_bound" in values
    # A bad period is refused by the node, naming the parameter.
    res = node.set_parameters([rclpy.parameter.Parameter("period", value=-1.0)])
    assert not res[0].successful and "period" in res[0].reason


@pytest.mark.parametrize("cls,name", [(L1GuidanceNode, "l1_guidance"), (NpfgGuidanceNode, "npfg_guidance")])
def test_shipped_params_files_load_in_any_namespace(cls, name):
    import yaml  # noqa: PLC0415

    path = os.path.join(REPO, "config", f"{name}.yaml")
    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    (key, body), = data.items()
    assert key == f"/**/{name}"
    expected = body["ros__parameters"]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", path, "-r", "__ns:=/uav7"])
    try:
        node = cls(context=ctx)
        try:
            for k, v in expected.items():
                assert node.get_parameter(k).value == v, k
            assert set(expected) - {"use_sim_time"} == set(node.params.values)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# --------------------------------------------------------------------------- end of mission, setpoints
def _rig(h, cls, **over):
    from std_msgs.msg import Bool  # noqa: PLC0415

    node = h.add(cls, parameter_overrides=params(**over))   # no wind estimate: wind (0, 0)
    cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
    pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
    pc = h.probe.create_publisher(Bool, "guidance/complete", LATCHED_QOS)
    h.spin_until(lambda: po.get_subscription_count() and pt.get_subscription_count(), what="subscriptions")
    pp.publish(make_path([(0.0, 0.0), (50.0, 50.0)]))
    h.spin_until(lambda: node.path is not None, what="path")
    return node, cmds, po, pt, pc


@pytest.mark.parametrize("cls", [L1GuidanceNode, NpfgGuidanceNode])
@pytest.mark.parametrize("mode", ["loiter", "zero"])
def test_l1_and_npfg_end_of_mission_like_the_other_controllers(h, cls, mode):
    from std_msgs.msg import Bool  # noqa: PLC0415

    from mppi_guidance_ros.core.path import VirtualTarget  # noqa: PLC0415
    from mppi_guidance_ros.nodes.conversions import stamp_ns  # noqa: PLC0415
    from mppi_guidance_ros.nodes.mission_end import loiter_path  # noqa: PLC0415

    node, cmds, po, pt, pc = _rig(h, cls, on_complete=mode, loiter_radius=12.0)
    po.publish(make_odom(0, 40.0, 40.0, 0.5))
    pt.publish(make_point(0, 43.5, 43.5))
    h.spin_until(lambda: len(cmds) == 1, what="the mission's command")
    pc.publish(Bool(data=True))
    h.spin_until(lambda: node.mission_end.active, what="end of mission")
    pose = (48.0, 49.0, 0.7)
    po.publish(make_odom(10_000_000, *pose))        # no target comes any more
    h.spin_until(lambda: len(cmds) == 2, what="the end-of-mission command")
    c = cmds[1]
    assert stamp_ns(c.header.stamp) == 10_000_000 and c.header.frame_id == "base_link"
    if mode == "zero":
        assert c.accel.linear.y == 0.0
    else:
        # the node's own law on the 12 m loiter polygon around (50, 50), with its own virtual target
        path = loiter_path((50.0, 50.0), 12.0, pose[2])
        vt = VirtualTarget(path, 5.0)
        st = vt.update(pose[0], pose[1])
        if cls is L1GuidanceNode:
            want = L1Guidance(10.0, 30.0).command(*pose, *vt.point, (0.0, 0.0))
        else:
            want = NPFG(path, 10.0, 30.0, look_ahead=5.0).update(*pose, st.seg, (0.0, 0.0), st.s).accel
        assert c.accel.linear.y == pytest.approx(want, rel=1e-12) and want != 0.0
        assert node.health()[2]["on_complete"] == "loiter"
    pc.publish(Bool(data=False))                    # a new mission: the behaviour ends
    h.spin_until(lambda: not node.mission_end.active, what="mission end off")


@pytest.mark.parametrize("cls", [L1GuidanceNode, NpfgGuidanceNode])
def test_l1_and_npfg_publish_setpoints_when_asked(h, cls):
    from geometry_msgs.msg import TwistStamped  # noqa: PLC0415
    from std_msgs.msg import Float64  # noqa: PLC0415

    node, cmds, po, pt, _ = _rig(h, cls, publish_setpoints=True)
    rates = h.listen(TwistStamped, "cmd/yaw_rate", STREAM_QOS)
    banks = h.listen(Float64, "cmd/bank_angle", STREAM_QOS)
    h.spin_until(lambda: node.setpoints.rate_pub.get_subscription_count(), what="graph")
    po.publish(make_odom(30_000_000, 10.0, 12.0, 0.3))
    pt.publish(make_point(30_000_000, 13.5, 15.5))
    h.spin_until(lambda: cmds and rates and banks, what="command and setpoints")
    a = cmds[0].accel.linear.y
    assert a != 0.0
    assert rates[0].twist.angular.z == pytest.approx(a / 10.0, rel=1e-12)
    assert banks[0].data == pytest.approx(math.atan(a / 9.80665), rel=1e-12)


# --------------------------------------------------------------------------- the cost-to-go term in the node
@pytest.mark.parametrize("max_cells", [1_000_000, 5_000])
def test_mppi_node_computes_the_cost_to_go_grid_in_a_worker_and_reports_it(h, max_cells):
    """The node's grid comes from a worker process (the control loop does not wait for it); /diagnostics
    says which grid is in use, and WARNs when the path's grid is larger than the limit (the node then
    flies without the term)."""
    import time  # noqa: PLC0415

    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    node = h.add(MppiControllerNode, parameter_overrides=params(**{
        "samples": 64, "horizon": 10, "control_dt": 0.05, "lambda": 1.0, "warmup_iterations": 1,
        "use_wind_estimate": True, "backend": "array", "cost.type": "robust", "cost.cost_to_go": 3.0,
        "cost.cost_to_go_max_cells": max_cells}))
    cmds, po, pt, pw, pp = _wire(h, node)
    pp.publish(make_path([(0.0, 0.0), (20.0, 0.0), (30.0, 20.0), (0.0, 20.0)]))
    h.spin_until(lambda: node.path is not None, what="path")
    t0 = time.monotonic()
    k = 0

    def fly_until(pred, what):
        nonlocal k
        while not pred():
            assert time.monotonic() - t0 < 30.0, what
            ns = k * 50_000_000
            po.publish(make_odom(ns, 1.0 + 0.5 * k * 0.05, 0.0, 0.0))
            pt.publish(make_point(ns, 6.0 + 0.5 * k * 0.05, 0.0))
            pw.publish(make_vector(ns, 0.0, 3.0))
            h.spin_for(0.05)
            k += 1

    fly_until(lambda: len(cmds) >= 3, "commands")
    if max_cells >= 1_000_000:
        fly_until(lambda: "grid for wind (0.00, 3.00)" in node.health()[2].get("cost_to_go", ""), "the grid")
        level, _, values = node.health()
        assert level == 0 and node.mppi.value_grid is not None
    else:
        fly_until(lambda: node.health()[0] >= 1 and "max_cells" in node.health()[1], "the WARN")
        level, message, values = node.health()
        assert "more than max_cells 5000" in message and "flying without the term" in message
        assert node.mppi.value_grid is None and len(cmds) >= 3
