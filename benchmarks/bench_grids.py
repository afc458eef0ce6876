#!/usr/bin/env python3
"""The cost-to-go grids of random missions computed on the CPU (one grid per thread, the batched solvers'
``GridMemo``) and on a GPU all at once (``core/value_batch.py``): grids per second, and that both give the same grids.

The requests are those a batch of missions makes at its start: for each of ``--missions`` random missions
(``config/campaigns/missions.yaml``'s generator, ``--seed``) the windows of its path every ``--every`` metres
(``core/path_window.py``, the shipped ``cost_to_go`` settings), each in the mission's mean wind.

    python benchmarks/bench_grids.py --missions 40                          # CPU only
    python benchmarks/bench_grids.py --missions 300 --device cuda --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mppi_guidance_ros.core.campaign import load_campaign  # noqa: E402
from mppi_guidance_ros.core.campaign.missions import draw_mission  # noqa: E402
from mppi_guidance_ros.core.cost_to_go import _solve_job  # noqa: E402
from mppi_guidance_ros.core.mppi_steps import GRID_THREADS  # noqa: E402
from mppi_guidance_ros.core.path_window import path_window  # noqa: E402
from mppi_guidance_ros.core.validation import ConfigError  # noqa: E402


def requests(missions: int, seed: int, every: float):
    spec = load_campaign("missions", preset="paper")
    scn = spec.scenario
    ms = spec.missions
    rng = np.random.default_rng(seed)
    run = next(r for r in spec.runs if r.name == "mppi_shipped")
    st, a_max = run.cost.cost_to_go_settings, run.mppi.a_max
    jobs = []
    for _ in range(missions):
        m = draw_mission(ms, rng, scn.airspeed, scn.sim_dt, 600.0)
        wind = (0.0, 0.0)
        if m.wind_params:
            d = np.radians(m.wind_params["direction_deg"])
            wind = (m.wind_params["speed"] * np.cos(d), m.wind_params["speed"] * np.sin(d))
        arc = 0.0
        while arc <= m.path.total_length:
            win = path_window(m.path, arc, st.reach, scn.look_ahead, st.distance_weight)
            jobs.append((win.waypoints, wind, scn.airspeed, a_max, scn.look_ahead, st))
            arc += every
    return jobs


def cpu(jobs, threads: int):
    def one(job):
        try:
            return _solve_job(*job)
        except ConfigError as exc:
            return exc

    t0 = time.perf_counter()
    with ThreadPoolExecutor(threads) as ex:
        out = list(ex.map(one, jobs))
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--every", type=float, default=50.0, help="metres of path between two windows")
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--threads", type=int, default=GRID_THREADS, help="CPU threads (default: the memo's)")
    ap.add_argument("--repeats", type=int, default=3, help="GPU calls timed (the median; after one warm-up call)")
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    jobs = requests(a.missions, a.seed, a.every)
    ref, t_cpu = cpu(jobs, a.threads)
    ok = [g for g in ref if not isinstance(g, ConfigError)]
    cells = [int(np.prod(g.J.shape)) for g in ok]
    out = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(), "grids": len(jobs),
           "refused": len(jobs) - len(ok), "cells_median": statistics.median(cells),
           "iterations_median": statistics.median(g.iterations for g in ok),
           "cpu_threads": a.threads, "cpu_s": t_cpu, "cpu_grids_per_s": len(jobs) / t_cpu}
    if a.device == "cuda":
        import cupy as cp  # noqa: PLC0415

        from mppi_guidance_ros.core.value_batch import value_grids_cuda  # noqa: PLC0415

        out["card"] = cp.cuda.runtime.getDeviceProperties(0)["name"].decode()
        value_grids_cuda(jobs[:4])   # compile
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            got = value_grids_cuda(jobs)
            times.append(time.perf_counter() - t0)
        same = all((isinstance(g, ConfigError) and isinstance(r, ConfigError)) or
                   (not isinstance(g, ConfigError) and not isinstance(r, ConfigError) and np.array_equal(g.J, r.J)
                    and g.iterations == r.iterations) for g, r in zip(got, ref))
        t_gpu = statistics.median(times)
        out.update({"gpu_s": t_gpu, "gpu_grids_per_s": len(jobs) / t_gpu, "speedup": t_cpu / t_gpu,
                    "same_grids": bool(same)})
    for k, v in out.items():
        print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
