#!/usr/bin/env python3
"""Milliseconds per MPPI iteration (median after warm-up) over a K x N grid.

    python benchmarks/bench_mppi.py                    # CPU grid
    python benchmarks/bench_mppi.py --device cuda --backend kernel --json out.json

Trapezoid path, pursuit-equivalent cost, one ``MPPI.command`` call per iteration
(noise, rollouts, virtual target, costs, weights, update, prediction, shift).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

from mppi_guidance_ros.core import load_scenario, resolve_device
from mppi_guidance_ros.core.mppi import MPPI
from mppi_guidance_ros.core.path import TargetState


def bench(K, N, device="cpu", backend="auto", iters=200, warmup=20, control_dt=0.05):
    from dataclasses import replace  # noqa: PLC0415

    scn = load_scenario("trapezoid_pursuit", preset="paper")
    run = scn.run("mppi_lambda_1000")
    cfg = replace(run.mppi, samples=K, horizon=N, control_dt=control_dt, warmup_iterations=1)
    m = MPPI(cfg, run.cost, scn.path, scn.airspeed, scn.look_ahead, device=device, backend=backend)
    # A state approaching the sharp corner, so targets switch segments inside the horizon.
    state, target = (26.0, 12.0, float(scn.path.heading[1])), TargetState(1, 16.0)
    for _ in range(warmup):
        m.command(state, target)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        m.command(state, target)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"))
    p.add_argument("--backend", default="auto", choices=("auto", "array", "kernel"))
    p.add_argument("--samples", default="128,1024,4096", help="comma-separated K values")
    p.add_argument("--horizons", default="20,100", help="comma-separated N values")
    p.add_argument("--iters", type=int, default=200)
    p.add_argument("--json", help="write the results here")
    a = p.parse_args(argv)
    device = resolve_device(a.device, log=lambda m: print(m, file=sys.stderr))
    info = {"device": device, "backend": a.backend, "machine": platform.processor() or platform.machine(),
            "python": platform.python_version(), "results": []}
    print(f"MPPI iteration, median of {a.iters} after warm-up ({device}, {a.backend}):")
    print(f"{'K':>8s} {'N':>5s} {'ms/iter':>9s}")
    for n in (int(v) for v in a.horizons.split(",")):
        for k in (int(v) for v in a.samples.split(",")):
            iters = a.iters if k * n <= 500_000 else max(20, a.iters // 10)
            ms = bench(k, n, device, a.backend, iters=iters)
            info["results"].append({"K": k, "N": n, "ms_per_iteration": ms, "iterations": iters})
            print(f"{k:8d} {n:5d} {ms:9.3f}", flush=True)
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(info, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
