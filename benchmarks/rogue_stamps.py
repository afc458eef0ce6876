"""A rogue source on ``odom`` in real time, as an integrator meets it: every node its own process from a
colcon install (benchmarks/bench_realtime.py's flight: the shipped params files, the simulator in
``mode:=realtime``, ``use_sim_time:=false``, the fast preset), a 100 m square; beside the good 100 Hz
stream this process publishes

* ``future``: one message stamped 5 s in the future every 3 s, and
* ``burst``: five messages stamped now - 2 s, 1 ms apart, at (0, 0), once, 15 s into the flight.

Per flight: completion time, max / mean cross-track error, and every node's ``count.time_base_reset``.
The goal: each rogue case completes with max cross-track error within 10 % of the undisturbed flight
and no time-base reset (no mission restart).

    .venv/bin/python benchmarks/rogue_stamps.py [--install DIR] [--repeat N]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_realtime as br  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

from mppi_guidance_ros.core import load_scenario  # noqa: E402
from mppi_guidance_ros.core.path import Path  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp  # noqa: E402

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]


def _odom(ns: int, x: float, y: float) -> Odometry:
    m = Odometry()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = "map"
    m.child_frame_id = "rogue"   # the probe leaves these out of its record
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.w = 1.0
    m.twist.twist.linear.x = 10.0
    return m


class Future:
    def __init__(self):
        self.next = 3.0

    def __call__(self, probe, t):
        if t >= self.next:
            self.next += 3.0
            probe.rogue_pub.publish(_odom(time.time_ns() + 5_000_000_000, 50.0, 50.0))


class Burst:
    def __init__(self):
        self.done = False

    def __call__(self, probe, t):
        if not self.done and t >= 15.0:
            self.done = True
            now = time.time_ns()
            for j in range(5):
                probe.rogue_pub.publish(_odom(now - 2_000_000_000 + j * 1_000_000, 0.0, 0.0))


CASES = {"undisturbed": None, "future": Future, "burst": Burst}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--install", help="an existing colcon install base (default: build one, symlinked)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=90.0)
    a = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    install = br.install_base(a.install)
    env = br.sourced_env(install)
    scn = dataclasses.replace(load_scenario("trapezoid_pursuit"), path=Path(SQUARE))
    br.TARGET_EXTRA["waypoints"] = [v for p in SQUARE for v in p]
    br.SIM_EXTRA["duration"] = 80.0
    over = br.controller_overrides("fast")
    tmp = tempfile.mkdtemp(prefix="rogue_stamps_")
    rows = []
    for case, make in CASES.items():
        for i in range(a.repeat):
            br.ROGUE = make() if make is not None else None
            r = br.fly(install, env, scn, f"rogue_{case}", over, "realtime", tmp, a.timeout, i)
            r["case"] = case
            rows.append(r)
            print(f"  {case:11s} run {i}: completed {r['completed']} at {r.get('t_complete')}, xte max "
                  f"{r['xte_max']:.2f} m, resets {r['time_base_resets']}", flush=True)
    br.ROGUE = None
    base = [r["xte_max"] for r in rows if r["case"] == "undisturbed"]
    print(f"\n| case | completes at [s] | max / mean xte [m] | time-base resets (per node) |\n|---|---|---|---|")
    for r in rows:
        done = f"{r['t_complete']:.2f}" if r["completed"] else "no"
        print(f"| {r['case']} | {done} | {r['xte_max']:.2f} / {r['xte_mean']:.2f} | "
              f"{', '.join(f'{k} {v}' for k, v in sorted(r['time_base_resets'].items())) or '-'} |")
    ok = all(r["completed"] and r["xte_max"] <= 1.1 * max(base) and not any(r["time_base_resets"].values())
             for r in rows)
    print(f"\ngoal (every flight completes, max xte within 10 % of undisturbed, no reset): {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
