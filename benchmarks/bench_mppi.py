#!/usr/bin/env python3
"""Milliseconds per MPPI iteration (median after warm-up) over a K x N grid, backends side by side.

    python benchmarks/bench_mppi.py                         # CPU: array (NumPy) and jit (Numba)
    python benchmarks/bench_mppi.py --profile               # + where the JIT backend's time goes
    python benchmarks/bench_mppi.py --threads 1,2           # the JIT backend on 1 and 2 threads
    python benchmarks/bench_mppi.py --variants plain,roll,rate,sg9   # the roll model, the rate term, the smoothing
    python benchmarks/bench_mppi.py --device cuda --backends kernel --variants plain,sg9_host,sg9   # the filter's cost
    python benchmarks/bench_mppi.py --device cuda --backends kernel --json out.json

Trapezoid path, pursuit-equivalent cost (eq. 12), one ``MPPI.command`` call per iteration (noise,
rollouts, virtual target, costs, weights, update, prediction, shift), a state approaching the
117-degree corner at (30, 20) so targets switch segments inside the horizon; control_dt 0.01 s for N >= 100,
else 0.05 s (the paper's two settings). Backends are interleaved per (K, N) cell, so a change of
machine load hits them alike. ``ns/sample-step`` = time / (K N) (wall, all threads together).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import replace

from mppi_guidance_ros.core import load_scenario, resolve_device
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI
from mppi_guidance_ros.core.path import TargetState


COST = {"name": "pursuit"}  # --cost: the stage cost (pursuit = the scenario's eq. 12)
# --variants: MPPI settings and cost terms flown beside the plain iteration (columns of the same backend)
VARIANTS = {"plain": ({}, {}),
            "roll": ({"roll_time_constant": 0.5, "roll_rate_max_deg": 60.0}, {}),   # the rollouts' roll model
            "rate": ({}, {"command_rate": 0.005}),                                   # the command-rate term
            "sg9": ({"savgol_window": 9}, {}),                                       # the plan's smoothing
            "sg9_host": ({"savgol_window": 9}, {}),   # the same, on the kernel filtered on the host (HOST_FILTERED)
            "corr": ({"noise_correlation": 0.8}, {}),                                # smoothed sampling
            "vehicle": ({"roll_time_constant": 0.5, "roll_rate_max_deg": 60.0, "noise_correlation": 0.8,
                         "savgol_window": 9}, {}),                                   # all three
            "roll_rate": ({"roll_time_constant": 0.5, "roll_rate_max_deg": 60.0}, {"command_rate": 0.005}),
            # config/vehicle.yaml's smoothing (correlation 0.9, a 15-value filter) without and with its roll model
            "smooth": ({"noise_correlation": 0.9, "savgol_window": 15}, {}),
            "roll_smooth": ({"roll_time_constant": 0.5, "roll_rate_max_deg": 60.0, "noise_correlation": 0.9,
                             "savgol_window": 15}, {})}
# Variants whose CUDA kernel filters the plan on the host (FusedMPPIKernel smoothing='host': the result read, filtered
# by MPPI.smoother, the warm start uploaded by the next step's graph), where the others' kernel filters it on the
# device; on the CPU backends (always the host's filter) they equal their device-filtered twin.
HOST_FILTERED = {"sg9_host"}


def _controller(K, N, device, backend, control_dt, seed=0, variant="plain"):
    scn = load_scenario("trapezoid_pursuit", preset="paper")
    run = scn.run("mppi_lambda_1000")
    over_cfg, over_cost = VARIANTS[variant]
    cfg = replace(run.mppi, samples=K, horizon=N, control_dt=control_dt, warmup_iterations=1, iterations=1,
                  **over_cfg)
    cost = run.cost if COST["name"] == "pursuit" else cost_from_config(
        {"cost": COST["name"]}, scn.airspeed, scn.look_ahead, run.cost.pursuit_gain)
    cost = replace(cost, **over_cost)
    m = MPPI(cfg, cost, scn.path, scn.airspeed, scn.look_ahead, device=device, backend=backend, seed=seed)
    if variant in HOST_FILTERED and m._kernel is not None:
        from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel  # noqa: PLC0415

        m._kernel = FusedMPPIKernel(m, smoothing="host")
        m._kernel.reset()
    # A state approaching the sharp corner, so targets switch segments inside the horizon.
    state, target = (26.0, 12.0, float(scn.path.heading[1])), TargetState(1, 16.0)
    return m, state, target


LAST = {}  # the last _median_ms call's fastest iteration (ms): the uncontended time on a shared machine


def _median_ms(fn, iters, warmup):
    for _ in range(warmup):
        fn()
    times, cpu = [], []
    for _ in range(iters):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    LAST["min_ms"] = min(times) * 1e3
    LAST["cpu_ms"] = statistics.median(cpu) * 1e3  # CPU time of all threads: load-independent
    return statistics.median(times) * 1e3


def bench(K, N, device="cpu", backend="auto", iters=200, warmup=20, control_dt=0.05, threads=None, variant="plain"):
    """Median ms per ``MPPI.command()`` (one iteration) for one (K, N), backend and variant."""
    m, state, target = _controller(K, N, device, backend, control_dt, variant=variant)
    if m.backend != backend and backend != "auto":
        raise SystemExit(f"variant {variant}: backend {backend} ran {m.backend} ({m.fallback_reason})")
    if threads and m._jit is not None:
        m._jit.threads = threads
    return _median_ms(lambda: m.command(state, target), iters, warmup)


def profile_jit(K, N, control_dt, iters=100, threads=None):
    """Where the JIT backend's time goes: the kernel with parts switched off (same inputs).

    Returns CPU ms of all threads (medians of ``time.process_time``, so another process's load
    does not enter): ``command`` (MPPI.command), ``kernel`` (the fused iteration + combine),
    and the parts by difference: ``noise`` (Philox + Box-Muller vs reading noise from memory),
    ``costs`` (the stage-cost terms), ``target`` (the target rule), ``update`` (P_b and the
    combine), ``kinematics+rest`` (what is left: clip, du, exact arc with sincos, the completion
    mask, sums), ``host`` (command minus kernel: parameters, prediction, result, shift).
    """
    import numpy as np  # noqa: PLC0415

    from mppi_guidance_ros.core import mppi_jit as mj  # noqa: PLC0415

    m, state, target = _controller(K, N, "cpu", "jit", control_dt)
    threads = threads or m._jit.threads
    m._jit.threads = threads
    fp, ip, geo = mj.build_parameters(m, state, target, (0.0, 0.0), 0)
    noise = np.random.default_rng(0).normal(0.0, m.config.noise_sigma, (N, K))
    S = np.empty(K)
    part = np.empty(((K + mj.LANES - 1) // mj.LANES, N + 4))
    d2 = np.zeros((1, 1))
    vg = np.zeros(1)   # no cost-to-go grid (g_nx = 0)
    u = np.zeros(N)
    u_new, stats = np.empty(N), np.empty(3)

    def kern(fp_, ip_, ext=d2, combine=True):
        def f():
            mj.run_iteration(fp_, ip_, geo, vg, u, ext, S, part, d2, d2, d2, threads)
            if combine:
                mj._combine(part, u, m.config.lambda_, K, u_new, stats)
        return f

    ext = ip.copy()
    ext[mj.IP_SLOT["ext_noise"]] = 1
    nocost = fp.copy()
    for n in ("w_path", "w_target", "w_head", "w_purs", "w_ctrl", "w_term", "ko_pen", "w_prog"):
        nocost[mj.FP_SLOT[n]] = 0.0
    ext_notarget = ext.copy()
    ext_notarget[mj.IP_SLOT["prof"]] = 1
    ext_noupd = ext.copy()
    ext_noupd[mj.IP_SLOT["prof"]] = 2
    w = 10

    def cpu_ms(fn):  # CPU time of all threads (median): independent of other processes' load
        _median_ms(fn, iters, w)
        return LAST["cpu_ms"]

    t = {"command": cpu_ms(lambda: m.command(state, target)),
         "kernel": cpu_ms(kern(fp, ip)),
         "ext": cpu_ms(kern(fp, ext, noise)),
         "ext_nocost": cpu_ms(kern(nocost, ext, noise)),
         "ext_nocost_notarget": cpu_ms(kern(nocost, ext_notarget, noise)),
         "ext_nocost_noupdate": cpu_ms(kern(nocost, ext_noupd, noise, combine=False))}
    return {"command": t["command"], "kernel": t["kernel"],
            "noise": t["kernel"] - t["ext"], "costs": t["ext"] - t["ext_nocost"],
            "target": t["ext_nocost"] - t["ext_nocost_notarget"],
            "update": t["ext_nocost"] - t["ext_nocost_noupdate"],
            "kinematics+rest": t["ext_nocost_notarget"] - (t["ext_nocost"] - t["ext_nocost_noupdate"]),
            "host": t["command"] - t["kernel"]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"))
    p.add_argument("--backends", default=None,
                   help="comma-separated backends run side by side (default: array,jit on the CPU, kernel on CUDA)")
    p.add_argument("--samples", default="128,1024,4096,16384", help="comma-separated K values")
    p.add_argument("--horizons", default="20,100", help="comma-separated N values")
    p.add_argument("--threads", default=None, help="JIT backend: comma-separated thread counts (default: numba's)")
    p.add_argument("--iters", type=int, default=200)
    p.add_argument("--cost", default="pursuit", help="stage cost preset: pursuit (eq. 12, default), complex (eq. 13), "
                   "robust, ...")
    p.add_argument("--profile", action="store_true", help="break the JIT backend's time down (K=4096,N=100 and "
                   "K=1024,N=20)")
    p.add_argument("--variants", default="plain", help="comma-separated variants of the iteration run side by side "
                   f"per backend: {', '.join(VARIANTS)} (default: plain)")
    p.add_argument("--json", help="write the results here")
    a = p.parse_args(argv)
    COST["name"] = a.cost
    device = resolve_device(a.device, log=lambda m: print(m, file=sys.stderr))
    backends = a.backends.split(",") if a.backends else (["kernel"] if device == "cuda" else ["array", "jit"])
    info = {"device": device, "cost": a.cost, "machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version(), "load_before": os.getloadavg(), "results": []}
    try:
        import numpy  # noqa: PLC0415

        info["numpy"] = numpy.__version__
    except ImportError:  # pragma: no cover
        pass
    threads = [None]
    if "jit" in backends:
        from mppi_guidance_ros.core import mppi_jit  # noqa: PLC0415

        t0 = time.perf_counter()
        info["jit_compile_or_load_s"] = mppi_jit.compile_kernel()
        info["jit_first_mppi_s"] = time.perf_counter() - t0
        import numba  # noqa: PLC0415

        info["numba"] = numba.__version__
        info["jit_threads"] = mppi_jit.default_threads()
        info["numba_cache_dir"] = os.environ.get("NUMBA_CACHE_DIR", "")
        if a.threads:
            threads = [int(v) for v in a.threads.split(",")]
        print(f"numba {numba.__version__}: compile or cache load {info['jit_compile_or_load_s']:.2f} s, "
              f"{info['jit_threads']} threads by default (cache {info['numba_cache_dir']})")
    variants = a.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            p.error(f"--variants: unknown variant {v!r} (expected {', '.join(VARIANTS)})")
    info["variants"] = {v: {"mppi": VARIANTS[v][0], "cost": VARIANTS[v][1]} for v in variants}
    cols = []
    for b in backends:
        for th in (threads if b == "jit" else [None]):
            for v in variants:
                cols.append((b, th, v))
    names = [(b if th is None else f"{b}/{th}t") + ("" if v == "plain" and len(variants) == 1 else f"/{v}")
             for b, th, v in cols]
    print(f"MPPI iteration, {a.cost} cost, median ms of {a.iters} after warm-up ({device}, {info['machine']}, "
          f"{info['cores']} cores, load {info['load_before'][0]:.2f}):")
    hdr = f"{'K':>7s} {'N':>4s} " + " ".join(f"{n:>11s}" for n in names)
    if len(cols) > 1:
        hdr += f" {'speed-up':>9s} " + " ".join(f"{'ns/ss ' + n:>14s}" for n in names)
    print(hdr)
    for n in (int(v) for v in a.horizons.split(",")):
        dt = 0.01 if n >= 100 else 0.05
        for k in (int(v) for v in a.samples.split(",")):
            row = {"K": k, "N": n, "control_dt": dt, "ms_per_iteration": {}, "min_ms": {}, "cpu_ms": {}}
            for (b, th, v), name in zip(cols, names):
                iters = a.iters if k * n <= 500_000 else max(20, a.iters // 10)
                if b == "array":
                    iters = max(20, iters // 4) if k * n > 100_000 else iters
                ms = bench(k, n, device, b, iters=iters, warmup=max(3, min(20, iters // 5)), control_dt=dt,
                           threads=th, variant=v)
                row["ms_per_iteration"][name] = ms
                row["min_ms"][name] = LAST["min_ms"]
                row["cpu_ms"][name] = LAST["cpu_ms"]
            row["ns_per_sample_step"] = {nm: v * 1e6 / (k * n) for nm, v in row["ms_per_iteration"].items()}
            info["results"].append(row)
            vals = [row["ms_per_iteration"][nm] for nm in names]
            line = f"{k:7d} {n:4d} " + " ".join(f"{v:11.3f}" for v in vals)
            if len(cols) > 1:
                line += f" {vals[0] / vals[-1]:8.1f}x " + " ".join(
                    f"{row['ns_per_sample_step'][nm]:14.1f}" for nm in names)
            line += ("   (min " + " ".join(f"{row['min_ms'][nm]:.3f}" for nm in names) + "; cpu-ms "
                     + " ".join(f"{row['cpu_ms'][nm]:.3f}" for nm in names) + f"; load {os.getloadavg()[0]:.1f})")
            print(line, flush=True)
    if a.profile and "jit" in backends:
        info["profile"] = []
        print("\nJIT backend, where the time goes (CPU ms, medians; parts by switching them off):")
        for k, n, dt in ((4096, 100, 0.01), (1024, 20, 0.05)):
            for th in threads:
                prof = profile_jit(k, n, dt, iters=max(30, a.iters // 2), threads=th)
                info["profile"].append({"K": k, "N": n, "threads": th, **prof})
                print(f"  K={k} N={n}" + (f" threads={th}" if th else "") + ": "
                      + ", ".join(f"{key} {v:.3f}" for key, v in prof.items()), flush=True)
    info["load_after"] = os.getloadavg()
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(info, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
