#!/usr/bin/env python3
"""The fleet node's host path (docs/PERFORMANCE.md, "Fleet in real time: the host path"): where the executor's time
goes when N vehicles send odometry, target and wind at 100 Hz.

A driver process publishes, for each vehicle ``uav1..uavN``, ``odom``, ``virtual_target`` and ``wind/estimate`` at
``--rate`` Hz (node-clock stamps, straight paths 10 m apart) and latches each vehicle's path; this process runs one
fleet ``mppi_controller`` (``mode: realtime``, the given backend and sizes) on a single-threaded executor under
cProfile (the batched solve runs on the fleet's worker thread, which cProfile does not see: its time is the
``tick_solve_time`` the node reports). Reported: messages in and commands out per second, the executor thread's CPU
time per incoming message and per tick, the tick's solve time (p50, p95) and deadline misses from the node, and the
functions that take the most executor time (total time, this package's and rclpy's).

Each vehicle publishes at its own phase within the period (``--phase``: ``random``, drawn anew for each repeat;
``spread``, evenly; ``same``, every vehicle at once), as separate simulators do. ``--batch tick,arrival`` flies each
row with the fleet's batches started by a steady timer at ``control_dt`` (``MPPI_FLEET_BATCH=tick``) and on arrival
(the shipped default, nodes/fleet_realtime.py), one after the other in the same run, ``--repeats`` times; a row then also
gives the command latency (pose stamp to publish, p50 / p99 over every vehicle), the late commands (later than
``control_dt`` after their pose) and the misses after the first second. The executor runs under cProfile only with
``--top`` above 0 (the profiler inflates its CPU share).

``--nodes P`` splits the vehicles over P fleet nodes, each its own process with its own driver (one fleet node per
N / P vehicles sharing the machine and its GPU: the alternative where one process cannot carry the traffic); the
rows then sum the nodes' messages, commands, ticks and misses and give the worst node's tick solve times.

    python3 benchmarks/fleet_host.py --vehicles 8 --seconds 5 --backend array --samples 64 --horizon 10
    python3 benchmarks/fleet_host.py --vehicles 16,32 --device cuda --out DIR      # the shipped sizes on a GPU
    python3 benchmarks/fleet_host.py --vehicles 16,32 --nodes 1,4 --device cuda --top 0 --out DIR
    python3 benchmarks/fleet_host.py --vehicles 4,8,16 --samples 64 --horizon 10 --batch tick,arrival --repeats 3 --top 0
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import multiprocessing as mp
import os
import pstats
import random
import sys
import threading
import time

import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "..", "test"))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def phases(n, how, rate, seed):
    """[s] each vehicle's offset within the publishing period (``--phase``)."""
    if how == "same":
        return [0.0] * n
    if how == "spread":
        return [k / (n * rate) for k in range(n)]
    rng = random.Random(seed)
    return [rng.uniform(0.0, 1.0 / rate) for _ in range(n)]


def _driver(names, rate, seconds, ready, domain, first=0, offsets=None):
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    import rclpy  # noqa: PLC0415
    from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415
    from ros_fixtures import make_odom, make_path, make_point, make_vector  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: PLC0415

    rclpy.init()
    node = rclpy.create_node("fleet_host_driver")
    pubs = []
    for i, n in enumerate(names, start=first):
        pubs.append((node.create_publisher(Odometry, f"{n}/odom", STREAM_QOS),
                     node.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS),
                     node.create_publisher(Vector3Stamped, f"{n}/wind/estimate", STREAM_QOS)))
        p = node.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS)
        p.publish(make_path([(0.0, 10.0 * i), (5000.0, 10.0 * i)]))
        pubs[-1] += (p,)
    end = time.monotonic() + 30.0
    while time.monotonic() < end and not all(q.get_subscription_count() for p in pubs for q in p[:3]):
        time.sleep(0.05)
    ready.set()
    offsets = offsets or [0.0] * len(pubs)
    order = sorted(range(len(pubs)), key=lambda j: offsets[j])   # each vehicle at its phase within the period
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        x = 10.0 * k / rate
        for j in order:
            now, at = time.monotonic(), t0 + k / rate + offsets[j]
            if now < at:
                time.sleep(at - now)
            ns = node.get_clock().now().nanoseconds
            i, p = first + j, pubs[j]
            p[0].publish(make_odom(ns, x, 10.0 * i, 0.0))
            p[1].publish(make_point(ns, x + 5.0, 10.0 * i))
            p[2].publish(make_vector(ns, 1.0, -0.5))
        k += 1
    node.destroy_node()
    rclpy.shutdown()


def fly(n, a, first=0, node_name="mppi_controller", batch="", seed=0):
    """One fleet node of the vehicles ``uav{first + 1} .. uav{first + n}`` and its driver: the row of the run
    (``batch``: the fleet's ``MPPI_FLEET_BATCH``, empty for the default)."""
    import rclpy  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    from ros_fixtures import params  # noqa: PLC0415

    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    names = [f"uav{i + 1}" for i in range(first, first + n)]
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    offsets = phases(n, a.phase, a.rate, seed)
    drv = ctx.Process(target=_driver, args=(names, a.rate, a.seconds, ready, domain, first, offsets), daemon=True)
    if batch:
        os.environ["MPPI_FLEET_BATCH"] = batch
    else:
        os.environ.pop("MPPI_FLEET_BATCH", None)
    rclpy.init()
    kw = dict(vehicles=names, mode="realtime", use_sim_time=False, device=a.device, on_complete="zero",
              use_wind_estimate=True, odom_timeout=1.0)
    if a.backend:
        kw["backend"] = a.backend
    for key in ("samples", "horizon", "control_dt"):
        if getattr(a, key):
            kw[key] = getattr(a, key)
    for item in a.set:
        key, value = item.split("=", 1)
        kw[key] = yaml.safe_load(value)
    node = MppiControllerNode(node_name, parameter_overrides=params(**kw))
    if a.executor == "events":
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415

        ex = EventsExecutor()
    else:
        ex = SingleThreadedExecutor()
    ex.add_node(node)
    drv.start()
    while not ready.wait(0.01):
        ex.spin_once(timeout_sec=0.01)
    fleet = node.fleet
    rt = fleet.rt
    got0 = sum(v.inputs.last_rx_ns[0] is not None for v in fleet.vehicles)
    ans0 = sum(v.inputs.answered for v in fleet.vehicles)
    ticks0, misses0, late0 = fleet.ticks, rt.misses, rt.late_commands
    for v in fleet.vehicles:
        v.inputs.latency.clear()
    prof = cProfile.Profile() if a.top else None
    cpu0, wall0 = time.thread_time(), time.monotonic()
    if prof is not None:
        prof.enable()
    k, at1 = 0, None
    while time.monotonic() - wall0 < a.seconds + 5.0 and (k % 50 or drv.is_alive()):
        ex.spin_once(timeout_sec=0.01)
        k += 1
        if at1 is None and time.monotonic() - wall0 >= 1.0:
            at1 = (fleet.ticks, rt.misses)   # the first second's batches and misses
    if prof is not None:
        prof.disable()
    cpu, wall = time.thread_time() - cpu0, time.monotonic() - wall0
    answered = sum(v.inputs.answered for v in fleet.vehicles) - ans0
    rx = a.rate * a.seconds * 3 * n
    at1 = at1 or (fleet.ticks, rt.misses)
    lat = sorted(x for v in fleet.vehicles for x in v.inputs.latency.window)
    tick = rt.tick_times
    out = {"vehicles": n, "batch": "tick" if not rt.on_arrival else "arrival", "phase": a.phase, "seed": seed,
           "executor": a.executor, "backend": node.backend, "device": fleet.device, "samples": node.config.samples,
           "horizon": node.config.horizon, "control_dt": node.config.control_dt, "seconds": wall,
           "messages_in_per_s": rx / wall, "commands_out_per_s": answered / wall,
           "executor_cpu_share": cpu / wall, "executor_us_per_message": 1e6 * cpu / max(rx, 1),
           "ticks": fleet.ticks - ticks0, "deadline_misses": rt.misses - misses0,
           "late_commands": rt.late_commands - late0, "commands": answered,
           "ticks_after_1s": fleet.ticks - at1[0], "misses_after_1s": rt.misses - at1[1],
           "latency_p50_ms": 1e3 * _rank(lat, 50), "latency_p99_ms": 1e3 * _rank(lat, 99),
           "latency_max_ms": 1e3 * (lat[-1] if lat else 0.0),
           "poses_dropped": sum(v.inputs.poses_dropped for v in fleet.vehicles),
           "tick_solve_p50_ms": 1e3 * (tick.percentile(50) or 0.0), "tick_solve_p95_ms": 1e3 * (tick.percentile(95) or 0.0),
           "vehicles_seen": got0, "diagnostics": fleet.health()[:2]}
    out["profile"] = ""
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(a.top)
        out["profile"] = s.getvalue()
    node.destroy_node()
    rclpy.shutdown()
    drv.join(5.0)
    return out


def _rank(s, q):
    """Nearest-rank percentile ``q`` of the sorted ``s`` (0 when empty)."""
    return s[min(len(s) - 1, max(0, -(-q * len(s) // 100) - 1))] if s else 0.0


def _fly_part(n, a, first, name, out, batch, seed):
    out.put(fly(n, a, first, name, batch, seed))


def fly_nodes(n, p, a, batch="", seed=0):
    """``n`` vehicles over ``p`` fleet nodes, each in its own process: the summed row (the worst node's tick times
    and latencies)."""
    if p == 1:
        return fly(n, a, batch=batch, seed=seed)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    sizes = [n // p + (i < n % p) for i in range(p)]
    starts = [sum(sizes[:i]) for i in range(p)]
    procs = [ctx.Process(target=_fly_part, args=(k, a, s0, f"mppi_controller_{i}", q, batch, seed + i)) for i, (k, s0) in
             enumerate(zip(sizes, starts))]
    for pr in procs:
        pr.start()
    rows = [q.get(timeout=a.seconds + 120.0) for _ in procs]
    for pr in procs:
        pr.join(10.0)
    out = dict(rows[0], vehicles=n, nodes=p, profile="")
    for key in ("messages_in_per_s", "commands_out_per_s", "ticks", "deadline_misses", "vehicles_seen", "late_commands",
                "commands", "ticks_after_1s", "misses_after_1s", "poses_dropped"):
        out[key] = sum(r[key] for r in rows)
    for key in ("executor_cpu_share", "executor_us_per_message", "tick_solve_p50_ms", "tick_solve_p95_ms",
                "latency_p50_ms", "latency_p99_ms", "latency_max_ms"):
        out[key] = max(r[key] for r in rows)
    out["diagnostics"] = [r["diagnostics"] for r in rows]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", default="4,8")
    ap.add_argument("--nodes", default="1", help="comma-separated: fleet nodes (processes) the vehicles are split over")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--backend", default="")
    ap.add_argument("--samples", type=int, default=0)
    ap.add_argument("--horizon", type=int, default=0)
    ap.add_argument("--control_dt", type=float, default=0.0)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--executor", choices=("single", "events"), default="single",
                    help="the fleet's executor: rclpy's SingleThreadedExecutor or its EventsExecutor")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="another controller parameter")
    ap.add_argument("--phase", choices=("random", "spread", "same"), default="random",
                    help="each vehicle's publishing phase within the period (random: drawn for each repeat)")
    ap.add_argument("--batch", default="", help="comma-separated: tick (a timer at control_dt submits), arrival "
                    "(the default): the fleet's MPPI_FLEET_BATCH, each in turn for every row")
    ap.add_argument("--repeats", type=int, default=1, help="every row this many times (new phases each time)")
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    rows = []
    batches = a.batch.split(",") if a.batch else [""]
    for rep in range(a.repeats):
        for n, p in ((int(v), int(k)) for v in a.vehicles.split(",") for k in a.nodes.split(",")):
            for b in batches:
                r = fly_nodes(n, p, a, batch=b, seed=1000 * rep + n)   # the same phases for each batch mode
                r.setdefault("nodes", p)
                r["repeat"] = rep
                rows.append(r)
                print(f"{n:3d} vehicles on {p} node(s), {r['batch']} batches, {a.phase} phases (repeat {rep}; "
                      f"{a.executor} executor, {r['backend']} on {r['device']}, K {r['samples']}, N {r['horizon']}): "
                      f"{r['messages_in_per_s']:.0f} msgs/s in, {r['commands_out_per_s']:.0f} commands/s out, executor "
                      f"{100 * r['executor_cpu_share']:.0f} % of a core, {r['executor_us_per_message']:.1f} us per "
                      f"message; {r['ticks']} ticks, solve p50 {r['tick_solve_p50_ms']:.2f} / p95 "
                      f"{r['tick_solve_p95_ms']:.2f} ms, {r['deadline_misses']} misses "
                      f"({r['misses_after_1s']} of {r['ticks_after_1s']} after the first second), "
                      f"{r['late_commands']} of {r['commands']} commands late, latency p50 {r['latency_p50_ms']:.2f} / "
                      f"p99 {r['latency_p99_ms']:.2f} ms; diagnostics {r['diagnostics']}", flush=True)
                if a.top and r["profile"]:
                    print(r["profile"])
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "fleet_host.json"), "w", encoding="utf-8") as fh:
            json.dump({"date": time.strftime("%Y-%m-%d"), "cores": os.cpu_count(), "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
