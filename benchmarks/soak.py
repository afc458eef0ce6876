#!/usr/bin/env python3
"""Soak test: fly the trapezoid again and again for a long simulated time, in lockstep.

    python benchmarks/soak.py --engine core --sim-minutes 30
    python benchmarks/soak.py --engine ros --sim-minutes 30

Reports resident-memory growth (goal < 10 %), the spread of wall time per sim step
(median, p95, p99, max) and checks that the sim clock never drifts from steps * sim_dt.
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
    target_s = sim_minutes * 60.0
    sim_s, laps, per_step, rss, drift = 0.0, 0, [], [], 0.0
    fly(seed)  # warm-up lap (imports, caches)
    gc.collect()
    rss0 = rss_mib()
    t_start = time.perf_counter()
    while sim_s < target_s:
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
           "max_clock_drift_s": drift}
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
