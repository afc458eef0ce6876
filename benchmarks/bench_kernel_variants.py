#!/usr/bin/env python3
"""A/B variants of the one-thread-per-sample kernels at large M x K (docs/PERFORMANCE.md, "Kernel
throughput"): the batched campaign kernel (``mppi_batched``) and the single-flight ``mppi_iter``,
each variant built from the same source with other macros (``mppi_fused.cu``'s header lists
them), all timed in one process, interleaved round by round, medians of CUDA-event times.

    python3 benchmarks/bench_kernel_variants.py --out DIR [--old DIR_WITH_OLD_SOURCES] [--quick]
    python3 benchmarks/bench_kernel_variants.py --ncu NAME    # one variant, a few launches (for ncu)

``--old DIR``: ``mppi_fused.cu`` / ``mppi_batched.cu`` of an earlier commit: its batched kernel
(extern "C" ``mppi_batched``, noise regenerated) and its ``mppi_iter<0>`` are timed beside the
current ones and their results compared with the current source's ``MPPI_ROT=0 MPPI_SEGREG=0``
regenerating variant (they differ by float32 rounding: the current source has the saturated samples,
the ``track`` reference and the term-mask guards around the costs).

Problem: trapezoid, eq. 12 (pursuit) cost, run ``mppi_lambda_1000``, N = 100, a state approaching
the second corner, (30, 20) (segment switches inside the horizon), per-flight states spread slightly.
Correctness: every variant's control sequences after the warm-up step and 3 control steps are
compared with the reference variant's (the same Philox noise; float32 rounding differs only).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mppi_guidance_ros.core.campaign.spec import mppi_config  # noqa: E402
from mppi_guidance_ros.core.scenario import load_scenario  # noqa: E402

RUN = "mppi_lambda_1000"
PURSUIT_TERMS = "MPPI_TERMS=24"  # MPPI_T_PURS | MPPI_T_CTRL: the terms eq. 12's cost has

# name: (defines, keep, block, fast_math)
BATCHED = {
    "regen_rot0": (("MPPI_ROT=0", "MPPI_SEGREG=0"), False, 128, False),
    "regen_rot1": ((), False, 128, False),
    "keep_rot0": (("MPPI_ROT=0", "MPPI_SEGREG=0"), True, 128, False),
    "keep_rot1": ((), True, 128, False),
    "keep_rot1_b64": ((), True, 64, False),
    "keep_rot1_b256": ((), True, 256, False),
    "keep_rot1_terms": ((PURSUIT_TERMS,), True, 128, False),
    "keep_rot1_fast": ((), True, 128, True),
    "keep_rot1_terms_fast": ((PURSUIT_TERMS,), True, 128, True),
    "regen_rot1_terms": ((PURSUIT_TERMS,), False, 128, False),
    "regen_rot1_lb6": (("MPPI_LB_THREADS=128", "MPPI_MIN_BLOCKS=6"), False, 128, False),
    "regen_rot1_terms_lb6": ((PURSUIT_TERMS, "MPPI_LB_THREADS=128", "MPPI_MIN_BLOCKS=6"), False, 128, False),
    "regen_rot1_terms_lb8_fast": ((PURSUIT_TERMS, "MPPI_LB_THREADS=128", "MPPI_MIN_BLOCKS=8"), False, 128, True),
    "keep_rot1_noseg": (("MPPI_SEGREG=0",), True, 128, False),
    "keep_rot1_unroll": (("MPPI_UNROLL4=1",), True, 128, False),
    "keep_rot1_terms_unroll": ((PURSUIT_TERMS, "MPPI_UNROLL4=1"), True, 128, False),
    "regen_rot1_terms_unroll_lb6": ((PURSUIT_TERMS, "MPPI_UNROLL4=1", "MPPI_LB_THREADS=128", "MPPI_MIN_BLOCKS=6"),
                                    False, 128, False),
    "keep_rot1_terms_unroll_fast": ((PURSUIT_TERMS, "MPPI_UNROLL4=1"), True, 128, True),
}
# A "rot1" variant names MPPI_ROT=1 and MPPI_SEGREG=1 (the source's defaults) unless it
# names them itself, so the table means the same against an older source.
for _n, (_d, *_rest) in list(BATCHED.items()):
    if "rot1" in _n:
        _named = {x.split("=")[0] for x in _d}
        BATCHED[_n] = (tuple(x for x in ("MPPI_ROT=1", "MPPI_SEGREG=1") if x.split("=")[0] not in _named) + _d,
                       *_rest)
QUICK = ("regen_rot0", "keep_rot1", "keep_rot1_terms")


def _problem(M, K):
    scn = load_scenario("trapezoid_pursuit", preset="paper")
    run = scn.run(RUN)
    cfg = mppi_config(run.mppi, {"samples": K})
    st = np.tile([26.0, 12.0, float(scn.path.heading[1])], (M, 1)) + np.linspace(0, 1, M)[:, None] * 0.1
    return scn, run, cfg, st, np.ones(M, int), np.full(M, 16.0), np.zeros((M, 2))


def _spread(d, flights):
    """How far a variant's control sequences are from the reference's: the median |du| and the share of
    flights whose largest |du| is over 0.1 m/s^2. One flight that takes the other side of a bimodal
    corner decision after a float32 rounding difference sets the maximum, not the typical difference."""
    per = np.asarray(d, float).reshape(flights, -1).max(axis=1)
    return {"median_abs_diff_u": float(np.median(d)), "flights_over_0.1": float(np.mean(per > 0.1))}


def _old_batched_fn(old_dir):
    import cupy as cp

    from mppi_guidance_ros.core.fused_params import compile_options

    src = open(os.path.join(old_dir, "mppi_fused.cu")).read() + "\n" + open(os.path.join(old_dir, "mppi_batched.cu")).read()
    mod = cp.RawModule(code=src, options=compile_options(False))
    return mod.get_function("mppi_batched")


def _old_iter_fn(old_dir):
    import cupy as cp

    from mppi_guidance_ros.core.fused_params import compile_options

    src = open(os.path.join(old_dir, "mppi_fused.cu")).read()
    mod = cp.RawModule(code=src, options=compile_options(False), name_expressions=["mppi_iter<0>"])
    return mod.get_function("mppi_iter<0>")


def build_batched(name, M, K, old_dir=None):
    from mppi_guidance_ros.core.campaign.batched_cuda import CudaBatchedMPPI

    scn, run, cfg, *_ = _problem(M, K)
    if name == "old":
        b = CudaBatchedMPPI([cfg] * M, list(range(M)), run.cost, scn.path, scn.airspeed, scn.look_ahead,
                            block=128, keep=False, defines=("MPPI_ROT=0", "MPPI_SEGREG=0"), specialize=False)
        b._fn = _old_batched_fn(old_dir)
        return b
    defines, keep, block, fast = BATCHED[name]
    return CudaBatchedMPPI([cfg] * M, list(range(M)), run.cost, scn.path, scn.airspeed, scn.look_ahead,
                           block=block, keep=keep, defines=defines, fast_math=fast, specialize=False)


def batched_ab(names, M, K, rounds, steps, old_dir=None):
    import cupy as cp

    _, _, cfg, st, seg, s, w = _problem(M, K)
    idx = np.arange(M)
    objs, seqs, times = {}, {}, {}
    for n in names:
        t = time.perf_counter()
        b = build_batched(n, M, K, old_dir)
        regs = int(b._fn.num_regs) if hasattr(b._fn, "num_regs") else -1
        b.command(idx, st, seg, s, w, first=True)
        for _ in range(3):
            b.command(idx, st, seg, s, w, first=False)
        seqs[n] = b.U
        b.time_kernels = True
        objs[n] = (b, regs)
        times[n] = []
        print(f"built {n} ({time.perf_counter() - t:.1f} s, {regs} registers)", flush=True)
    for r in range(rounds):
        for n in names:
            b = objs[n][0]
            b.kernel_ms = []
            for _ in range(steps):
                b.command(idx, st, seg, s, w, first=False)
            times[n].extend(b.kernel_ms)
    ref = names[0]
    out = []
    for n in names:
        ms = statistics.median(times[n])
        d = np.abs(seqs[n] - seqs[ref])
        out.append({"variant": n, "M": M, "K": K, "N": cfg.horizon, "kernel_ms_median": ms,
                    "kernel_ms_min": min(times[n]), "kernel_ms_max": max(times[n]),
                    "sample_steps_per_s": M * K * cfg.horizon / (ms * 1e-3), "registers": objs[n][1],
                    "block": objs[n][0].block, "keep": objs[n][0].keep,
                    "max_abs_diff_u_vs_" + ref: float(d.max()), "bit_identical_to_" + ref: bool(np.all(d == 0)),
                    **_spread(d, M)})
    for n in names:
        del objs[n]
    cp.get_default_memory_pool().free_all_blocks()
    return out


def single_ab(K, rounds, steps, old_dir=None):
    """The single-flight kernel (mppi_iter, group 1) at K samples: GPU step (graph) medians."""
    import cupy as cp

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_gpu import _state, make  # noqa: PLC0415

    variants = {"regen_rot1_b512": dict(noise="regen", block=512),
                "kept_rot1_b128": dict(noise="kept", block=128),
                "kept_rot1_b256": dict(noise="kept", block=256)}
    if old_dir:
        variants = {"old_b512": dict(noise="regen", block=512), **variants}  # its mppi_iter<0> swapped in
    objs, times, seqs = {}, {}, {}
    for n, kw in variants.items():
        scn, m = make(K, 100, group=1, **kw)
        k = m._kernel
        if n.startswith("old"):
            k._fn = {**k._fn, 0: _old_iter_fn(old_dir)}
            k._graphs = {}
        state, target = _state(scn)
        for _ in range(4):
            m.command(state, target, (0.0, 0.0))
        seqs[n] = k.u
        objs[n] = (m, k, state, target)
        times[n] = []
        print(f"built single {n}", flush=True)
    for r in range(rounds):
        for n, (m, k, state, target) in objs.items():
            st = k._stream
            for _ in range(steps):
                e0, e1 = cp.cuda.Event(), cp.cuda.Event()
                e0.record(st)
                k.launch_step(state, target, (0.0, 0.0))
                e1.record(st)
                k.finish_step()
                times[n].append(cp.cuda.get_elapsed_time(e0, e1))
    ref = next(iter(variants))
    out = []
    for n in variants:
        ms = statistics.median(times[n])
        d = np.abs(seqs[n] - seqs[ref])
        out.append({"variant": n, "K": K, "N": 100, "step_ms_median": ms, "sample_steps_per_s": K * 100 / (ms * 1e-3),
                    "max_abs_diff_u_vs_" + ref: float(d.max()), "bit_identical_to_" + ref: bool(np.all(d == 0)),
                    **_spread(d, 1)})
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "results/kernel_variants"))
    ap.add_argument("--old", default=None, help="folder with an earlier commit's mppi_fused.cu / mppi_batched.cu")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--ncu", default=None, help="run one batched variant a few steps (under ncu)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--variants", default=None, help="comma-separated batched variants (default: all)")
    ap.add_argument("--batched-only", action="store_true", help="M = 1024 x K = 4096 only (no M = 256, no single flight)")
    a = ap.parse_args()
    if a.ncu:
        _, _, cfg, st, seg, s, w = _problem(256, 4096)
        b = build_batched(a.ncu, 256, 4096, a.old)
        idx = np.arange(256)
        b.command(idx, st, seg, s, w, first=False)
        b.command(idx, st, seg, s, w, first=False)
        return
    import cupy as cp

    os.makedirs(a.out, exist_ok=True)
    res = {"device": cp.cuda.runtime.getDeviceProperties(0)["name"].decode()}
    names = a.variants.split(",") if a.variants else list(QUICK if a.quick else BATCHED)
    if a.old:
        names = ["old"] + names
    res["batched"] = batched_ab(names, 1024, 4096, a.rounds, 4, a.old)
    for r in res["batched"]:
        print(json.dumps(r), flush=True)
    if a.batched_only:
        res["batched_256"], res["single"] = [], []
    else:
        res["batched_256"] = batched_ab(list(dict.fromkeys(names[:2] + ["keep_rot1", "keep_rot1_terms"])), 256, 4096,
                                        a.rounds, 8, a.old)
        res["single"] = single_ab(1 << 20, a.rounds, 10, a.old)
    for r in res["single"]:
        print(json.dumps(r), flush=True)
    with open(os.path.join(a.out, "kernel_variants.json"), "w") as fh:
        json.dump(res, fh, indent=1)
    print(f"\n{res['device']}")
    for key in ("batched", "batched_256"):
        for r in res[key]:
            extra = [v for k, v in r.items() if k.startswith("max_abs_diff")][0]
            print(f"{key:12s} {r['variant']:28s} M={r['M']:5d} {r['kernel_ms_median']:8.3f} ms  "
                  f"{r['sample_steps_per_s']:.3g} ss/s  regs {r['registers']:4d}  du_max {extra:.2e}  "
                  f"du_median {r['median_abs_diff_u']:.1e}  flights>0.1 {r['flights_over_0.1']:.3f}")
    for r in res["single"]:
        extra = [v for k, v in r.items() if k.startswith("max_abs_diff")][0]
        print(f"single       {r['variant']:28s} K={r['K']} {r['step_ms_median']:8.3f} ms  {r['sample_steps_per_s']:.3g} "
              f"ss/s  du_max {extra:.2e}")


if __name__ == "__main__":
    main()
