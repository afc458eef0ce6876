#!/usr/bin/env python3
"""How many processes on one host discover one another under the environment's discovery settings.

Starts ``--processes`` N processes one after the other (``--gap`` s apart), each one rclpy node that publishes one
latched message on ``/discovery_limit/t<i>`` and subscribes to every other process's topic. Until a common deadline
each spins and notes whose message it received; then it reports, and this script prints the pairs that never met,
by start index. Under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` with Fast DDS (the ROS 2 Jazzy default), measured on
this package's 2-core CPU (2026-12-25, ``python benchmarks/discovery_limit.py --processes 40``): the first 32
processes received every message; each of the processes started 33rd to 40th received those of the first 32 and
none of the other seven. A fleet node started after 32 vehicle processes therefore never hears the vehicles started
after the 32nd: start the nodes that must reach every vehicle (fleet controllers, recorders) first, run several
vehicles' nodes in one process, or keep to 32 processes per host and domain (docs/NODES.md, "Fleet").

    python3 benchmarks/discovery_limit.py --processes 40 [--wait 20] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

TOPIC = "/discovery_limit/t{}"


def child(i: int, n: int, deadline: float) -> int:
    import rclpy  # noqa: PLC0415
    from rclpy.node import Node  # noqa: PLC0415
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415
    from std_msgs.msg import String  # noqa: PLC0415

    rclpy.init()
    node = Node(f"discovery_limit_{i}")
    qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(String, TOPIC.format(i), qos)
    msg = String()
    msg.data = str(i)
    pub.publish(msg)
    got = set()
    subs = [node.create_subscription(String, TOPIC.format(j), lambda m: got.add(int(m.data)), qos) for j in range(n)]
    while time.time() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({"i": i, "received": sorted(got)}), flush=True)
    del subs
    node.destroy_node()
    rclpy.shutdown()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--processes", type=int, default=40)
    ap.add_argument("--gap", type=float, default=0.3, help="[s] between two starts")
    ap.add_argument("--wait", type=float, default=20.0, help="[s] after the last start until every process reports")
    ap.add_argument("--json")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child(int(a.child[0]), int(a.child[1]), float(a.child[2]))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    n = a.processes
    deadline = time.time() + n * a.gap + a.wait
    procs = []
    for i in range(n):
        procs.append(subprocess.Popen([sys.executable, os.path.abspath(__file__), "--child", str(i), str(n),
                                       repr(deadline)], stdout=subprocess.PIPE, text=True))
        time.sleep(a.gap)
    rows = {}
    for i, p in enumerate(procs):
        out, _ = p.communicate(timeout=a.wait + n * a.gap + 60.0)
        for line in out.splitlines():
            if line.startswith("{"):
                rows[i] = set(json.loads(line)["received"])
    missing = {i: sorted(set(range(n)) - rows.get(i, set())) for i in range(n)}
    complete = [i for i in range(n) if not missing[i]]
    print(f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}, "
          f"RMW_IMPLEMENTATION={os.environ.get('RMW_IMPLEMENTATION', '(default)')}: {n} processes, "
          f"{len(complete)} received every message")
    for i in range(n):
        if missing[i]:
            print(f"  started {i + 1}: never received from those started {', '.join(str(j + 1) for j in missing[i])}")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump({"argv": sys.argv[1:], "env": {k: os.environ.get(k) for k in (
                "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "ROS_DOMAIN_ID")},
                "missing": {str(i + 1): [j + 1 for j in m] for i, m in missing.items()}}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
