"""Lost odometry as an integrator meets it: ``virtual_target`` and ``pursuit_guidance`` as processes from a colcon
install with the shipped params files, driven by this process as a 50 Hz autopilot that publishes wall-clock-stamped
odometry and no ``/clock``; after 6 s the odometry stops. Prints how long after the loss the first zero command and
the first /diagnostics ERROR came, and the controller's diagnostics before the loss.

    .venv/bin/python benchmarks/odom_loss.py [--install DIR] [--start nodes_first|autopilot_first] [--vehicle]

``--vehicle``: ``config/vehicle.yaml`` after each node's file (``use_sim_time: false``); without it the shipped
simulation set (``use_sim_time: true``) with no ``/clock``, which the nodes report (WARN, then ERROR).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from bench_realtime import install_base  # noqa: E402  (also puts the suite's process helpers on the path)
from ros_fixtures import make_odom, ros2_run_path, sourced_env, start, stop  # noqa: E402

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import AccelStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

from mppi_guidance_ros.nodes.conventions import STREAM_QOS  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--install", help="a colcon install base (default: build one, symlinked)")
    ap.add_argument("--start", choices=("nodes_first", "autopilot_first"), default="nodes_first")
    ap.add_argument("--vehicle", action="store_true", help="add config/vehicle.yaml (use_sim_time false)")
    a = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    install = install_base(a.install)
    env = sourced_env(install)
    share = os.path.join(install, "mppi_guidance_ros", "share", "mppi_guidance_ros", "config")
    ns = f"/odom_loss_{os.getpid()}"
    tmp = tempfile.mkdtemp(prefix="odom_loss_")
    procs = []

    def launch():
        for exe in ("virtual_target", "pursuit_guidance"):
            cmd = [ros2_run_path(install, exe), "--ros-args", "--params-file", os.path.join(share, f"{exe}.yaml")]
            if a.vehicle:
                cmd += ["--params-file", os.path.join(share, "vehicle.yaml")]
            cmd += ["-r", f"__ns:={ns}", "-r", f"/diagnostics:={ns}/diagnostics"]
            procs.append(start(cmd, env, os.path.join(tmp, f"{exe}.log"))[0])

    rclpy.init()
    node = Node("autopilot", namespace=ns)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    cmds, diags = [], []
    node.create_subscription(AccelStamped, "cmd/lateral_accel",
                             lambda m: cmds.append((time.monotonic(), m.accel.linear.y)), STREAM_QOS)
    node.create_subscription(DiagnosticArray, f"{ns}/diagnostics", lambda arr: diags.extend(
        (time.monotonic(), s.name, s.level[0] if isinstance(s.level, bytes) else int(s.level), s.message)
        for s in arr.status if s.name.endswith("pursuit_guidance")), 100)
    pub = node.create_publisher(Odometry, "odom", STREAM_QOS)
    try:
        if a.start == "nodes_first":
            launch()
            time.sleep(2.0)
        t0, k = time.monotonic(), 0
        while time.monotonic() - t0 < 6.0:
            if a.start == "autopilot_first" and not procs and time.monotonic() - t0 > 1.0:
                launch()
            pub.publish(make_odom(time.time_ns(), 0.2 * k, 0.0, 0.0))
            k += 1
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.005)
        lost = time.monotonic()
        while time.monotonic() - lost < 1.5:
            ex.spin_once(timeout_sec=0.005)
    finally:
        for p in procs:
            stop(p)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    zero = next((t - lost for t, acc in cmds if t > lost and acc == 0.0), None)
    error = next((t - lost for t, _, lv, _ in diags if t > lost and lv == 2), None)
    before = [(round(t - t0, 2), lv, msg) for t, _, lv, msg in diags if t < lost]
    print(f"start {a.start}, {'vehicle.yaml' if a.vehicle else 'simulation set, no /clock'}: "
          f"{sum(1 for t, _ in cmds if t < lost)} commands before the loss; after it the first zero command at "
          f"{zero if zero is None else round(zero, 3)} s, ERROR at {error if error is None else round(error, 3)} s")
    for row in before[-2:]:
        print("  before the loss:", row)
    return 0 if zero is not None and error is not None else 1


if __name__ == "__main__":
    sys.exit(main())
