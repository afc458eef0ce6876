"""Reliability (docs/RELIABILITY.md), node-side defects of the second review:

* the controller's target state on paths that overlap or cross themselves (ROS == core);
* a second publisher of ``odom`` (two simulators on one namespace) reported as ERROR;
* parameters: every batched ``get_parameters`` answers (no uninitialized parameter), an
  empty-list parameter can be set and cleared, ``qos_overrides.*`` of the odometry is taken, any other refused by name;
* sizes: a path beyond ``MAX_WAYPOINTS`` is refused unread, the controller survives a path
  its solver cannot take;
* every node exits 0 on SIGINT, in lockstep (sim time) and in real time (wall clock), as
  processes from the colcon install.
"""

from __future__ import annotations

import copy
import math
import os
import signal
import time

import numpy as np
import pytest

from ros_fixtures import (PAPER_MPPI, EXECUTABLES, PACKAGE, VENV, RosHarness, colcon_build, diag_level, diag_message,  # noqa: I001
                          diag_status, diag_values, make_odom, make_path, make_point, params, ros2_run_path,
                          kill_with_stacks, sourced_env, start, stop)

from mppi_guidance_ros.core import parse_scenario, run_scenario  # noqa: E402
from mppi_guidance_ros.core.validation import ConfigError  # noqa: E402
from mppi_guidance_ros.core.path import MAX_WAYPOINTS, Path, TargetTracker, VirtualTarget  # noqa: E402
from mppi_guidance_ros.ros_engine import max_position_difference, run_scenario_ros  # noqa: E402

OUT_AND_BACK = [[0.0, 0.0], [20.0, 0.0], [0.0, 0.0]]
# A figure-eight of straight legs: leg 0 crosses leg 2 at (10, 10), and leg 4 runs back over leg 0.
FIGURE_EIGHT = [[0.0, 0.0], [20.0, 20.0], [20.0, 0.0], [0.0, 20.0], [0.0, 0.0], [20.0, 20.0]]


# --------------------------------------------------------------------------- target state on overlapping paths
def test_locate_from_takes_the_pass_the_target_is_on():
    p = Path(OUT_AND_BACK)
    # (16, 0) lies on both legs; from (seg 0, s 17) the outbound leg is behind: the return leg, 4 m in
    assert p.locate(16.0, 0.0) == (0, 16.0)                      # the point-only lookup: the wrong pass
    assert p.locate_from(0, 17.0, 16.0, 0.0) == (1, 4.0)
    assert p.locate_from(0, 10.0, 16.0, 0.0) == (0, 16.0)        # ahead on the same leg
    assert p.locate_from(1, 4.0, 17.0, 0.0) is None              # behind on the last leg: not monotone
    assert p.locate_from(1, 4.0, 3.0, 1.0) is None               # off the path


@pytest.mark.parametrize("waypoints", [OUT_AND_BACK, FIGURE_EIGHT], ids=["out_and_back", "figure_eight"])
def test_tracker_recovers_the_exact_core_state_where_a_point_lookup_does_not(waypoints):
    """A UAV flying the path with a lateral offset; the tracker, fed the UAV position and the
    transported target point, holds the core target's (segment, s) exactly at every step."""
    path = Path(waypoints)
    truth = VirtualTarget(path, 5.0)
    tracker = TargetTracker(path, 5.0)
    wrong_lookups = 0
    for d in np.arange(0.0, path.total_length + 6.0, 0.25):
        j = min(int(np.searchsorted(path.arc_start, min(d, path.total_length), side="right") - 1), path.n_segments - 1)
        s = min(d - path.arc_start[j], path.length[j])
        x, y = path.point(j, s)
        nx, ny = -path.direction[j, 1], path.direction[j, 0]
        x, y = float(x) + 1.5 * nx, float(y) + 1.5 * ny
        st = truth.update(x, y)
        tx, ty = truth.point
        got, how = tracker.follow(x, y, tx, ty)
        assert (got.seg, got.s) == (st.seg, st.s) and how == "rule", (d, got, st, how)
        seg_lookup, _ = path.locate(tx, ty, tol=1e-6)
        wrong_lookups += seg_lookup != st.seg
    assert truth.at_final_waypoint
    assert wrong_lookups > 0  # the point alone is ambiguous on this path


def test_tracker_falls_back_to_monotone_progress_then_to_the_nearest_point():
    path = Path(OUT_AND_BACK)
    tr = TargetTracker(path, 5.0)
    # a target node that joined at the nearest point: not the rule's answer, found ahead
    st, how = tr.follow(30.0, 30.0, 12.0, 0.0)
    assert how == "forward" and (st.seg, st.s) == (0, 12.0)
    st, how = tr.follow(30.0, 30.0, 5.0, 0.0)  # behind on the way out, ahead on the way back
    assert how == "forward" and (st.seg, st.s) == (1, 15.0)
    st, how = tr.follow(30.0, 30.0, 10.0, 0.0)  # behind on the last leg: relocated (the caller warns)
    assert how == "relocated" and (st.seg, st.s) == (0, 10.0)


def _small_mppi_scenario(waypoints, duration):
    data = {
        "name": "overlap", "duration": duration, "sim_dt": 0.01, "airspeed": 10.0, "look_ahead": 5.0,
        "a_max": 30.0, "waypoints": waypoints, "initial_state": {"x": 0.0, "y": 0.0, "heading_deg": 0.0},
        "score": {"cost": "complex"}, "wind": {"model": "none"},
        "mppi": {"samples": 128, "horizon": 20, "control_dt": 0.05, "noise_sigma": 10.0, "nu": 1000.0,
                 "warmup_iterations": 10, "control_weight": 0.0001, "cost": {"cost": "complex"}},
        "runs": [{"name": "mppi", "controller": "mppi", "wind_estimate": "none", "mppi": {"lambda": 1.0}}],
    }
    return parse_scenario(copy.deepcopy(data), preset="paper")


@pytest.mark.parametrize("waypoints,duration", [(OUT_AND_BACK, 8.0), (FIGURE_EIGHT, 14.0)],
                         ids=["out_and_back", "figure_eight"])
def test_ros_engine_equals_core_on_overlapping_and_self_crossing_paths(waypoints, duration):
    scn = _small_mppi_scenario(waypoints, duration)
    core = run_scenario(scn, device="cpu", seed=0)[0]
    ros = run_scenario_ros(scn, device="cpu", seed=0)[0]
    assert core.completed, "the scenario must complete in the core engine for the comparison to mean much"
    assert (ros.completed, ros.time_to_complete) == (core.completed, core.time_to_complete)
    assert len(ros.series["t"]) == len(core.series["t"])
    assert max_position_difference(core, ros) < 1e-6
    np.testing.assert_array_equal(ros.series["target_x"], core.series["target_x"])
    assert ros.cost_sum == pytest.approx(core.cost_sum, rel=1e-12)


# --------------------------------------------------------------------------- two simulators on one namespace
def test_a_second_odom_publisher_is_an_error_in_the_diagnostics_and_the_log():
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415

    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    with RosHarness() as h:
        diags = h.listen(DiagnosticArray, "/diagnostics")
        sim = h.add(UavSimulatorNode, parameter_overrides=params(mode="realtime", real_time_factor=0.1))
        tgt = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=[0.0, 0.0, 50.0, 0.0]))
        h.spin_until(lambda: diag_level(diag_status(diags, "uav_simulator")) == 0, timeout=20.0, what="sim OK")
        assert not sim.publisher_check.problems
        second = h.add(UavSimulatorNode, node_name="uav_simulator_2",
                       parameter_overrides=params(mode="realtime", real_time_factor=0.1))

        def both_error():
            sim.publisher_check.poll()
            tgt.publisher_check.poll()
            return all(diag_level(diag_status(diags, n)) == 2 for n in ("uav_simulator", "virtual_target"))

        h.spin_until(both_error, timeout=20.0, what="ERROR from the simulator and the target node")
        st = diag_status(diags, "virtual_target")
        assert "has 2 publishers" in diag_message(st) and "uav_simulator_2" in diag_message(st)
        assert "uav_simulator_2" in diag_values(st)[f"publishers.{h.ns}/odom"]
        h.remove(second)

        def ok_again():
            sim.publisher_check.poll()
            return not sim.publisher_check.problems

        h.spin_until(ok_again, timeout=20.0, what="one publisher again")


def test_two_different_poses_with_one_stamp_are_counted_as_inconsistent_odometry():
    from geometry_msgs.msg import PointStamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conventions import STREAM_QOS  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    with RosHarness() as h:
        tgt = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=[0.0, 0.0, 50.0, 0.0]))
        got = h.listen(PointStamped, "virtual_target", STREAM_QOS)
        po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        h.spin_until(lambda: po.get_subscription_count(), what="graph")
        po.publish(make_odom(10_000_000, 0.0, 0.0, 0.0))
        po.publish(make_odom(10_000_000, 0.0, 0.0, 0.0))      # a republished state: answered again
        po.publish(make_odom(10_000_000, 3.0, -2.0, 0.0))     # another vehicle's state, same stamp
        h.spin_until(lambda: tgt.counters.counts.get("odom_inconsistent", 0) == 1 and len(got) == 2,
                     what="the inconsistent pose counted")


# --------------------------------------------------------------------------- parameters
def _call(h, client, request):
    assert client.wait_for_service(timeout_sec=10.0)
    fut = client.call_async(request)
    h.spin_until(fut.done, timeout=10.0, what=f"{type(request).__name__}")
    return fut.result()


def test_every_parameter_answers_a_batched_get_and_an_empty_list_sets_and_clears():
    """What ``ros2 param dump`` / ``get`` / ``set`` do, through the parameter services."""
    from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: PLC0415
    from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: PLC0415
    from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters  # noqa: PLC0415

    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(**PAPER_MPPI, device="cpu", samples=64, horizon=10))
        base = f"{h.ns}/mppi_controller"
        names = _call(h, h.probe.create_client(ListParameters, f"{base}/list_parameters"),
                      ListParameters.Request()).result.names
        assert "cost.keep_out.zones" in names and len(names) > 30
        values = _call(h, h.probe.create_client(GetParameters, f"{base}/get_parameters"),
                       GetParameters.Request(names=list(names))).values
        assert len(values) == len(names)  # was [] for the whole batch: one uninitialized parameter
        unset = [n for n, v in zip(names, values) if v.type == ParameterType.PARAMETER_NOT_SET]
        assert not unset
        zones = values[list(names).index("cost.keep_out.zones")]
        assert zones.type == ParameterType.PARAMETER_DOUBLE_ARRAY and list(zones.double_array_value) == []

        setter = h.probe.create_client(SetParameters, f"{base}/set_parameters")

        def set_zones(value: ParameterValue):
            r = _call(h, setter, SetParameters.Request(parameters=[ParameterMsg(name="cost.keep_out.zones",
                                                                                  value=value)]))
            return r.results[0]

        dbl = ParameterType.PARAMETER_DOUBLE_ARRAY
        assert set_zones(ParameterValue(type=dbl, double_array_value=[10.0, 5.0, 2.0])).successful
        assert node.params["cost.keep_out.zones"] == [10.0, 5.0, 2.0]
        # ros2 param set ... "[]" sends an empty BOOL_ARRAY: clears
        assert set_zones(ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY, bool_array_value=[])).successful
        assert node.params["cost.keep_out.zones"] == []
        # integers become floats; strings, scalars and deletion are refused naming the parameter
        assert set_zones(ParameterValue(type=ParameterType.PARAMETER_INTEGER_ARRAY,
                                        integer_array_value=[1, 2, 3])).successful
        assert node.params["cost.keep_out.zones"] == [1.0, 2.0, 3.0]
        for bad, why in ((ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=["a"]),
                          "expected a list of numbers"),
                         (ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1.0),
                          "expected a list of numbers"),
                         (ParameterValue(type=ParameterType.PARAMETER_NOT_SET), "set [] to clear")):
            r = set_zones(bad)
            assert not r.successful and "cost.keep_out.zones" in r.reason and why in r.reason, r.reason
        assert node.params["cost.keep_out.zones"] == [1.0, 2.0, 3.0]
        values = _call(h, h.probe.create_client(GetParameters, f"{base}/get_parameters"),
                       GetParameters.Request(names=list(names))).values
        assert len(values) == len(names)


def test_empty_list_from_the_command_line_and_integers_are_accepted():
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    with RosHarness() as h:
        a = h.add(MppiControllerNode, node_name="a", cli_args=["--ros-args", "-p", "cost.keep_out.zones:=[]",
                                                                "-p", "device:=cpu", "-p", "samples:=64"])
        b = h.add(MppiControllerNode, node_name="b", cli_args=["--ros-args", "-p", "cost.keep_out.zones:=[1,2,3]",
                                                                "-p", "device:=cpu", "-p", "samples:=64"])
        assert a.params["cost.keep_out.zones"] == [] and a.get_parameter("cost.keep_out.zones").value == []
        assert b.params["cost.keep_out.zones"] == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("override, match", [
    ("durability:=transient_local", r"subscription\.durability='transient_local': not a QoS override this node offers"),
    ("depth:=0", r"qos_overrides\..*/odom\.subscription\.\*: .*depth 0: keep last needs a depth of at least 1"),
    ("reliability:=sometimes", r"qos_overrides\..*/odom\.subscription\.\*: .*sometimes"),
])
def test_odometry_qos_overrides_are_validated_and_others_refused_by_name(override, match):
    from mppi_guidance_ros.nodes.params import ParameterError  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    with RosHarness() as h:
        with pytest.raises(ParameterError, match=match):
            h.add(VirtualTargetNode, cli_args=["--ros-args", "-p", f"qos_overrides.{h.ns}/odom.subscription.{override}"])
        with pytest.raises(ParameterError, match=r"qos_overrides\..*/path\.subscription\.depth=5: not a QoS override"):
            h.add(VirtualTargetNode, cli_args=["--ros-args", "-p", f"qos_overrides.{h.ns}/path.subscription.depth:=5"])


def test_an_odometry_qos_override_of_a_node_without_that_subscription_is_warned_as_ignored(capfd):
    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415

    with RosHarness() as h:
        sim = h.add(UavSimulatorNode, cli_args=["--ros-args", "-p", f"qos_overrides.{h.ns}/odom.subscription.depth:=5"])
        assert sim.counters.counts.get("parameter_unknown") == 1
    assert "odom.subscription.depth': this node has no such subscription; ignored" in capfd.readouterr().err


def test_a_best_effort_odometry_source_gets_a_command_for_every_pose():
    """A sensor-data (best-effort, keep last 5) odometry publisher -- a PX4 bridge, most drivers -- matches a
    controller told ``qos_overrides.<ns>/odom.subscription.reliability: best_effort``, which then commands every
    pose; without the override the two QoS are incompatible and it gets nothing (and says so)."""
    from geometry_msgs.msg import AccelStamped, PointStamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conventions import STREAM_QOS  # noqa: PLC0415
    from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: PLC0415

    with RosHarness() as h:
        node = h.add(PursuitGuidanceNode, cli_args=["--ros-args", "-p",
                                                    f"qos_overrides.{h.ns}/odom.subscription.reliability:=best_effort"])
        sub = next(s for s in node.subscriptions if s.topic_name == f"{h.ns}/odom")
        assert sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        po = h.probe.create_publisher(Odometry, "odom", qos_profile_sensor_data)
        pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
        h.spin_until(lambda: po.get_subscription_count() and pt.get_subscription_count(), what="graph")
        h.spin_for(0.3)
        for k in range(20):
            ns = k * 20_000_000
            pt.publish(make_point(ns, 0.2 * k + 5.0, 2.0))
            po.publish(make_odom(ns, 0.2 * k, 0.0, 0.0))
            h.spin_until(lambda k=k: len(cmds) >= k + 1, timeout=10.0, what=f"command {k}")
        assert len(cmds) == 20 and all(c.accel.linear.y > 0.0 for c in cmds)   # the target is to the left


# --------------------------------------------------------------------------- sizes
def _serialized_path(n_poses: int) -> bytes:
    """A serialized nav_msgs/Path of ``n_poses`` poses, built from the bytes of a short one
    (a PoseStamped of an empty frame is 72 bytes, a multiple of the CDR alignment)."""
    from nav_msgs.msg import Path as PathMsg  # noqa: F401, PLC0415
    from rclpy.serialization import serialize_message  # noqa: PLC0415

    b2 = serialize_message(make_path([(0.0, 0.0), (1.0, 0.0)]))
    b3 = serialize_message(make_path([(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)]))
    chunk = b3[len(b2):]
    assert len(chunk) % 8 == 0
    raw = bytearray(b2 + chunk * (n_poses - 2))
    raw[20:24] = n_poses.to_bytes(4, "little")
    return bytes(raw)


def test_an_oversized_serialized_path_is_refused_unread():
    from mppi_guidance_ros.nodes.virtual_target import path_from_wire, serialized_pose_count  # noqa: PLC0415

    from rclpy.serialization import serialize_message  # noqa: PLC0415

    ok = serialize_message(make_path([(float(i), float(i % 2)) for i in range(MAX_WAYPOINTS)]))
    assert serialized_pose_count(ok) == MAX_WAYPOINTS
    assert path_from_wire(ok, "map").n_segments == MAX_WAYPOINTS - 1
    with pytest.raises(ConfigError, match=rf"path.poses: {MAX_WAYPOINTS + 1} poses is more than the limit of "
                                          rf"{MAX_WAYPOINTS} waypoints"):
        path_from_wire(_serialized_path(MAX_WAYPOINTS + 1), "map")
    big = _serialized_path(1_000_000)  # the review's 1e6-pose path (72 MB): refused by its size
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"byte limit \(1000000 poses"):
        path_from_wire(big, "map")
    print(f"1e6-pose path refused in {1e3 * (time.perf_counter() - t0):.3f} ms")
    with pytest.raises(ConfigError, match=rf"{MAX_WAYPOINTS + 1} waypoints is more than the limit"):
        Path([[float(i), 0.0] for i in range(MAX_WAYPOINTS + 1)])


def test_nodes_refuse_a_path_beyond_the_limit_and_keep_flying():
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from geometry_msgs.msg import AccelStamped, PointStamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: PLC0415
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    with RosHarness() as h:
        ctrl = h.add(MppiControllerNode, parameter_overrides=params(**PAPER_MPPI, device="cpu", samples=64, horizon=10))
        tgt = h.add(VirtualTargetNode, cli_args=["--ros-args", "-r", "path:=target_path"],
                    parameter_overrides=params(waypoints=[0.0, 0.0, 20.0, 0.0, 30.0, 20.0, 0.0, 20.0]))
        diags = h.listen(DiagnosticArray, "/diagnostics")
        cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
        pw = h.probe.create_publisher(PathMsg, "waypoints_in", LATCHED_QOS)
        po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
        h.spin_until(lambda: pp.get_subscription_count() and pw.get_subscription_count()
                     and po.get_subscription_count() >= 2 and pt.get_subscription_count(), what="graph")
        pp.publish(make_path([(0.0, 0.0), (50.0, 0.0)]))
        h.spin_until(lambda: ctrl.mppi is not None, what="the first path")
        big = _serialized_path(5 * MAX_WAYPOINTS)
        pp.publish(big)
        pw.publish(big)
        h.spin_until(lambda: ctrl.counters.counts.get("path_rejected") == 1
                     and tgt.counters.counts.get("path_rejected") == 1, timeout=20.0, what="both refusals")
        assert ctrl.path.n_segments == 1 and tgt.target.path.n_segments == 3  # kept
        po.publish(make_odom(10_000_000, 0.0, 1.0, 0.0))
        pt.publish(make_point(10_000_000, 5.0, 0.0))
        h.spin_until(lambda: any(c.header.stamp.nanosec == 10_000_000 for c in cmds), what="a command after it")
        h.spin_until(lambda: any("path_rejected" in st.message and st.level[0] >= 1 for a in diags for st in a.status
                                 if st.name.endswith("/mppi_controller")), timeout=10.0,
                     what="diagnostics naming path_rejected")


def test_controller_survives_a_path_its_solver_refuses():
    """The fused kernel raises ConfigError for a path beyond its shared memory; the same guard
    holds for any solver: the path is refused with the reason, the old one kept."""
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    with RosHarness() as h:
        ctrl = h.add(MppiControllerNode, parameter_overrides=params(**PAPER_MPPI, device="cpu", samples=64, horizon=10))
        ctrl._on_path(make_path([(0.0, 0.0), (50.0, 0.0)]))
        first = ctrl.path
        real = ctrl.mppi.set_path

        def refuse(path):
            real(path)
            if path is not first:
                raise ConfigError(f"path/keep-out/horizon too large for the kernel backend ({path.n_segments} "
                                  "segments)")

        ctrl.mppi.set_path = refuse
        ctrl._on_path(make_path([(0.0, 0.0), (50.0, 0.0), (50.0, 50.0)]))
        assert ctrl.counters.counts["path_rejected"] == 1
        assert ctrl.path is first and ctrl.mppi.path is first
        ctrl.mppi = None
        ctrl._new_mppi = lambda path: (_ for _ in ()).throw(RuntimeError("cudaErrorMemoryAllocation"))
        ctrl._on_path(make_path([(0.0, 0.0), (50.0, 50.0)]))
        assert ctrl.counters.counts["path_rejected"] == 2 and ctrl.path is first


# --------------------------------------------------------------------------- SIGINT, every node, both modes
pytest_colcon = pytest.mark.skipif(not os.path.isfile(os.path.join(VENV, "bin", "colcon")),
                                   reason="colcon is not installed in this interpreter's venv")


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    return colcon_build(str(tmp_path_factory.mktemp("nodes-install")))


@pytest_colcon
def test_every_node_exits_0_on_sigint_mid_flight_in_lockstep_and_realtime(install, tmp_path):
    """Both flights at once (10 processes, the shipped params files: sim time from the
    simulator's /clock): lockstep and realtime; every node is seen working (its output
    heard), then each gets one SIGINT while the flights go on."""
    from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conventions import STREAM_QOS  # noqa: PLC0415

    env = sourced_env(install)
    share = os.path.join(install, PACKAGE, "share", PACKAGE, "config")
    tag = f"sig_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    procs = {}
    heard = {}
    with RosHarness() as h:
        try:
            for mode in ("lockstep", "realtime"):
                ns = f"/{tag}_{mode}"
                for topic, typ in (("odom", Odometry), ("virtual_target", PointStamped),
                                   ("wind/estimate", Vector3Stamped), ("cmd/lateral_accel", AccelStamped),
                                   ("cmd_pursuit", AccelStamped)):
                    heard[(mode, topic)] = h.listen(typ, f"{ns}/{topic}", STREAM_QOS)
                for exe in EXECUTABLES:
                    cmd = [ros2_run_path(install, exe), "--ros-args", "--params-file",
                           os.path.join(share, f"{exe}.yaml"), "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock",
                           "-r", f"/diagnostics:={ns}/diagnostics"]
                    if exe == "uav_simulator":
                        cmd += ["-p", f"mode:={mode}", "-p", "command_timeout:=0.2"]
                    if exe == "virtual_target":
                        # a 300-m line (30 s of flight): a lockstep flight of the shipped trapezoid can end
                        # before a slow-starting node is heard at all
                        cmd += ["-p", "waypoints:=[0.0, 0.0, 300.0, 0.0]"]
                    if exe == "mppi_controller":
                        cmd += ["-p", "device:=cpu", "-p", "backend:=array", "-p", "samples:=128", "-p", "horizon:=20",
                                "-p", "control_dt:=0.05"]
                    if exe == "pursuit_guidance":
                        cmd += ["-r", "cmd/lateral_accel:=cmd_pursuit"]  # the MPPI controller flies
                    procs[(mode, exe)] = start(cmd, env, str(tmp_path / f"{mode}.{exe}.log"))

            def log(key):
                return (tmp_path / f"{key[0]}.{key[1]}.log").read_text(errors="replace")

            def working():
                for key, (p, _) in procs.items():
                    if p.poll() is not None:
                        raise AssertionError(f"{key} exited early ({p.returncode}): {log(key)[-2000:]}")
                # the lockstep simulator has stepped (odom after a command) in both flights
                return all(len(v) >= 3 for v in heard.values())

            try:
                h.spin_until(working, timeout=90.0, what="both flights under way")
            except AssertionError as exc:
                raise AssertionError(f"{exc}: heard {[(k, len(v)) for k, v in heard.items()]}") from None
            # SIGUSR1 prints the stacks and changes nothing else (the simulator then still exits 0 below)
            sim = procs[("realtime", "uav_simulator")][0]
            os.kill(sim.pid, signal.SIGUSR1)
            t0 = time.monotonic()
            while "most recent call first" not in log(("realtime", "uav_simulator")) and time.monotonic() - t0 < 10:
                time.sleep(0.05)
            assert "most recent call first" in log(("realtime", "uav_simulator")) and sim.poll() is None
            for p, _ in procs.values():
                os.killpg(p.pid, signal.SIGINT)  # one SIGINT each
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and any(p.poll() is None for p, _ in procs.values()):
                time.sleep(0.05)
        finally:
            codes = {key: kill_with_stacks(p) if p.poll() is None else p.returncode  # stacks to the log
                     for key, (p, _) in procs.items()}
            for _, f in procs.values():
                f.close()
    bad = {k: c for k, c in codes.items() if c != 0}
    for key in bad:  # the whole log (its stacks) to the captured output: the assertion's text is cut
        print(f"===== {key} exit {bad[key]}\n{log(key)}")
    assert not bad, {k: log(k)[-4000:] for k in bad}
    for key in procs:
        text = log(key)
        assert "FATAL" not in text and "Traceback" not in text, (key, text[-1500:])


def test_run_node_treats_a_signal_as_a_stop_between_callbacks():
    """The mechanism behind the exit code: SIGINT sets a flag; the callback under way completes."""
    import threading  # noqa: PLC0415

    from mppi_guidance_ros.nodes import base  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    done = []

    class Slow(VirtualTargetNode):
        def __init__(self, **kw):
            super().__init__(**kw)
            self.create_timer(0.01, self._slow)

        def _slow(self):
            os.kill(os.getpid(), signal.SIGINT)  # a signal in the middle of a callback...
            time.sleep(0.05)
            self._publish_path()                 # ...which then publishes
            done.append(1)

    assert threading.current_thread() is threading.main_thread()
    rc = base.run_node(Slow, args=["--ros-args", "-r", f"__ns:=/runnode_{os.getpid()}"])
    assert rc == 0 and done


@pytest_colcon
def test_a_process_with_qos_overrides_refuses_to_start_with_exit_code_1(install):
    import subprocess  # noqa: PLC0415

    res = subprocess.run([ros2_run_path(install, "virtual_target"), "--ros-args", "-p",
                          "qos_overrides./odom.subscription.durability:=transient_local"], env=sourced_env(install),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "FATAL" in res.stderr + res.stdout and "qos_overrides./odom.subscription.durability='transient_local': not " \
        "a QoS override this node offers" in res.stderr + res.stdout


def test_npfg_node_tracks_the_target_state_on_an_out_and_back_path():
    """The NPFG node recovers (segment, s) the same way as the MPPI controller (it used the
    point-only lookup too): its state equals the core target's at every pose."""
    from mppi_guidance_ros.nodes.npfg_guidance import NpfgGuidanceNode  # noqa: PLC0415

    path = Path(OUT_AND_BACK)
    truth = VirtualTarget(path, 5.0)
    with RosHarness() as h:
        node = h.add(NpfgGuidanceNode, parameter_overrides=params(look_ahead=5.0))
        node._on_path(make_path(OUT_AND_BACK))
        for k, d in enumerate(np.arange(0.0, path.total_length, 0.5)):
            j = min(int(d // 20.0), 1)
            x, y = path.point(j, d - 20.0 * j)
            x, y = float(x), float(y) + (1.5 if j == 0 else -1.5)
            st = truth.update(x, y)
            node._on_inputs((k + 1) * 10_000_000, (x, y, 0.0 if j == 0 else math.pi), truth.point, (0.0, 0.0))
            assert (node.tracker.state.seg, node.tracker.state.s) == (st.seg, st.s), (d, st)
        assert node.tracker.state.seg == 1 and not node.counters.counts.get("target_relocated")


@pytest_colcon
def test_a_controller_interrupted_while_it_compiles_its_solver_exits_0_at_once(install, tmp_path):
    """A first start compiles the jit kernel before the node subscribes (~10 s); one SIGINT then
    (a user's Ctrl-C) must not wait for the compile: the constructor is interrupted, exit 0."""
    pytest.importorskip("numba")
    env = dict(sourced_env(install), NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))  # empty: it compiles
    log_path = tmp_path / "mppi_controller.log"
    cmd = [ros2_run_path(install, "mppi_controller"), "--ros-args", "-p", "device:=cpu", "-p", "backend:=jit"]
    p, f = start(cmd, env, str(log_path))
    try:
        deadline = time.monotonic() + 60.0
        while "preparing the jit backend" not in log_path.read_text(errors="replace"):
            assert p.poll() is None, log_path.read_text(errors="replace")[-2000:]
            assert time.monotonic() < deadline, "no 'preparing' line"
            time.sleep(0.02)
        time.sleep(0.3)  # well inside the compile
        assert "backend ready" not in log_path.read_text(errors="replace")
        t0 = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)
        rc = p.wait(timeout=8.0)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            stop(p, sig=signal.SIGKILL)
        f.close()
    text = log_path.read_text(errors="replace")
    assert rc == 0 and took < 5.0 and "backend ready" not in text, (rc, took, text[-2000:])
