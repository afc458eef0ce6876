"""Real-time start-up as a user flies it: every node its own process from a colcon install with the shipped params
files (the simulation set: use_sim_time, the simulator's /clock), ``uav_simulator mode:=realtime``, the nodes
started in a given order with a pause between them; a watcher records the vehicle's poses and scores the flight
(completion, max cross-track error, the time from the simulator's start to the first command received, the stamp time
from the first pose to the first pose that flies a command, and how far the vehicle flew before that pose).

    .venv/bin/python benchmarks/start_orders.py [--install DIR] [--orders sim_first,sim_last] [--repeats 3]
        [--gap 2.0] [--controller-args "-p device:=cpu ..."] [--sim-args "-p realtime_start:=at_once"]

``sim_first``: the simulator, then the target, the NDO and the controller ``--gap`` s apart (the controller last:
its first start compiles the solver); ``sim_last``: the others first, the simulator last; ``random``: a random order
of the four each flight (``--seed``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shlex
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(REPO, "test"))  # the suite's colcon / process helpers
try:
    import mppi_guidance_ros  # noqa: F401 - the installed package (the watcher's path and QoS)
except ImportError:
    sys.path.insert(1, REPO)   # (the nodes run from the install; the watcher may read the source tree)

from ros_fixtures import colcon_build, ros2_run_path, sourced_env, start, stop  # noqa: E402

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import AccelStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from mppi_guidance_ros.core.path import Path  # noqa: E402
from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, RECORD_QOS  # noqa: E402

NS = "/uav1"
ORDERS = {"sim_first": ("uav_simulator", "virtual_target", "ndo_estimator", "mppi_controller"),
          "sim_last": ("virtual_target", "ndo_estimator", "mppi_controller", "uav_simulator")}
TRAPEZOID = [[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]]   # config/virtual_target.yaml's path


def _xte(path: Path, xs, ys) -> float:
    """The largest distance to the path polyline of the poses (a start on the path: no acquisition phase)."""
    best = 0.0
    for x, y in zip(xs, ys):
        d = math.inf
        for a, dv, L in zip(path.start, path.direction, path.length):
            s = min(max((x - a[0]) * dv[0] + (y - a[1]) * dv[1], 0.0), L)
            d = min(d, math.hypot(x - a[0] - s * dv[0], y - a[1] - s * dv[1]))
        best = max(best, d)
    return best


def fly(install: str, order, gap: float, ctrl_args: list, sim_args: list, timeout: float, logs: str) -> dict:
    """One flight; ``order``: a name of :data:`ORDERS` or a tuple of the four node names."""
    names = ORDERS[order] if isinstance(order, str) else tuple(order)
    label = order if isinstance(order, str) else ",".join(n.split("_")[0] for n in names)
    env = sourced_env(install)
    cfg = os.path.join(install, "mppi_guidance_ros", "share", "mppi_guidance_ros", "config")
    rclpy.init()
    node = Node("start_order_watcher")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    poses, cmds, done = [], [], []
    node.create_subscription(Odometry, f"{NS}/odom", lambda m: poses.append(
        (time.monotonic(), m.pose.pose.position.x, m.pose.pose.position.y,
         m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.twist.twist.angular.z)), RECORD_QOS)
    node.create_subscription(AccelStamped, f"{NS}/cmd/lateral_accel", lambda m: cmds.append(time.monotonic()),
                             RECORD_QOS)
    node.create_subscription(Bool, f"{NS}/guidance/complete", lambda m: m.data and done.append(time.monotonic()),
                             LATCHED_QOS)
    procs = []
    t_sim = None
    try:
        for i, name in enumerate(names):
            extra = (["-p", "mode:=realtime"] + sim_args) if name == "uav_simulator" else (
                ctrl_args if name == "mppi_controller" else [])
            cmd = [ros2_run_path(install, name), "--ros-args", "--params-file", os.path.join(cfg, f"{name}.yaml"),
                   "-r", f"__ns:={NS}"] + extra
            procs.append(start(cmd, env, os.path.join(logs, f"{label.replace(',', '-')}_{name}.log")))
            if name == "uav_simulator":
                t_sim = time.monotonic()
            if i < 3:
                end = time.monotonic() + gap
                while time.monotonic() < end:
                    ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + timeout
        while not done and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        for p, log in reversed(procs):
            stop(p)
            log.close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    first_cmd = cmds[0] if cmds else None
    # the simulator's own record: the first pose that flies a command (its twist: the applied acceleration over the
    # airspeed) and its stamp against the first pose's; a command received here can come later than it is flown
    flying = next((k for k, p in enumerate(poses) if abs(p[4]) > 1e-9), None)
    before = poses[:flying] if flying is not None else poses
    moved = max((math.hypot(p[1] - poses[0][1], p[2] - poses[0][2]) for p in before), default=0.0) if poses else 0.0
    xs, ys = [p[1] for p in poses], [p[2] for p in poses]
    return {"order": label, "completed": bool(done), "flight_s": (done[0] - (first_cmd or done[0])) if done else None,
            "max_xte_m": _xte(Path(np.array(TRAPEZOID)), xs, ys) if poses else None,
            "first_command_after_sim_start_s": (first_cmd - t_sim) if first_cmd and t_sim else None,
            "first_flown_command_after_first_pose_s": (poses[flying][3] - poses[0][3]) if flying is not None else None,
            "moved_before_first_command_m": moved, "poses": len(poses)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--install", help="a colcon install of this package (default: build one in a temp folder)")
    ap.add_argument("--orders", default="sim_first,sim_last", help="comma-separated: sim_first, sim_last, random")
    ap.add_argument("--seed", type=int, default=0, help="the random orders' seed")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--gap", type=float, default=2.0, help="seconds between starting two nodes")
    ap.add_argument("--controller-args", default="-p device:=cpu")
    ap.add_argument("--sim-args", default="")
    ap.add_argument("--timeout", type=float, default=60.0, help="the flight's longest wall time")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="start_orders_")
    install = a.install or colcon_build(tmp)
    rows = []
    rng = random.Random(a.seed)
    for r in range(a.repeats):
        for order in a.orders.split(","):
            if order == "random":
                order = tuple(rng.sample(ORDERS["sim_first"], 4))
            elif order not in ORDERS:
                ap.error(f"--orders: unknown order {order!r} (expected sim_first, sim_last or random)")
            row = fly(install, order, a.gap, shlex.split(a.controller_args), shlex.split(a.sim_args), a.timeout, tmp)
            row["repeat"] = r
            rows.append(row)
            print(json.dumps(row), flush=True)
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump({"argv": sys.argv[1:], "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
