#!/usr/bin/env python3
"""Soak test: fly the trapezoid again and again for a long simulated time, in lockstep.

    python benchmarks/soak.py --engine core --sim-minutes 30
    python benchmarks/soak.py --engine ros --sim-minutes 30

Reports resident-memory growth (goal < 10 %), the spread of wall time per sim step
(median, p95, p99, max: per lap as the lap's mean, and per single step, timed between
consecutive ``Simulator.step`` calls, which both engines make once per step), and checks
that the sim clock never drifts from steps * sim_dt (the recorded t_k against k * sim_dt,
and the simulator's own step counter against its time). The ROS engine starts a fresh
stack (context, nodes) for every lap, so its memory figure includes node churn.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time


def rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    import os  # noqa: PLC0415

    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def soak(engine="core", sim_minutes=30.0, scenario="trapezoid_pursuit", run_name="mppi_lambda_1000",
         seed=0, report=print):
    from mppi_guidance_ros.core import load_scenario  # noqa: PLC0415
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415

    scn = load_scenario(scenario, preset="fast")
    run = scn.run(run_name)
    if engine == "ros":
        from mppi_guidance_ros.ros_engine import run_scenario_ros  # noqa: PLC0415

        def fly(s):
            return run_scenario_ros(scn, seed=s, runs=[run_name])[0]
    else:
        def fly(s):
            return run_closed_loop(scn, run, seed=s)
    from mppi_guidance_ros.core import simulator as simulator_mod  # noqa: PLC0415

    import numpy as np  # noqa: PLC0415

    target_s = sim_minutes * 60.0

    # Wall time between consecutive steps of a lap [s], in a buffer allocated up front (a
    # growing list would itself show up as memory growth: ~40 bytes a step).
    step_dt = _Buffer(np.full(int(target_s / scn.sim_dt * 1.1) + 10000, 0.0))  # touched: resident now
    sim_drift = [0.0]   # |sim.t - steps * sim_dt| seen inside the simulator
    orig_step = simulator_mod.Simulator.step
    last = [None]

    def timed_step(self, accel):
        now = time.perf_counter()
        if last[0] is not None and self.steps > 0:
            step_dt.append(now - last[0])
        last[0] = now
        out = orig_step(self, accel)
        sim_drift[0] = max(sim_drift[0], abs(self.t - self.steps * self.sim_dt))
        return out

    simulator_mod.Simulator.step = timed_step
    try:
        fly(seed)  # warm-up lap (imports, caches)
        step_dt.clear()
        return _laps(fly, scn, seed, target_s, report, step_dt, sim_drift, last, engine, scenario, run_name)
    finally:
        simulator_mod.Simulator.step = orig_step


class _Buffer:
    def __init__(self, array):
        self.a, self.n = array, 0

    def append(self, v):
        if self.n < self.a.shape[0]:
            self.a[self.n] = v
            self.n += 1

    def clear(self):
        self.n = 0

    def values(self):
        return self.a[:self.n].tolist()


def _laps(fly, scn, seed, target_s, report, step_dt, sim_drift, last, engine, scenario, run_name):
    sim_s, laps, per_step, rss, drift = 0.0, 0, [], [], 0.0
    gc.collect()
    rss0 = rss_mib()
    t_start = time.perf_counter()
    while sim_s < target_s:
        last[0] = None  # the gap between laps (stack start) is not a step
        r = fly(seed + laps)
        steps = len(r.series["t"])
        # Sim clock against step count: t_k must be exactly k * sim_dt (to rounding).
        drift = max(drift, float(abs(r.series["t"][-1] - (steps - 1) * scn.sim_dt)))
        per_step.append(r.wall_time_s / steps)
        sim_s += steps * scn.sim_dt
        laps += 1
        if laps % 10 == 0:
            gc.collect()
            rss.append(rss_mib())
            report(f"  {sim_s / 60:6.1f} sim-min  {laps:4d} laps  rss {rss[-1]:7.1f} MiB  "
                   f"{statistics.median(per_step) * 1e3:.3f} ms/step")
    gc.collect()
    rss1 = rss_mib()
    q = statistics.quantiles(per_step, n=100, method="inclusive") if len(per_step) > 2 else [per_step[0]] * 99
    out = {"engine": engine, "scenario": scenario, "run": run_name, "laps": laps, "sim_minutes": sim_s / 60,
           "wall_s": time.perf_counter() - t_start, "rss_start_mib": rss0, "rss_end_mib": rss1,
           "rss_growth_pct": 100.0 * (rss1 - rss0) / rss0,
           "ms_per_step": {"median": statistics.median(per_step) * 1e3, "p95": q[94] * 1e3, "p99": q[98] * 1e3,
                           "max": max(per_step) * 1e3, "min": min(per_step) * 1e3},
           "max_clock_drift_s": max(drift, sim_drift[0])}
    dts = step_dt.values()
    if len(dts) > 2:
        qs = statistics.quantiles(dts, n=1000, method="inclusive")
        out["ms_per_single_step"] = {"count": len(dts), "median": statistics.median(dts) * 1e3,
                                     "p95": qs[949] * 1e3, "p99": qs[989] * 1e3, "p99.9": qs[998] * 1e3,
                                     "max": max(dts) * 1e3}
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--engine", choices=("core", "ros"), default="core")
    p.add_argument("--sim-minutes", type=float, default=30.0)
    p.add_argument("--json")
    a = p.parse_args(argv)
    out = soak(a.engine, a.sim_minutes)
    print(json.dumps(out, indent=2))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    ok = out["rss_growth_pct"] < 10.0 and out["max_clock_drift_s"] < 1e-9
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
