#!/usr/bin/env python3
"""GPU MPPI benchmark (docs/PERFORMANCE.md, "GPU MPPI"): the fused kernel over a K x N grid, variants, the CuPy array
backend, the closed-loop runs and the machine's ceilings. Writes JSON + markdown.

    bash benchmarks/run_gpu_bench.sh [OUTDIR]           # on the device (one command)
    python3 benchmarks/bench_gpu.py --out DIR [--quick]
    python3 benchmarks/bench_gpu.py --plot DIR/gpu_bench.json --png docs/gpu_scaling.png

Timing: CUDA events around the device work of one control step (the CUDA graph: inputs in,
one fused kernel per MPPI iteration, N + 3 floats out), warm-up first, median of >= 200
steps; also events around the kernel alone and the host wall time of ``MPPI.command()``
(launch, wait, read back, predicted trajectory on the host). Trapezoid path, pursuit cost,
a state approaching the 117-degree corner at (30, 20) so the virtual targets switch segments inside
the horizon.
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

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mppi_guidance_ros.core import load_scenario  # noqa: E402
from mppi_guidance_ros.core.mppi import MPPI  # noqa: E402
from mppi_guidance_ros.core.path import TargetState  # noqa: E402

GRID_K = (128, 1024, 4096, 16384, 65536, 262144, 1048576)
GRID_N = (20, 100)
CONTROL_DT = {20: 0.05, 100: 0.01}  # the paper's two settings (fast preset, paper preset)


def _scenario():
    scn = load_scenario("trapezoid_pursuit", preset="paper")
    return scn, scn.run("mppi_lambda_1000")


def _state(scn):
    # Approaching the sharp corner (as benchmarks/bench_mppi.py).
    return (26.0, 12.0, float(scn.path.heading[1])), TargetState(1, 16.0)


def make(K, N, backend="kernel", device="cuda", seed=0, **kernel_kw):
    scn, run = _scenario()
    cfg = replace(run.mppi, samples=K, horizon=N, control_dt=CONTROL_DT.get(N, run.mppi.control_dt))
    m = MPPI(cfg, run.cost, scn.path, scn.airspeed, scn.look_ahead, device=device, seed=seed, backend=backend)
    if backend == "kernel" and kernel_kw:
        from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel

        m._kernel = FusedMPPIKernel(m, **kernel_kw)
        m._kernel.reset()
    return scn, m


def time_kernel(K, N, iters=200, warmup=30, **kernel_kw):
    """Per-step medians [ms]: events around the step (graph), events around one kernel, host wall."""
    import cupy as cp

    scn, m = make(K, N, **kernel_kw)
    k = m._kernel
    state, target = _state(scn)
    wind = (0.0, 0.0)
    for _ in range(warmup):
        m.command(state, target, wind)
    st = k._stream
    ev = [(cp.cuda.Event(), cp.cuda.Event()) for _ in range(iters)]
    for e0, e1 in ev:
        e0.record(st)
        k.launch_step(state, target, wind)
        e1.record(st)
        k.finish_step()
    step = [cp.cuda.get_elapsed_time(e0, e1) for e0, e1 in ev]
    # The kernel alone (no copies): a graph of R back-to-back launches, events around each replay.
    R = 20
    inp, res_ptr = k.step_pointers()
    with st:
        st.begin_capture()
        for _ in range(R):
            k._launch(k.mode, k._U, k._noise_buf, k._S, k._S, res_ptr, 0, 0, inp)
        g = st.end_capture()
    g.launch(st)
    reps = max(10, iters // 4)
    for e0, e1 in ev[:reps]:
        e0.record(st)
        g.launch(st)
        e1.record(st)
    st.synchronize()
    kern = [cp.cuda.get_elapsed_time(e0, e1) / R for e0, e1 in ev[:reps]]
    k.reset()
    for _ in range(warmup):
        m.command(state, target, wind)
    wall = []
    for _ in range(iters):
        t0 = time.perf_counter()
        m.command(state, target, wind)
        wall.append((time.perf_counter() - t0) * 1e3)
    # Throughput: 50 steps back to back without waiting in between (amortised launch).
    t0 = time.perf_counter()
    for _ in range(50):
        k.launch_step(state, target, wind)
        k.finish_step()
    thr = (time.perf_counter() - t0) / 50 * 1e3
    res = m.command(state, target, wind)
    fn = k._fn[k.mode]
    attrs = {}
    for name in ("num_regs", "local_size_bytes", "max_threads_per_block"):
        try:
            attrs[name] = int(fn.attributes[name]) if hasattr(fn, "attributes") else int(getattr(fn, name))
        except Exception:
            pass
    return {"attrs": attrs, "K": K, "N": N, "step_ms": statistics.median(step), "step_p10_ms": float(np.percentile(step, 10)),
            "step_p90_ms": float(np.percentile(step, 90)), "kernel_ms": statistics.median(kern),
            "command_wall_ms": statistics.median(wall), "loop_ms": thr, "iters": iters,
            "block": k.block, "group": k.group, "graph": k.use_graph, "zero_copy": k.zero_copy, "noise": k.noise, "fast_math": k.fast_math,
            "ess": res.ess, "finite": bool(np.isfinite(res.accel))}


def time_array(K, N, device="cuda", iters=20, warmup=3):
    """Host wall per MPPI.command() of the array backend (NumPy code path) [ms]."""
    scn, m = make(K, N, backend="array", device=device)
    state, target = _state(scn)
    for _ in range(warmup):
        m.command(state, target)
    wall = []
    for _ in range(iters):
        t0 = time.perf_counter()
        m.command(state, target)
        if device == "cuda":
            import cupy as cp

            cp.cuda.Device().synchronize()
        wall.append((time.perf_counter() - t0) * 1e3)
    return {"K": K, "N": N, "device": device, "command_wall_ms": statistics.median(wall), "iters": iters}


def closed_loop(preset, device, backend, seed=0):
    from mppi_guidance_ros.core.runner import run_closed_loop

    scn = load_scenario("trapezoid_pursuit", preset=preset)
    run = scn.run("mppi_lambda_1000")
    r = run_closed_loop(scn, run, device=device, seed=seed, backend=backend)
    steps = len(r.series["t"])
    period = max(1, int(round(run.mppi.control_dt / scn.sim_dt)))
    ctrl = -(-steps // period)
    return {"preset": preset, "device": device, "backend": backend, "K": run.mppi.samples, "N": run.mppi.horizon,
            "control_dt": run.mppi.control_dt, "wall_s": r.wall_time_s, "sim_steps": steps, "control_steps": ctrl,
            "wall_per_control_step_ms": r.wall_time_s / ctrl * 1e3,
            "wall_10s_equiv_s": r.wall_time_s / steps * round(scn.duration / scn.sim_dt),
            "cost_sum": r.cost_sum, "completed": r.completed, "time_to_complete": r.time_to_complete,
            "mppi_ms_median": r.mppi_ms_per_iteration}


def ceilings():
    """Device-to-device copy bandwidth, fp32 FMA rate, empty-kernel launch and graph replay [us]."""
    import cupy as cp

    out = {}
    n = 1 << 28  # 1 GiB of float32
    a = cp.ones(n, dtype=cp.float32)
    b = cp.empty_like(a)
    for _ in range(3):
        cp.copyto(b, a)
    e0, e1 = cp.cuda.Event(), cp.cuda.Event()
    e0.record()
    for _ in range(10):
        cp.copyto(b, a)
    e1.record()
    e1.synchronize()
    out["copy_GBps"] = 2 * a.nbytes * 10 / (cp.cuda.get_elapsed_time(e0, e1) * 1e-3) / 1e9
    del a, b
    fma = cp.RawKernel(r"""
    extern "C" __global__ void fma_rate(float* o, int n) {
      float a = threadIdx.x * 1e-3f, b = 1.0001f, c0 = 0.5f, c1 = 0.25f, c2 = 0.125f, c3 = 0.0625f;
      for (int i = 0; i < n; ++i) {
        c0 = fmaf(a, b, c0); c1 = fmaf(a, b, c1); c2 = fmaf(a, b, c2); c3 = fmaf(a, b, c3);
        a = fmaf(c0, 1e-7f, a); b = fmaf(c1, 1e-7f, b); c2 = fmaf(c3, 1e-7f, c2); c3 = fmaf(c2, 1e-7f, c3);
      }
      o[blockIdx.x * blockDim.x + threadIdx.x] = a + b + c0 + c1 + c2 + c3;
    }""", "fma_rate")
    sms = cp.cuda.runtime.getDeviceProperties(0)["multiProcessorCount"]
    blocks, threads, loops = sms * 16, 256, 4096
    o = cp.empty(blocks * threads, dtype=cp.float32)
    fma((blocks,), (threads,), (o, np.int32(loops)))
    e0.record()
    fma((blocks,), (threads,), (o, np.int32(loops)))
    e1.record()
    e1.synchronize()
    flops = 2 * 8 * loops * blocks * threads
    out["fp32_fma_TFLOPs"] = flops / (cp.cuda.get_elapsed_time(e0, e1) * 1e-3) / 1e12
    empty = cp.RawKernel('extern "C" __global__ void nop() {}', "nop")
    st = cp.cuda.Stream(non_blocking=True)
    with st:
        for _ in range(10):
            empty((1,), (32,), ())
    st.synchronize()
    t0 = time.perf_counter()
    with st:
        for _ in range(1000):
            empty((1,), (32,), ())
    st.synchronize()
    out["launch_host_us"] = (time.perf_counter() - t0) / 1000 * 1e6
    t = []
    for _ in range(200):
        t0 = time.perf_counter()
        with st:
            empty((1,), (32,), ())
        st.synchronize()
        t.append(time.perf_counter() - t0)
    out["launch_sync_roundtrip_us"] = statistics.median(t) * 1e6
    with st:
        st.begin_capture()
        empty((1,), (32,), ())
        g = st.end_capture()
    t = []
    for _ in range(200):
        t0 = time.perf_counter()
        g.launch(st)
        st.synchronize()
        t.append(time.perf_counter() - t0)
    out["graph_sync_roundtrip_us"] = statistics.median(t) * 1e6
    return out


def device_info():
    import cupy as cp

    p = cp.cuda.runtime.getDeviceProperties(0)
    name = p["name"].decode() if isinstance(p["name"], bytes) else str(p["name"])
    return {"card": name, "sms": p["multiProcessorCount"], "clock_khz": p.get("clockRate"),
            "l2_bytes": p.get("l2CacheSize"), "cc": f"{p['major']}.{p['minor']}",
            "cupy": cp.__version__, "cuda_runtime": cp.cuda.runtime.runtimeGetVersion(),
            "driver": cp.cuda.runtime.driverGetVersion(), "python": platform.python_version(),
            "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count()}


def markdown(d) -> str:
    L = [f"### {d['info']['card']} (CuPy {d['info']['cupy']}, CUDA runtime {d['info']['cuda_runtime']})", ""]
    L += ["Fused kernel, one MPPI iteration per control step; medians of "
          f"{d['grid'][0]['iters'] if d.get('grid') else '?'} steps [ms].", "",
          "| K | N | step (GPU, events) | kernel alone | `MPPI.command()` wall | lanes/sample | block |",
          "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in d.get("grid", []):
        L.append(f"| {r['K']:,} | {r['N']} | {r['step_ms']:.4f} | {r['kernel_ms']:.4f} | "
                 f"{r['command_wall_ms']:.4f} | {r.get('group', 1)} | {r['block']} |")
    if d.get("groups"):
        L += ["", "Lanes per sample (G) and block size [ms, GPU step / kernel alone]:", "",
              "| K | N | G | block | step | kernel |", "|---:|---:|---:|---:|---:|---:|"]
        for r in d["groups"]:
            L.append(f"| {r['K']:,} | {r['N']} | {r['group']} | {r['block']} | {r['step_ms']:.4f} | "
                     f"{r['kernel_ms']:.4f} |")
    if d.get("variants"):
        L += ["", "Variants (N = 100) [ms, GPU step / kernel / wall]:", "",
              "| K | variant | step | kernel | wall |", "|---:|---|---:|---:|---:|"]
        for r in d["variants"]:
            L.append(f"| {r['K']:,} | {r['variant']} | {r['step_ms']:.4f} | {r['kernel_ms']:.4f} | "
                     f"{r['command_wall_ms']:.4f} |")
    if d.get("array"):
        L += ["", "Array backend (the NumPy code path), host wall per `MPPI.command()` [ms]:", "",
              "| K | N | device | wall |", "|---:|---:|---|---:|"]
        for r in d["array"]:
            L.append(f"| {r['K']:,} | {r['N']} | {r['device']} | {r['command_wall_ms']:.3f} |")
    if d.get("closed_loop"):
        L += ["", "Closed loop through the core runner (`run_closed_loop`, trapezoid_pursuit, mppi_lambda_1000):",
              "", "| preset | K | N | backend | control steps | wall [s] | ms / control step | 10-s equivalent [s] "
              "| cost | completed |", "|---|---:|---:|---|---:|---:|---:|---:|---:|---|"]
        for r in d["closed_loop"]:
            L.append(f"| {r['preset']} | {r['K']} | {r['N']} | {r['device']}/{r['backend']} | "
                     f"{r['control_steps']} | {r['wall_s']:.3f} | {r['wall_per_control_step_ms']:.3f} | "
                     f"{r['wall_10s_equiv_s']:.3f} | {r['cost_sum']:.0f} | {r['completed']} |")
    if d.get("ceilings"):
        c = d["ceilings"]
        L += ["", "Ceilings measured on this card: " + ", ".join(f"{k} = {v:.4g}" for k, v in c.items())]
    return "\n".join(L) + "\n"


def plot(json_path, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(json_path) as fh:
        d = json.load(fh)
    fig, ax = plt.subplots(1, 2, figsize=(12, 6.2))
    for n, mk in zip(GRID_N, ("o", "s")):
        rows = sorted((r for r in d["grid"] if r["N"] == n), key=lambda r: r["K"])
        ks = [r["K"] for r in rows]
        ax[0].loglog(ks, [r["step_ms"] for r in rows], mk + "-", label=f"fused kernel, N={n} (GPU step)")
        ax[0].loglog(ks, [r["command_wall_ms"] for r in rows], mk + ":", alpha=0.6,
                     label=f"fused kernel, N={n} (MPPI.command wall)")
        ax[1].semilogx(ks, [r["step_ms"] * 1e6 / (r["K"] * r["N"]) for r in rows], mk + "-", label=f"N={n}")
    arr = d.get("array", [])
    for n, mk in zip(GRID_N, ("o", "s")):
        rows = sorted((r for r in arr if r["N"] == n and r["device"] == "cuda"), key=lambda r: r["K"])
        if rows:
            ax[0].loglog([r["K"] for r in rows], [r["command_wall_ms"] for r in rows], mk + "--", color="gray",
                         label=f"CuPy array backend, N={n}")
    # Anchors (other hardware, other code) and the performance goals, as markers.
    ax[0].scatter([4096, 1024], [25.0, 25.0], marker="v", color="tab:purple", zorder=5,
                  label="paper: 25 ms / control step (RTX 3090; K=4096 N=100 and K=1024 N=20)")
    ax[0].scatter([4096], [0.17], marker="D", color="tab:red", zorder=5, label="MPPI-Generic K=4096 N=100 (RTX 4090)")
    ax[0].scatter([4096], [4.0], marker="P", color="tab:brown", zorder=5, label="PyTorch MPPI stacks (~4 ms)")
    ax[0].scatter([4096, 1048576], [0.1, 5.0], marker="*", s=120, color="gold", edgecolor="k", zorder=6,
                  label="goals on one H100 (N=100)")
    ax[0].set_xlabel("samples K")
    ax[0].set_ylabel("ms per MPPI iteration")
    ax[0].set_title(f"time per iteration - {d['info']['card']}")
    ax[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    ax[0].grid(True, which="both", alpha=0.3)
    ax[1].set_xlabel("samples K")
    ax[1].set_ylabel("ns per sample-step (GPU step time / K N)")
    ax[1].set_title("GPU time per sample-step (latency- -> throughput-bound)", fontsize=10)
    ax[1].set_yscale("log")
    ax[1].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    ax[1].grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=130)
    print(f"wrote {png}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/gpu_bench")
    p.add_argument("--quick", action="store_true", help="a short smoke run (few sizes, 50 steps)")
    p.add_argument("--iters", type=int, default=200)
    p.add_argument("--skip-slow", action="store_true", help="skip the paper-preset runs of the array backend (~70 s)")
    p.add_argument("--sections", default="info,ceilings,grid,variants,groups,array,closed_loop")
    p.add_argument("--plot", help="render a plot from this JSON instead of benchmarking")
    p.add_argument("--png", default="docs/gpu_scaling.png")
    p.add_argument("--profile", metavar="K,N", help="run 10 control steps of this size (for ncu) and exit")
    a = p.parse_args(argv)
    if a.plot:
        plot(a.plot, a.png)
        return 0
    if a.profile:
        k, n = (int(v) for v in a.profile.split(","))
        scn, m = make(k, n)
        state, target = _state(scn)
        for _ in range(10):
            m.command(state, target)
        return 0
    os.makedirs(a.out, exist_ok=True)
    sections = set(a.sections.split(","))
    d = {"info": device_info()}
    print(json.dumps(d["info"]), flush=True)
    jpath = os.path.join(a.out, "gpu_bench.json")

    def save():
        with open(jpath, "w") as fh:
            json.dump(d, fh, indent=1)
        with open(os.path.join(a.out, "gpu_bench.md"), "w") as fh:
            fh.write(markdown(d))

    def guarded(name, fn):
        t0 = time.perf_counter()
        try:
            fn()
        except Exception as exc:  # keep the other sections
            import traceback

            traceback.print_exc()
            d.setdefault("errors", []).append(f"{name}: {type(exc).__name__}: {exc}")
        print(f"[{name}] {time.perf_counter() - t0:.1f} s", flush=True)
        save()

    iters = 50 if a.quick else max(200, a.iters)
    ks = (1024, 4096, 65536, 1048576) if a.quick else GRID_K
    if "ceilings" in sections:
        guarded("ceilings", lambda: d.__setitem__("ceilings", ceilings()))

    def grid():
        d["grid"] = []
        for n in GRID_N:
            for k in ks:
                r = time_kernel(k, n, iters=iters)
                d["grid"].append(r)
                print(f"K={k:8d} N={n:4d} step {r['step_ms']:.4f} ms kernel {r['kernel_ms']:.4f} ms "
                      f"wall {r['command_wall_ms']:.4f} ms loop {r['loop_ms']:.4f} ms block {r['block']}", flush=True)

    if "grid" in sections:
        guarded("grid", grid)

    def variants():
        d["variants"] = []
        vk = (4096, 1048576) if a.quick else (4096, 65536, 1048576)
        opts = [("default", {}), ("no graph", {"graph": False}), ("result by copy node", {"zero_copy": "none"}),
                ("inputs + result zero-copy", {"zero_copy": "all"}),
                ("no graph, copy nodes", {"graph": False, "zero_copy": "none"}), ("stored noise (G=1)", {"noise": "stored"}),
                ("fast sincos", {"fast_math": True})] + [(f"G=1 block {b}", {"block": b, "group": 1})
                                                         for b in (64, 128, 256, 512)]
        for k in vk:
            for name, kw in opts:
                r = time_kernel(k, 100, iters=iters, **kw)
                r["variant"] = name
                d["variants"].append(r)
                print(f"K={k:8d} {name:14s} step {r['step_ms']:.4f} kernel {r['kernel_ms']:.4f} "
                      f"wall {r['command_wall_ms']:.4f}", flush=True)

    if "variants" in sections:
        guarded("variants", variants)

    def groups():
        d["groups"] = []
        gk = (128, 1024, 4096, 16384, 65536)
        for n in GRID_N:
            for k in gk:
                for g in (1, 2, 4, 8, 16, 32):
                    for blk in ((128, 256) if g > 1 else (128,)):
                        r = time_kernel(k, n, iters=iters, group=g, block=blk)
                        d["groups"].append(r)
                        print(f"K={k:8d} N={n:4d} group {g:2d} block {blk}: step {r['step_ms']:.4f} "
                              f"kernel {r['kernel_ms']:.4f} wall {r['command_wall_ms']:.4f}", flush=True)

    if "groups" in sections:
        guarded("groups", groups)

    def array():
        d["array"] = []
        for n in GRID_N:
            for k in ((1024, 4096) if a.quick else (1024, 4096, 65536, 262144)):
                r = time_array(k, n, "cuda", iters=5 if a.quick else 20)
                d["array"].append(r)
                print(f"array cuda K={k} N={n}: {r['command_wall_ms']:.3f} ms", flush=True)
            for k in (1024, 4096):
                r = time_array(k, n, "cpu", iters=5 if a.quick else 20)
                d["array"].append(r)
                print(f"array cpu  K={k} N={n}: {r['command_wall_ms']:.3f} ms", flush=True)

    if "array" in sections:
        guarded("array", array)

    def loops():
        d["closed_loop"] = []
        closed_loop("fast", "cuda", "kernel")  # warm-up: compile, graph capture
        runs = [("paper", "cuda", "kernel"), ("fast", "cuda", "kernel"), ("paper", "cuda", "kernel"),
                ("fast", "cpu", "array"), ("fast", "cuda", "array")]
        if not (a.quick or a.skip_slow):
            runs += [("paper", "cpu", "array"), ("paper", "cuda", "array")]
        for preset, dev, be in runs:
            r = closed_loop(preset, dev, be)
            d["closed_loop"].append(r)
            print(f"closed loop {preset} {dev}/{be}: wall {r['wall_s']:.3f} s, {r['control_steps']} control steps, "
                  f"{r['wall_per_control_step_ms']:.3f} ms/step, 10-s equiv {r['wall_10s_equiv_s']:.3f} s, "
                  f"cost {r['cost_sum']:.0f}, completed {r['completed']}", flush=True)

    if "closed_loop" in sections:
        guarded("closed_loop", loops)
    save()
    print(markdown(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
