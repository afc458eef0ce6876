"""The ROS ecosystem around the nodes: the one-process ``guidance_stack`` (from the colcon
install, on the graph, SIGINT, bad input), MCAP recording read back against the run's CSV,
the RViz configuration against what the nodes publish, the end-of-mission behaviours, path
input from volatile and transient-local publishers, the target node without built-in
waypoints, the setpoint outputs, and the log-noise fixes.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from ros_fixtures import (PAPER_MPPI, REPO, VENV, RosHarness, colcon_build, make_odom, make_path, make_point,  # noqa: I001
                          params, ros2_run_path, sourced_env, start, stop)

from geometry_msgs.msg import AccelStamped, QuaternionStamped, TwistStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from std_msgs.msg import Bool, Float64  # noqa: E402

from mppi_guidance_ros.core import load_scenario  # noqa: E402
from mppi_guidance_ros.core.path import VirtualTarget  # noqa: E402
from mppi_guidance_ros.core.pursuit import PursuitGuidance  # noqa: E402
from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.mission_end import loiter_path  # noqa: E402
from mppi_guidance_ros.nodes.outputs import GRAVITY  # noqa: E402
from mppi_guidance_ros.nodes.path_input import PATH_VOLATILE_QOS  # noqa: E402
from mppi_guidance_ros.ros_engine import InProcessStack  # noqa: E402

HAVE_COLCON = os.path.isfile(os.path.join(VENV, "bin", "colcon"))
LINE = [(0.0, 0.0), (50.0, 50.0)]
PY = os.path.join(VENV, "bin", "python")


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


# --------------------------------------------------------------------------- guidance_stack
@pytest.mark.skipif(not HAVE_COLCON, reason="colcon is not installed in this interpreter's venv")
def test_guidance_stack_from_the_install_is_on_the_graph_in_real_time_and_exits_0_on_sigint(tmp_path_factory,
                                                                                             tmp_path):
    install = colcon_build(str(tmp_path_factory.mktemp("eco-install")))
    share = os.path.join(install, "mppi_guidance_ros", "share", "mppi_guidance_ros")
    assert os.path.isfile(os.path.join(share, "config", "rviz", "guidance.rviz"))
    assert os.path.isfile(os.path.join(share, "rosdep", "mppi_guidance_ros.yaml"))
    env = sourced_env(install)
    ns = f"/eco_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    cmd = [ros2_run_path(install, "guidance_stack"), "--scenario", "line_pursuit", "--run", "pursuit",
           "--rate-factor", "2", "--keep-running", "--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]
    proc, log = start(cmd, env, str(tmp_path / "stack.log"))
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    try:
        with RosHarness() as h:
            odoms = h.listen(Odometry, f"{ns}/odom", STREAM_QOS)
            want = {(n, ns) for n in ("uav_simulator", "virtual_target", "pursuit_guidance")}

            def seen():
                if proc.poll() is not None:
                    raise AssertionError(f"guidance_stack exited ({proc.returncode}): "
                                         f"{(tmp_path / 'stack.log').read_text()[-2000:]}")
                return want <= set(h.probe.get_node_names_and_namespaces()) and len(odoms) >= 20

            h.spin_until(seen, timeout=60.0, what="the stack's nodes on the graph and its odometry")
            types = dict(h.probe.get_topic_names_and_types())
            assert types[f"{ns}/odom"] == ["nav_msgs/msg/Odometry"]
            assert types[f"{ns}/path"] == ["nav_msgs/msg/Path"] and f"{ns}/clock" in types
            # real time: sim time advances at most at the rate factor (x2) of the wall clock; a lockstep
            # loop would run many times faster (on a loaded machine it may run slower than x2)
            t0, s0 = time.monotonic(), stamp_ns(odoms[-1].header.stamp)
            h.spin_until(lambda: time.monotonic() - t0 > 1.5, timeout=10.0)
            rate = (stamp_ns(odoms[-1].header.stamp) - s0) / 1e9 / (time.monotonic() - t0)
            assert 0.0 < rate < 2.6, rate
    finally:
        rc = stop(proc)
        log.close()
    text = (tmp_path / "stack.log").read_text()
    assert rc == 0, text[-2000:]
    assert "guidance_stack: line_pursuit / pursuit | realtime x2" in text and "interrupted" in text


@pytest.mark.parametrize("args, text", [
    (["--scenario", "no_such_scenario"], "no_such_scenario"),
    (["--scenario", "line_wind", "--run", "nope"], "nope"),
    (["--rate-factor", "0"], "--rate-factor"),
    (["--rate-factor", "nan"], "--rate-factor"),
    (["--mode", "fast"], "--mode"),
    (["--record", "/no/such/folder/run.mcap"], "--record"),
    (["--scenario", "line_wind", "--ros-args", "-p", "x:="], "guidance_stack: error"),
])
def test_guidance_stack_bad_input_exits_2_with_one_line(args, text):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run([PY, "-m", "mppi_guidance_ros.stack", *args], capture_output=True, text=True, timeout=120,
                       env=env, cwd=REPO)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-1500:])
    assert len(lines) == 1 and text in lines[0] and "Traceback" not in r.stderr, r.stderr


# --------------------------------------------------------------------------- recording
def test_demo_record_writes_mcap_whose_odometry_equals_the_csv(tmp_path, capsys):
    from mppi_guidance_ros.cli import main  # noqa: PLC0415
    from mppi_guidance_ros.recording import read_messages, summary  # noqa: PLC0415

    rec = tmp_path / "run.mcap"
    rc = main(["--scenario", "line_wind", "--runs", "mppi_with_ndo", "--preset", "fast", "--device", "cpu",
               "--engine", "ros", "--output", str(tmp_path / "out"), "--no-plots", "--quiet", "--record", str(rec)])
    assert rc == 0
    info = summary(str(rec))
    want = {"/odom": "nav_msgs/msg/Odometry", "/cmd/lateral_accel": "geometry_msgs/msg/AccelStamped",
            "/wind/true": "geometry_msgs/msg/Vector3Stamped", "/wind/estimate": "geometry_msgs/msg/Vector3Stamped",
            "/virtual_target": "geometry_msgs/msg/PointStamped", "/path": "nav_msgs/msg/Path",
            "/mppi_controller/optimal_path": "nav_msgs/msg/Path", "/clock": "rosgraph_msgs/msg/Clock",
            "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "/guidance/complete": "std_msgs/msg/Bool"}
    for topic, type_ in want.items():
        assert info[topic][0] == type_, (topic, info.get(topic))
    with open(tmp_path / "out" / "mppi_with_ndo.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    n = len(rows)
    assert info["/path"][1] == 1 and info["/guidance/complete"][1] >= 1 and info["/diagnostics"][1] > 0
    assert info["/odom"][1] >= n and info["/cmd/lateral_accel"][1] >= n and info["/wind/estimate"][1] >= n
    assert info["/mppi_controller/optimal_path"][1] > 0
    odom = {}
    for _, msg, _ in read_messages(str(rec), topics=["/odom"]):
        k = round(stamp_ns(msg.header.stamp) / 1e7)  # sim_dt 0.01 s
        q = msg.pose.pose.orientation
        odom[k] = (msg.pose.pose.position.x, msg.pose.pose.position.y, 2.0 * math.atan2(q.z, q.w))
    assert not any(t.endswith("_marker") for t in info)  # derived from odom and wind: not recorded
    for k, row in enumerate(rows):
        x, y, psi = odom[k]
        assert (x, y) == (float(row["x"]), float(row["y"])), k  # bit for bit: 64-bit floats on both sides
        assert math.remainder(psi - float(row["heading"]), 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("log_clock", ["node", "system"])
def test_the_recordings_log_times_are_the_node_clock_or_the_system_clock(h, tmp_path, log_clock):
    """Under sim time with the clock at 0 a recording's log times are the run's own time (0); with the system clock
    (the in-process stack's real-time runs) they are the date it was recorded."""
    import time  # noqa: PLC0415

    from std_msgs.msg import String  # noqa: PLC0415

    from mppi_guidance_ros.recording import McapRecorder, read_messages  # noqa: PLC0415

    path = str(tmp_path / "r.mcap")
    rec = h.add(McapRecorder, path=path, topics={f"{h.ns}/x": String}, discover=False, log_clock=log_clock,
                parameter_overrides=params(use_sim_time=True))
    pub = h.probe.create_publisher(String, "x", 10)
    h.spin_until(lambda: pub.get_subscription_count() > 0, what="the recorder's subscription")
    t0 = time.time_ns()
    pub.publish(String(data="a"))
    h.spin_until(lambda: rec.counts.get(f"{h.ns}/x"), what="the message recorded")
    rec.file.close()
    (_, _, log_ns), = list(read_messages(path))
    if log_clock == "node":
        assert log_ns == 0
    else:
        assert t0 - 1_000_000_000 < log_ns < time.time_ns() + 1_000_000_000


def test_wind_marker_arrow_starts_at_the_vehicle_along_the_wind(h):
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from visualization_msgs.msg import Marker  # noqa: PLC0415

    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415

    sim = h.add(UavSimulatorNode, parameter_overrides=params(**{"wind.model": "constant", "wind.x": -3.0,
                                                                "wind.y": 1.5, "initial.x": 2.0, "initial.y": 7.0}))
    odoms = h.listen(Odometry, "odom", STREAM_QOS)
    marks = h.listen(Marker, "wind/true_marker")
    h.spin_until(lambda: marks and odoms, timeout=10.0, what="state and marker")
    m = marks[0]
    (ax, ay), (bx, by) = [(p.x, p.y) for p in m.points]
    assert m.type == Marker.ARROW and m.header.frame_id == "map" and (ax, ay) == (2.0, 7.0)
    assert (bx - ax, by - ay) == pytest.approx((-3.0, 1.5), abs=1e-12)  # 1 m per m/s
    assert m.header.stamp == odoms[0].header.stamp and sim.wind_arrow.pub.get_subscription_count() == 1


def test_record_refused_without_the_ros_engine_or_folder(tmp_path, capsys):
    from mppi_guidance_ros.cli import main  # noqa: PLC0415

    assert main(["--scenario", "line_wind", "--engine", "core", "--record", str(tmp_path / "a.mcap")]) == 2
    assert "--record: needs --engine ros" in capsys.readouterr().err
    assert main(["--scenario", "line_wind", "--record", "/no/such/dir/a.mcap"]) == 2
    assert "--record" in capsys.readouterr().err


# --------------------------------------------------------------------------- RViz
RVIZ_TYPES = {"rviz_default_plugins/Path": "nav_msgs/msg/Path",
              "rviz_default_plugins/Odometry": "nav_msgs/msg/Odometry",
              "rviz_default_plugins/PointStamped": "geometry_msgs/msg/PointStamped",
              "rviz_default_plugins/MarkerArray": "visualization_msgs/msg/MarkerArray",
              "rviz_default_plugins/Marker": "visualization_msgs/msg/Marker"}


def test_rviz_config_names_only_topics_and_types_the_stack_publishes():
    with open(os.path.join(REPO, "config", "rviz", "guidance.rviz"), encoding="utf-8") as fh:
        cfg = yaml.safe_load(fh)
    vm = cfg["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == "map"
    shown = {}
    for d in vm["Displays"]:
        if "Topic" in d:
            shown[d["Topic"]["Value"]] = (RVIZ_TYPES[d["Class"]], d["Topic"].get("Durability Policy"))
    assert {"/path", "/odom", "/virtual_target", "/mppi_controller/optimal_path",
            "/mppi_controller/candidate_trajectories", "/wind/true_marker", "/wind/estimate_marker"} <= set(shown)
    assert shown["/path"][1] == "Transient Local"  # the path is latched
    scn = load_scenario("line_wind", preset="fast")
    ns = f"/rv{os.getpid()}"
    with InProcessStack(scn, scn.run("mppi_with_ndo"), namespace=ns, isolate=False, executor="single") as st:
        node = st.recorder

        def published():
            have = {}
            for name in shown:
                infos = node.get_publishers_info_by_topic(ns + name)
                have[name] = {i.topic_type for i in infos}
            return all(have[n] == {t} for n, (t, _) in shown.items())

        st.spin_until(published, timeout=20.0)
        assert published(), {n: {i.topic_type for i in node.get_publishers_info_by_topic(ns + n)} for n in shown}


# --------------------------------------------------------------------------- end of mission
class PursuitRig:
    """A pursuit controller with the path delivered, probe publishers for its inputs."""

    def __init__(self, h, **over):
        from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: PLC0415

        self.node = h.add(PursuitGuidanceNode, parameter_overrides=params(**over))
        self.cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        self.po = h.probe.create_publisher(make_odom(0, 0, 0, 0).__class__, "odom", STREAM_QOS)
        self.pt = h.probe.create_publisher(make_point(0, 0, 0).__class__, "virtual_target", STREAM_QOS)
        self.pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
        self.pc = h.probe.create_publisher(Bool, "guidance/complete", LATCHED_QOS)
        self.pp.publish(make_path(LINE))
        h.spin_until(lambda: self.node.path is not None and self.po.get_subscription_count(), what="path, graph")


@pytest.mark.parametrize("mode", ["loiter", "zero", "stop"])
def test_each_on_complete_mode_of_the_pursuit_controller(h, mode):
    rig = PursuitRig(h, on_complete=mode, loiter_radius=12.0)
    node = rig.node
    rig.po.publish(make_odom(0, 40.0, 40.0, 0.5))
    rig.pt.publish(make_point(0, 44.0, 44.0))
    h.spin_until(lambda: len(rig.cmds) == 1, what="the mission's command")
    rig.pc.publish(Bool(data=True))
    h.spin_until(lambda: node.mission_end.active, what="end of mission")
    pose = (48.0, 49.0, 0.7)
    rig.po.publish(make_odom(10_000_000, *pose))   # no target comes any more
    if mode == "stop":
        h.spin_until(lambda: node.mission_end.poses == 1, what="the pose seen after completion")
        h.spin_for(0.05)
        assert len(rig.cmds) == 1
        node.set_parameters([__import__("rclpy").parameter.Parameter("on_complete", value="zero")])
        rig.po.publish(make_odom(20_000_000, *pose))
        h.spin_until(lambda: len(rig.cmds) == 2, what="the command after switching to zero")
        assert stamp_ns(rig.cmds[1].header.stamp) == 20_000_000  # none for the pose while 'stop'
        return
    h.spin_until(lambda: len(rig.cmds) == 2, what="the end-of-mission command")
    c = rig.cmds[1]
    assert stamp_ns(c.header.stamp) == 10_000_000 and c.header.frame_id == "base_link"
    if mode == "zero":
        assert c.accel.linear.y == 0.0
        return
    # loiter: the same pursuit law, chasing a virtual target on the 12 m circle around (50, 50)
    vt = VirtualTarget(loiter_path((50.0, 50.0), 12.0, pose[2]), 5.0)
    vt.update(pose[0], pose[1])
    want = PursuitGuidance(2.0, 10.0, 5.0, 30.0).command(*pose, *vt.point)
    assert c.accel.linear.y == pytest.approx(want, rel=1e-12) and want != 0.0
    rig.pc.publish(Bool(data=False))  # a new mission: the behaviour ends
    h.spin_until(lambda: not node.mission_end.active, what="mission end off")


def test_mppi_loiters_on_the_circle_around_the_last_waypoint_in_a_closed_loop():
    """Lockstep, simulator flying on after completion: MPPI (fast preset) on the loiter circle."""
    scn = load_scenario("line_pursuit", preset="fast")
    radius = 8.0
    # a short mission (20 m east, straight ahead of the start) so that the loiter starts after ~1.5 s
    extra = {"uav_simulator": {"stop_on_complete": False, "duration": 0.0},
             "virtual_target": {"waypoints": [0.0, 0.0, 20.0, 0.0]},
             "mppi_controller": {"loiter_radius": radius, "on_complete": "loiter"}}
    with InProcessStack(scn, scn.run("mppi_lambda_1000"), executor="single", extra_parameters=extra) as st:
        sim = st.nodes["uav_simulator"].sim
        st.spin_until(lambda: st.nodes["virtual_target"].complete, timeout=120.0)
        t_done = sim.t
        st.spin_until(lambda: sim.t >= t_done + 3.0, timeout=120.0)   # fly out onto the circle
        d, ang = [], []

        def sample():
            d.append(math.hypot(sim.state[0] - 20.0, sim.state[1]))
            ang.append(math.atan2(sim.state[1], sim.state[0] - 20.0))
            return sim.t >= t_done + 8.0

        st.spin_until(sample, timeout=120.0, poll=0.005)
        assert st.nodes["mppi_controller"].mission_end.commands > 100
        assert st.nodes["mppi_controller"].mission_end.center == (20.0, 0.0)
    d = np.array(d)
    turned = np.unwrap(np.array(ang))
    print(f"loiter: distance to the last waypoint {d.min():.2f}..{d.max():.2f} m (radius {radius} m), "
          f"turned {turned[-1] - turned[0]:.2f} rad CCW in 5 s")
    assert 0.95 * radius < d.min() and d.max() < 1.05 * radius
    assert turned[-1] - turned[0] > 0.6 * 5.0 * 10.0 / radius  # counter-clockwise, about V/R rad/s
    assert np.all(np.diff(turned) > -1e-3)


# --------------------------------------------------------------------------- path input
def test_volatile_and_transient_local_path_publishers_are_both_accepted(h, capfd):
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    fast = params(**PAPER_MPPI, samples=64, horizon=10, control_dt=0.05, warmup_iterations=1, device="cpu")
    ctrl = h.add(MppiControllerNode, parameter_overrides=fast)
    vol = h.probe.create_publisher(PathMsg, "path", PATH_VOLATILE_QOS)  # rclpy's default durability
    h.spin_until(lambda: vol.get_subscription_count() >= 1, what="graph")
    vol.publish(make_path(LINE))
    h.spin_until(lambda: ctrl.path is not None, what="the path from a volatile publisher")
    assert ctrl.path.waypoints.tolist() == [list(p) for p in LINE]
    # a latched publisher that published before the next controller existed: the late joiner gets it
    lat = h.probe.create_publisher(PathMsg, "other/path", LATCHED_QOS)
    lat.publish(make_path([(0.0, 0.0), (30.0, 0.0), (30.0, 30.0)]))
    late = h.add(MppiControllerNode, node_name="late", parameter_overrides=fast,
                 cli_args=["--ros-args", "-r", "path:=other/path"])
    h.spin_until(lambda: late.path is not None, what="the latched path for a late joiner")
    assert len(late.path.waypoints) == 3
    h.spin_for(0.3)
    assert late.path_input.duplicates <= 1  # a live latched message reaches both subscriptions: taken once
    ctrl._check_qos()
    late._check_qos()
    assert not ctrl.counters.counts.get("qos_incompatible") and not late.counters.counts.get("qos_incompatible")
    err = capfd.readouterr().err
    assert err.count("path: new path accepted: 2 waypoints, 70.7 m") == 1, err
    assert "new path accepted: 3 waypoints" in err


def test_target_node_without_waypoints_waits_for_waypoints_in_then_flies_it(h, capfd):
    from geometry_msgs.msg import PointStamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    vt = h.add(VirtualTargetNode)
    assert vt.params["waypoints"] == [] and vt.target is None
    paths = h.listen(PathMsg, "path", LATCHED_QOS)
    targets = h.listen(PointStamped, "virtual_target", STREAM_QOS)
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    wp = h.probe.create_publisher(PathMsg, "waypoints_in", PATH_VOLATILE_QOS)  # a volatile mission publisher
    h.spin_until(lambda: po.get_subscription_count() and wp.get_subscription_count(), what="graph")
    po.publish(make_odom(0, 0.0, 0.0, 0.0))
    h.spin_until(lambda: vt.counters.counts.get("waiting_for_path"), what="the pose seen")
    assert not paths and not targets and vt.health()[1].startswith("no path yet")
    wp.publish(make_path(LINE))
    h.spin_until(lambda: paths and vt.target is not None, what="the mission path republished on path")
    po.publish(make_odom(10_000_000, 0.1, 0.0, 0.0))
    h.spin_until(lambda: targets, what="a target")
    assert len(paths[-1].poses) == 2
    err = capfd.readouterr().err
    assert err.count("waiting for waypoints_in") == 1 and "waypoints_in: new path accepted: 2 waypoints" in err


# --------------------------------------------------------------------------- setpoints, log noise
def test_setpoint_outputs_bank_angle_yaw_rate_and_roll(h):
    rig = PursuitRig(h, publish_setpoints=True)
    rates = h.listen(TwistStamped, "cmd/yaw_rate", STREAM_QOS)
    banks = h.listen(Float64, "cmd/bank_angle", STREAM_QOS)
    rolls = h.listen(QuaternionStamped, "cmd/roll_setpoint", STREAM_QOS)
    h.spin_until(lambda: rig.node.setpoints.rate_pub.get_subscription_count(), what="graph")
    yaw = 0.3
    rig.po.publish(make_odom(30_000_000, 10.0, 5.0, yaw))
    rig.pt.publish(make_point(30_000_000, 14.0, 10.0))
    h.spin_until(lambda: rig.cmds and rates and banks and rolls, what="command and setpoints")
    a = rig.cmds[0].accel.linear.y
    assert a > 1.0  # a left turn
    assert rates[0].twist.angular.z == pytest.approx(a / 10.0, rel=1e-12)
    assert stamp_ns(rates[0].header.stamp) == 30_000_000 and rates[0].header.frame_id == "base_link"
    assert banks[0].data == pytest.approx(math.atan(a / GRAVITY), rel=1e-12) and banks[0].data > 0
    q = rolls[0].quaternion
    roll = math.atan2(2 * (q.w * q.x + q.y * q.z), 1 - 2 * (q.x * q.x + q.y * q.y))
    yaw_q = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    assert roll == pytest.approx(-math.atan(a / GRAVITY), abs=1e-12)  # REP 103: a left bank is a negative roll
    assert yaw_q == pytest.approx(yaw, abs=1e-12) and rolls[0].header.frame_id == "map"


def test_device_choice_logged_once_and_the_simulator_waits_quietly(h, capfd):
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415

    ctrl = h.add(MppiControllerNode, parameter_overrides=params(**PAPER_MPPI, samples=64, horizon=10, device="auto"))
    sim = h.add(UavSimulatorNode, parameter_overrides=params(command_timeout=0.01))
    h.spin_until(lambda: sim.counters.counts.get("waiting_for_first_command", 0) >= 5, timeout=20.0,
                 what="the simulator waiting for its first command")
    err = capfd.readouterr().err
    note = ctrl.device_note
    assert note and err.count(note) == 1, err  # once: WARN when auto fell back to the CPU, else INFO
    if not cuda_status()[0]:
        assert f"[WARN]" in next(ln for ln in err.splitlines() if note in ln)
    waiting = [ln for ln in err.splitlines() if "yet: republishing the state" in ln]
    assert len(waiting) == 1 and waiting[0].startswith("[INFO]"), waiting


def test_coupled_parameters_half_applied_by_set_parameters_but_not_by_set_parameters_atomically(h):
    """What docs/NODES.md says about `ros2 param load` (the set_parameters service) in Jazzy."""
    from rcl_interfaces.srv import SetParameters, SetParametersAtomically  # noqa: PLC0415
    from rclpy.parameter import Parameter  # noqa: PLC0415

    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    zero = {f"cost__{k}": 0.0 for k in ("path_distance", "target_distance", "heading_error", "progress", "cost_to_go")}
    ctrl = h.add(MppiControllerNode, parameter_overrides=params(**PAPER_MPPI, **zero, samples=64, horizon=10,
                                                                device="cpu"))
    name = ctrl.get_fully_qualified_name()
    coupled = [Parameter("cost.type", value="weights").to_parameter_msg(),
               Parameter("cost.path_distance", value=1.0).to_parameter_msg()]

    def call(srv, service):
        cli = h.probe.create_client(srv, f"{name}/{service}")
        h.spin_until(cli.service_is_ready, timeout=10.0, what=service)
        fut = cli.call_async(srv.Request(parameters=coupled))
        h.spin_until(fut.done, timeout=10.0, what=f"{service} response")
        return fut.result()

    res = call(SetParameters, "set_parameters")   # one request, applied one parameter at a time
    assert [r.successful for r in res.results] == [False, True]
    assert "cost" in res.results[0].reason
    assert ctrl.params["cost.type"] == "pursuit" and ctrl.params["cost.path_distance"] == 1.0  # half-applied
    ctrl.set_parameters([Parameter("cost.path_distance", value=0.0)])
    res = call(SetParametersAtomically, "set_parameters_atomically")
    assert res.result.successful, res.result.reason
    assert ctrl.params["cost.type"] == "weights" and ctrl.params["cost.path_distance"] == 1.0


def test_the_same_path_republished_later_restarts_the_mission_once(h):
    """A latched message reaches both path subscriptions (taken once, however late the second copy is taken: here
    3 s of steady time after the first, as behind a first CUDA launch that held the executor); the same path
    published again (a mission restart) is a new message, taken at once."""
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    from mppi_guidance_ros.nodes import path_input  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    vt = h.add(VirtualTargetNode)
    restarts, late = [], [0.0]
    orig = vt._restart
    real = path_input.time.monotonic
    path_input.time = type("T", (), {"monotonic": staticmethod(lambda: real() + late[0])})   # (this module only)
    try:
        def restart():
            restarts.append(1)
            late[0] += 3.0 * path_input.DUPLICATE_WINDOW   # the twin, if any, comes 3 s later
            orig()
        vt._restart = restart
        wp = h.probe.create_publisher(PathMsg, "waypoints_in", LATCHED_QOS)
        po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        h.spin_until(lambda: wp.get_subscription_count() >= 2, what="both path subscriptions")
        msg = make_path(LINE)
        wp.publish(msg)
        h.spin_until(lambda: vt.path_input.duplicates == 1, what="the twin copy dropped")
        assert len(restarts) == 1
        wp.publish(msg)   # the same path published again, at once
        h.spin_until(lambda: len(restarts) == 2 and vt.path_input.duplicates == 2, what="the restart")
        h.spin_for(0.2)
        assert len(restarts) == 2
        assert po.get_subscription_count() >= 1
    finally:
        path_input.time = __import__("time")


def test_record_paths_one_file_per_run():
    from mppi_guidance_ros.ros_engine import record_paths  # noqa: PLC0415

    assert record_paths("out/run.mcap", ["a"]) == {"a": "out/run.mcap"}
    assert record_paths("out/run.mcap", ["a", "b"]) == {"a": "out/run_a.mcap", "b": "out/run_b.mcap"}
    assert record_paths("run", ["a"], "line wind/x") == {"a": "run_line_wind_x_a.mcap"}


def test_loiter_target_circle_makes_a_pursuer_fly_the_requested_radius():
    """Core check of the loiter geometry (no ROS): pursuit guidance (eq. 9) converges onto the target's
    circle itself (so its target circle is loiter_radius), while the chord-tangent circle
    target_circle_radius (right for MPPI, see the closed-loop test) would make it fly wide."""
    from mppi_guidance_ros.core.simulator import Simulator  # noqa: PLC0415
    from mppi_guidance_ros.core.wind import wind_from_config  # noqa: PLC0415
    from mppi_guidance_ros.nodes.mission_end import LOITER_POINTS, target_circle_radius  # noqa: PLC0415

    from mppi_guidance_ros.core.path import TargetState  # noqa: PLC0415

    radius, la, v = 15.0, 5.0, 10.0
    sim = Simulator(v, 0.01, (0.0, 0.0, 0.0), wind_from_config({"model": "none"}), 30.0)
    vt = VirtualTarget(loiter_path((0.0, 0.0), radius, 0.0), la)
    guide = PursuitGuidance(2.0, v, la, 30.0)
    d = []
    for k in range(4000):
        x, y, psi = (float(s) for s in sim.state[:3])
        st = vt.update(x, y)
        if st.seg >= LOITER_POINTS:
            vt.state = TargetState(st.seg - LOITER_POINTS, st.s)
        sim.step(sim.saturate(guide.command(x, y, psi, *vt.point)))
        if k >= 2000:
            d.append(math.hypot(x, y))
    assert abs(np.mean(d) - radius) < 0.02 * radius and np.ptp(d) < 0.05 * radius, (np.mean(d), np.ptp(d))
    # with MPPI's chord correction the pursuer would fly wide
    vt = VirtualTarget(loiter_path((0.0, 0.0), target_circle_radius(radius, la), 0.0), la)
    sim = Simulator(v, 0.01, (0.0, 0.0, 0.0), wind_from_config({"model": "none"}), 30.0)
    d2 = []
    for k in range(4000):
        x, y, psi = (float(s) for s in sim.state[:3])
        st = vt.update(x, y)
        if st.seg >= LOITER_POINTS:
            vt.state = TargetState(st.seg - LOITER_POINTS, st.s)
        sim.step(sim.saturate(guide.command(x, y, psi, *vt.point)))
        if k >= 2000:
            d2.append(math.hypot(x, y))
    print(f"pursuit loiter: {np.mean(d):.2f} m flown for {radius} m asked; {np.mean(d2):.2f} m with the chord "
          "correction")
    assert abs(np.mean(d) - radius) < abs(np.mean(d2) - radius)


def test_guidance_stack_exits_0_on_sigterm_mid_run(tmp_path):
    import signal  # noqa: PLC0415

    env = dict(os.environ, PYTHONWARNINGS="ignore", PYTHONUNBUFFERED="1")
    ns = f"/term_{os.getpid()}"
    proc, log = start([PY, "-m", "mppi_guidance_ros.stack", "--scenario", "line_wind", "--mode", "lockstep",
                       "--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"], env, str(tmp_path / "s.log"))
    try:
        deadline = time.monotonic() + 60.0
        while "guidance_stack: publishing" not in (tmp_path / "s.log").read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, (tmp_path / "s.log").read_text()[-2000:]
            time.sleep(0.05)
        time.sleep(0.3)  # flying
    finally:
        rc = stop(proc, sig=signal.SIGTERM)
        log.close()
    text = (tmp_path / "s.log").read_text()
    assert rc == 0 and "guidance_stack: interrupted" in text, text[-2000:]


def test_target_node_without_a_path_survives_a_time_base_reset(h):
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    vt = h.add(VirtualTargetNode)
    vt.on_time_base_reset()  # e.g. a restarted simulator's /clock before any mission arrived
    assert vt.target is None and vt.health()[1].startswith("no path yet")
