#!/usr/bin/env python3
"""What the cost-to-go term costs: the grid's compute time and the milliseconds per control step with and
without it, backends side by side.

    python benchmarks/bench_cost_to_go.py                               # CPU: the jit (and the array path)
    python benchmarks/bench_cost_to_go.py --device cuda --backends kernel,array,jit --json out.json

The cost is the node's shipped one (``config/mppi_controller.yaml``: the robust preset's distances, the
course error against the nearest leg, progress along the path at weight 1, the completion hold;
``cost_to_go: {weight: 3}``), with
the saturated samples and three prefix pairs, on the trapezoid in a 7 m/s wind towards 90 deg. Each
configuration flies ``MPPI.command`` from a fixed state on a fixed grid (the provider is bypassed, so no
grid is recomputed inside the timing): median of ``--steps`` steps after 10 warm-up steps. The ``_ctg0``
rows are the same cost without the term; ``_sub<n>`` the term with ``cost_to_go.peak_substeps`` n (``--substeps``,
default 1 and the shipped 4: the rollout's peak measured at n points of every step). Sizes: the node's (K 4096, N 100 at 0.01 s) and the fast preset
(K 1024, N 20 at 0.05 s). Configurations are interleaved per size, so a change of machine load hits them
alike. The grid rows time :func:`~mppi_guidance_ros.core.cost_to_go.value_grid` (the worker's code: the fused
sweep where numba imports, ``_numpy`` the NumPy sweep) for three winds, median of three.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mppi_guidance_ros.core.cost_to_go import CostToGoSettings, value_grid  # noqa: E402
from mppi_guidance_ros.core.costs import cost_from_config  # noqa: E402
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig  # noqa: E402
from mppi_guidance_ros.core.path import Path, TargetState  # noqa: E402

TRAPEZOID = [[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]]
SHIPPED = {"cost": "weights", "path_distance": 1.0, "target_distance": 0.5,
           "heading_error": {"weight": 1.0, "reference": "track", "form": "abs"},
           "progress": {"weight": 1.0, "reference": "path"}, "completion": "hold"}
SIZES = {"node": (4096, 100, 0.01), "fast": (1024, 20, 0.05)}
V, R_LA, A_MAX, WIND = 10.0, 5.0, 30.0, (0.0, 7.0)


def device_name(device: str) -> str:
    if device != "cuda":
        return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    import cupy as cp  # noqa: PLC0415

    return cp.cuda.runtime.getDeviceProperties(0)["name"].decode()


def grid_seconds(path, repeats=3) -> dict:
    """The grid's compute time per wind: the fused sweep (numba, the default on the CPU) and the NumPy sweep,
    interleaved (``grid_*_s`` and ``grid_*_numpy_s``; the same grid to the last bit)."""
    from mppi_guidance_ros.core import value_iteration as vi  # noqa: PLC0415

    out = {}
    value_grid(path, (0.0, 0.0), V, A_MAX, R_LA, CostToGoSettings())   # the fused sweep compiled (or loaded)
    for lam, deg in ((0.0, 0), (0.7, 90), (0.9, 180)):
        w = (lam * V * math.cos(math.radians(deg)), lam * V * math.sin(math.radians(deg)))
        ts = {True: [], False: []}
        for _ in range(repeats):
            for fused in (True, False):
                vi.FUSED = fused
                ts[fused].append(value_grid(path, w, V, A_MAX, R_LA, CostToGoSettings()).seconds)
        vi.FUSED = True
        out[f"grid_{lam:g}V_to_{deg}deg_s"] = round(statistics.median(ts[True]), 3)
        out[f"grid_{lam:g}V_to_{deg}deg_numpy_s"] = round(statistics.median(ts[False]), 3)
    return out


def step_ms(backend, device, size, ctg, grid, path, steps, sub=4) -> float:
    K, N, dt = SIZES[size]
    cm = cost_from_config({**SHIPPED, "cost_to_go": {"weight": 3.0, "peak_substeps": sub}} if ctg else SHIPPED,
                          V, R_LA, 2.0)
    cfg = MPPIConfig(samples=K, horizon=N, control_dt=dt, lambda_=1.0, saturated_samples=True,
                     saturated_prefixes=3, warmup_iterations=1)
    m = MPPI(cfg, cm, path, V, R_LA, device=device, backend=backend)
    if m.cost_to_go is not None:
        m.cost_to_go.close()
    m.cost_to_go = None          # a fixed grid: nothing recomputed inside the timing
    m.value_grid = grid if ctg else None
    state, target = (12.0, 0.3, 0.1), TargetState(0, 17.0)
    for _ in range(10):
        m.command(state, target, WIND)
    ts = []
    for _ in range(steps):
        t0 = time.perf_counter()
        m.command(state, target, WIND)
        ts.append(time.perf_counter() - t0)
    m.close()
    return 1e3 * statistics.median(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--backends", default="", help="comma-separated (default: jit,array on cpu; kernel,array on "
                    "cuda); jit always runs on the CPU")
    ap.add_argument("--sizes", default="node,fast")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--substeps", default="1,4", help="cost_to_go.peak_substeps values to compare (comma-separated)")
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    backends = [b for b in a.backends.split(",") if b] or (["jit", "array"] if a.device == "cpu" else
                                                           ["kernel", "array"])
    sizes = [s for s in a.sizes.split(",") if s]
    bad = [s for s in sizes if s not in SIZES]
    if bad:
        ap.error(f"--sizes: unknown {', '.join(bad)} (known: {', '.join(SIZES)})")
    path = Path(TRAPEZOID)
    out = {"device": device_name(a.device), "cpu": device_name("cpu"), "python": platform.python_version(),
           "steps": a.steps, "wind": WIND}
    subs = [int(v) for v in a.substeps.split(",") if v]
    out.update(grid_seconds(path))
    grid = value_grid(path, WIND, V, A_MAX, R_LA, CostToGoSettings())
    out["grid_cells"] = list(grid.shape)
    for size in sizes:
        for backend in backends:
            dev = "cpu" if backend == "jit" else a.device
            for sub in [None] + subs:
                key = f"{backend}_{dev}_{size}_" + ("ctg0_ms" if sub is None else f"ctg3_sub{sub}_ms")
                out[key] = round(step_ms(backend, dev, size, sub is not None, grid, path, a.steps, sub or 1), 4)
                print(f"{key:36s} {out[key]:9.3f}", flush=True)
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
