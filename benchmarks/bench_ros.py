#!/usr/bin/env python3
"""ROS engine benchmark: the cost of flying through the topics.

1. Lockstep overhead per simulation step, in-process, pursuit guidance (the solver is
   negligible there): wall time per step of the ROS engine minus that of the core engine
   for the same run, for both executors.
2. The paper's 10-s runs through ROS with the fast preset on the CPU (wall per run,
   with and without the stack start-up).
3. Realtime mode at 100 Hz (sim_dt 0.01 s, real-time factor 1): odom -> command latency
   measured in the simulator (wall clock, publish of odom(t) to arrival of cmd(t)).

Usage::

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$((RANDOM % 102)) \\
        .venv/bin/python benchmarks/bench_ros.py [--repeats 5] [--write report.md]   (the "ROS overhead" section of docs/PERFORMANCE.md)
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import statistics
import sys
import time
import warnings

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randrange(0, 102)))
warnings.filterwarnings("ignore", category=DeprecationWarning)
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mppi_guidance_ros.core import load_scenario  # noqa: E402
from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: E402
from mppi_guidance_ros.ros_engine import InProcessStack, max_position_difference  # noqa: E402


def quiet():
    import rclpy.logging  # noqa: PLC0415

    rclpy.logging.set_logger_level("", rclpy.logging.LoggingSeverity.WARN)


def overhead(repeats: int):
    scn = load_scenario("trapezoid_pursuit", preset="fast")
    run = scn.run("pursuit")
    core = [run_closed_loop(scn, run) for _ in range(repeats)]
    n = len(core[0].series["t"])
    core_step = min(r.wall_time_s for r in core) / n
    rows = []
    for ex in ("events", "single"):
        walls = []
        for _ in range(repeats):
            with InProcessStack(scn, run, executor=ex) as st:
                res = st.run()
            assert max_position_difference(res, core[0]) == 0.0
            walls.append(res.wall_time_s)
        best, med = min(walls) / n, statistics.median(walls) / n
        rows.append((ex, n, 1e3 * core_step, 1e3 * best, 1e3 * med, 1e3 * (best - core_step), 1e3 * (med - core_step)))
    return rows


def paper_runs(repeats: int):
    rows = []
    for name, runs in (("line_pursuit", ("mppi_lambda_1000",)), ("trapezoid_wind", ("mppi_with_ndo",)),
                       ("trapezoid_complex", ("mppi_lambda_1",))):
        scn = load_scenario(name, preset="fast")
        for rn in runs:
            run = scn.run(rn)
            core = min((run_closed_loop(scn, run) for _ in range(repeats)), key=lambda r: r.wall_time_s)
            walls, totals = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                with InProcessStack(scn, run) as st:
                    res = st.run()
                totals.append(time.perf_counter() - t0)
                walls.append(res.wall_time_s)
            assert max_position_difference(res, core) == 0.0
            rows.append((f"{name}/{rn}", len(res.series["t"]), res.time_to_complete, core.wall_time_s,
                         statistics.median(walls), statistics.median(totals), res.mppi_ms_per_iteration))
    return rows


def realtime(seconds: float):
    rows = []
    for name, rn in (("trapezoid_pursuit", "pursuit"), ("trapezoid_wind", "mppi_with_ndo")):
        scn = load_scenario(name, preset="fast")
        scn.duration = seconds
        run = scn.run(rn)
        for ex in ("events", "single"):
            with InProcessStack(scn, run, mode="realtime", executor=ex) as st:
                res = st.run()
                lat = st.nodes["uav_simulator"].latency_stats()
                steps = st.nodes["uav_simulator"].sim.steps
            rows.append((f"{name}/{rn}", ex, steps, res.wall_time_s, 1e3 * lat["median"], 1e3 * lat["p95"],
                         1e3 * lat["max"], lat["count"]))
    return rows


def gpu_runs(repeats: int):
    """Paper and fast presets on CUDA through both engines (array and kernel backends)."""
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

    ok, why = cuda_status()
    if not ok:
        raise SystemExit(f"--gpu: {why}")
    rows = []
    for preset in ("paper", "fast"):
        for name, rn in (("line_pursuit", "mppi_lambda_1000"), ("trapezoid_wind", "mppi_with_ndo")):
            scn = load_scenario(name, preset=preset)
            run = scn.run(rn)
            for backend in ("array", "kernel"):
                try:
                    core = [run_closed_loop(scn, run, device="cuda", backend=backend) for _ in range(repeats)]
                    ros = []
                    for _ in range(repeats):
                        with InProcessStack(scn, run, device="cuda", backend=backend) as st:
                            ros.append(st.run())
                except Exception as exc:  # noqa: BLE001 - report, go on
                    rows.append((f"{name}/{rn}", preset, backend, f"error: {type(exc).__name__}: {exc}"[:200]))
                    continue
                d = max_position_difference(core[-1], ros[-1])
                rows.append((f"{name}/{rn}", preset, backend, len(ros[-1].series["t"]),
                             min(r.wall_time_s for r in core), min(r.wall_time_s for r in ros),
                             ros[-1].mppi_ms_per_iteration, d))
    return rows


def gpu_report(rows, repeats) -> str:
    import cupy  # noqa: PLC0415

    dev = cupy.cuda.runtime.getDeviceProperties(0)["name"].decode()
    out = ["## GPU: the paper's runs through ROS on CUDA", "",
           f"`benchmarks/bench_ros.py --gpu --repeats {repeats}` on {dev} ({machine()}); best of {repeats}. "
           "`max dpos` = largest position difference between the ROS and the core engine on the same device "
           "and backend.", "",
           "| run | preset | backend | steps | core wall [s] | ROS wall [s] | MPPI ms/solve | max dpos [m] |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if len(r) == 4:
            out.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | | | | |")
        else:
            name, preset, backend, n, cw, rw, ms, d = r
            out.append(f"| {name} | {preset} | {backend} | {n} | {cw:.2f} | **{rw:.2f}** | {ms:.2f} | {d:.3g} |")
    return "\n".join(out) + "\n"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def report(ov, pr, rt, repeats, seconds) -> str:
    out = ["# ROS engine performance", "",
           f"Measured by `benchmarks/bench_ros.py --repeats {repeats}` on {machine()}, CPU only, "
           f"rclpy (Jazzy, PyPI wheels, Fast DDS), {time.strftime('%Y-%m-%d')}.", "",
           "## Lockstep overhead per simulation step (in-process, pursuit guidance)", "",
           "Trapezoid, pursuit guidance (the controller costs ~µs), every step through the topics: "
           "`odom`, `/clock`, `wind/true` out of the simulator, `virtual_target`, `cmd/lateral_accel`, and "
           "the recorder's subscriptions. Overhead = ROS engine wall per step - core engine wall per step "
           f"(best of {repeats}; median in brackets). Goal: <= 0.5 ms.", "",
           "| executor | steps | core ms/step | ROS ms/step | overhead ms/step |", "|---|---|---|---|---|"]
    for ex, n, core, best, med, ob, om in ov:
        out.append(f"| {ex} | {n} | {core:.3f} | {best:.3f} ({med:.3f}) | **{ob:.3f}** ({om:.3f}) |")
    out += ["", "`events` is rclpy's EventsExecutor, which the in-process engine may use because it spins "
            "it from the one thread that does everything; `single` is SingleThreadedExecutor (what each "
            "node's `main()` uses).", "",
            "## The paper's 10-s runs through ROS, fast preset, CPU", "",
            "Fast preset: K = 1024, N = 20, control_dt = 0.05 s. `run` = the closed loop until completion; "
            "`with start-up` adds creating the context and the five nodes and tearing them down. Goal: <= 2 s. "
            "The ROS trajectories equal the core's bit for bit.", "",
            "| run | steps | completed at [s] | core wall [s] | ROS run [s] | ROS with start-up [s] | "
            "MPPI ms/solve |", "|---|---|---|---|---|---|---|"]
    for name, n, tdone, core, wall, total, ms in pr:
        out.append(f"| {name} | {n} | {tdone} | {core:.2f} | **{wall:.2f}** | {total:.2f} | {ms:.2f} |")
    out += ["", f"## Realtime mode at 100 Hz: odom -> command latency ({seconds:g} s of flight per row)", "",
            "Simulator on a wall timer at sim_dt = 0.01 s, real-time factor 1; latency = wall time from "
            "publishing `odom(t)` to receiving `cmd/lateral_accel(t)` (through `virtual_target` and, with "
            "the NDO, `wind/estimate`). MPPI solves every 5th step (control_dt 0.05 s); the other steps "
            "answer with the held command.", "",
            "| run | executor | steps | wall [s] | median [ms] | p95 [ms] | max [ms] | commands |",
            "|---|---|---|---|---|---|---|---|"]
    for name, ex, steps, wall, med, p95, mx, cnt in rt:
        out.append(f"| {name} | {ex} | {steps} | {wall:.2f} | {med:.3f} | {p95:.3f} | {mx:.3f} | {cnt} |")
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--realtime-seconds", type=float, default=3.0)
    ap.add_argument("--write", metavar="PATH", help="write the markdown report here")
    ap.add_argument("--gpu", action="store_true", help="only the CUDA runs (needs a GPU)")
    a = ap.parse_args(argv)
    quiet()
    if a.gpu:
        text = gpu_report(gpu_runs(a.repeats), a.repeats)
        print(text)
        if a.write:
            with open(a.write, "w", encoding="utf-8") as fh:
                fh.write(text)
        return
    ov = overhead(a.repeats)
    pr = paper_runs(max(1, a.repeats // 2))
    rt = realtime(a.realtime_seconds)
    text = report(ov, pr, rt, a.repeats, a.realtime_seconds)
    print(text)
    if a.write:
        with open(a.write, "w", encoding="utf-8") as fh:
            fh.write(text)


if __name__ == "__main__":
    main()
