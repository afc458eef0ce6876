#!/usr/bin/env python3
"""What one wake-up of rclpy's SingleThreadedExecutor costs against the number of subscriptions of its node.

A node with a 1-ms timer (the real-time fleet's poll, nodes/fleet_realtime.py) and S idle subscriptions (no
publisher: they never fire) is spun with ``spin_once`` for ``--seconds``; reported per S: wake-ups per second, the
process's CPU share and its CPU time per wake-up. Each wake-up rebuilds the wait set over every entity of the node,
so the time grows with S; this is why a real-time fleet drains its vehicles' subscriptions (nodes/fleet_inputs.py)
instead of registering them with the executor (docs/PERFORMANCE.md, "Fleet in real time: the host path").

    python3 benchmarks/executor_wake.py --subscriptions 0,8,32,128 --seconds 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def measure(n_subs: int, seconds: float) -> dict:
    import rclpy  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    from std_msgs.msg import Bool  # noqa: PLC0415

    node = rclpy.create_node(f"executor_wake_{n_subs}")
    subs = [node.create_subscription(Bool, f"executor_wake/idle_{i}", lambda m: None, 1) for i in range(n_subs)]
    fired = [0]

    def tick():
        fired[0] += 1

    node.create_timer(0.001, tick)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        c0, w0 = time.process_time(), time.monotonic()
        while time.monotonic() - w0 < seconds:
            ex.spin_once(timeout_sec=0.01)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
    finally:
        ex.shutdown()
        for s in subs:
            node.destroy_subscription(s)
        node.destroy_node()
    wakes = max(1, fired[0])
    return {"subscriptions": n_subs, "wakes_per_s": wakes / wall, "cpu_share": cpu / wall,
            "us_per_wake": 1e6 * cpu / wakes}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subscriptions", default="0,8,32,64,128", help="comma-separated: idle subscriptions")
    ap.add_argument("--seconds", type=float, default=2.0, help="[s] spun per row")
    ap.add_argument("--json", default="", help="write the rows to this file")
    a = ap.parse_args(argv)
    import rclpy  # noqa: PLC0415

    rclpy.init()
    rows = []
    try:
        print("| subscriptions | wake-ups/s | CPU [% of a core] | CPU per wake-up [us] |")
        print("|---:|---:|---:|---:|")
        for n in (int(x) for x in a.subscriptions.split(",") if x.strip()):
            r = measure(n, a.seconds)
            rows.append(r)
            print(f"| {n} | {r['wakes_per_s']:.0f} | {100 * r['cpu_share']:.0f} | {r['us_per_wake']:.0f} |",
                  flush=True)
    finally:
        rclpy.shutdown()
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump({"date": time.strftime("%Y-%m-%d"), "cores": os.cpu_count(), "python": sys.version.split()[0],
                       "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
