#!/usr/bin/env python3
"""Where the time of one control step goes on the host (docs/PERFORMANCE.md, "Host overhead").

For the fused backends (``kernel`` on CUDA, ``jit`` on the CPU) at the node's sizes (K 4096, N 100, 0.01 s) and the
fast preset's (K 1024, N 20), the shipped controller's settings without the cost-to-go term (its grid is a separate
process in the node) and with the paper's cost, this times, per control step (medians over ``--steps`` steps along the
trapezoid, a warm-up of 50 steps left out):

* ``device``: the step's work alone: CUDA events around the step's graph (kernel), or the jit's fused call (jit);
* ``solve``: the backend's own call (inputs written, launch, wait, the result read back);
* ``command``: ``MPPI.command`` (the solve, the warm-up rule, the prediction of the optimal trajectory, the result);
* ``closed_loop``: one control step of ``run_closed_loop`` (the paper's 10-s trapezoid flight: command, simulator,
  target, observer and recorder), the wall time of its steps over its control steps; beside it the flight's whole
  wall time and what of it is not its steps (the controller's construction, its first compilation and set-up, the
  scoring), and, from a second flight that times each of its controller calls (``runner.compute_command``), their
  time per step and the rest of the step (the loop: simulator, target, observer, recorder);

and the difference of each from the one before it, plus the functions that take the most time inside
``MPPI.command`` (cProfile, total time). Writes ``host_overhead.json`` and ``.md`` under ``--out``.

``--loop`` times the closed loop without the controller's own time (section "loop"): flights with the guidance
laws (``LOOP_RUNS``, 10 s each), per sim step the median over ``--flights`` flights of the loop's wall time
(``loop_time_s``), of the controller's call alone (``runner.compute_command``, timed in a second flight of each
pair) and their difference, the loop's own cost (simulator, wind, virtual target, observer, recorder). With
``--tree DIR`` (repeatable) each of those package trees (a ``git worktree`` of another commit, say) is timed the
same way beside this one, each tree (this one too) in a process of its own, the trees taking turns over ``--rounds``
rounds.

    python3 benchmarks/host_overhead.py --out DIR              # kernel where CUDA works, and jit
    python3 benchmarks/host_overhead.py --backends jit --out DIR
    python3 benchmarks/host_overhead.py --loop --backends none --tree /tmp/base --out DIR
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import time

# the package tree timed: this checkout's, or --package-root's (the --tree runs of --loop)
_ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
if "--package-root" in sys.argv:
    _ROOT = sys.argv[sys.argv.index("--package-root") + 1]
sys.path.insert(0, os.path.abspath(_ROOT))

from mppi_guidance_ros.core import runner as core_runner  # noqa: E402
from mppi_guidance_ros.core.backend import cuda_status  # noqa: E402
from mppi_guidance_ros.core.mppi import MPPI  # noqa: E402
from mppi_guidance_ros.core.path import VirtualTarget  # noqa: E402
from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: E402
from mppi_guidance_ros.core.scenario import load_scenario  # noqa: E402

SIZES = {"node": (4096, 100, 0.01), "fast": (1024, 20, 0.05)}
RUNS = {"paper_cost": ("trapezoid_pursuit", "mppi_lambda_1000"), "shipped_no_grid": ("trapezoid_strong_wind",
                                                                                      "mppi_robust")}


def _setup(run_key, size):
    scn_name, run_name = RUNS[run_key]
    k, n, dt = SIZES[size]
    scn = load_scenario(scn_name, preset="paper")
    run = scn.run(run_name)
    cfg = dataclasses.replace(run.mppi, samples=k, horizon=n, control_dt=dt)
    cost = dataclasses.replace(run.cost, cost_to_go=0.0) if run.cost.cost_to_go else run.cost
    return scn, dataclasses.replace(run, mppi=cfg, cost=cost)


def _states(scn, steps):
    """Poses along the path (flown at the airspeed on the path's polyline), with their virtual targets."""
    vt = VirtualTarget(scn.path, scn.look_ahead)
    pts = []
    total = float(scn.path.arc_start[-1] + scn.path.length[-1])
    for i in range(steps):
        a = (i * 0.1) % max(total - 1.0, 1.0)
        seg = int(max(0, min(scn.path.n_segments - 1, (scn.path.arc_start <= a).sum() - 1)))
        s = a - float(scn.path.arc_start[seg])
        x, y = scn.path.start[seg] + s * scn.path.direction[seg]
        psi = float(scn.path.heading[seg])
        pts.append(((float(x), float(y), psi), vt.update(float(x), float(y))))
    return pts


def measure(backend, run_key, size, steps, device):
    scn, run = _setup(run_key, size)
    m = MPPI(run.mppi, run.cost, scn.path, scn.airspeed, scn.look_ahead, device=device, seed=0, backend=backend)
    wind = (2.0, -1.0)
    pts = _states(scn, steps + 50)
    out = {"backend": m.backend, "run": run_key, "size": size, "K": run.mppi.samples, "N": run.mppi.horizon}
    cmd, solve, dev = [], [], []
    ev = None
    if m._kernel is not None:
        import cupy as cp  # noqa: PLC0415

        ev = (cp.cuda.Event(), cp.cuda.Event())
    for i, (st, ts) in enumerate(pts):
        t0 = time.perf_counter()
        m.command(st, ts, wind)
        t1 = time.perf_counter()
        if i >= 50:
            cmd.append(t1 - t0)
    # the backend's own call alone, and the device work alone, at the same states
    for i, (st, ts) in enumerate(pts):
        if m._kernel is not None:
            k = m._kernel
            t0 = time.perf_counter()
            ev[0].record(k._stream)
            k.launch_step(st, ts, wind)
            ev[1].record(k._stream)
            k.finish_step()
            t1 = time.perf_counter()
            d = cp.cuda.get_elapsed_time(*ev) * 1e-3
        else:
            t0 = time.perf_counter()
            m._jit.command(st, ts, wind, 0.0)
            t1 = time.perf_counter()
            d = t1 - t0
        if i >= 50:
            solve.append(t1 - t0)
            dev.append(d)
    prof = cProfile.Profile()
    prof.enable()
    for st, ts in pts[:500]:
        m.command(st, ts, wind)
    prof.disable()
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(12)
    out["profile"] = s.getvalue()
    out.update({key: 1e3 * statistics.median(v) for key, v in (("device_ms", dev), ("solve_ms", solve),
                                                                ("command_ms", cmd))})
    scn2 = dataclasses.replace(scn, duration=10.0, sim_dt=run.mppi.control_dt)
    res = run_closed_loop(scn2, run, device=device, seed=0, backend=backend, keep_predictions=0)
    calls = max(1, len(res.series["t"]))
    out["closed_loop_ms"] = 1e3 * res.loop_time_s / calls      # the steps alone
    out["closed_loop_s"] = res.wall_time_s                     # the flight: construction, steps and scoring
    out["closed_loop_setup_s"] = res.wall_time_s - res.loop_time_s
    _, ctrl_s, n2 = loop_flight(scn2, run, True, device=device, seed=0, backend=backend)
    out["closed_loop_controller_ms"] = 1e3 * ctrl_s / n2    # its controller calls alone (a second flight, timed)
    m.close()
    return out


LOOP_RUNS = (("trapezoid_pursuit", "pursuit"), ("trapezoid_strong_wind", "pursuit"),
             ("trapezoid_strong_wind", "npfg"))   # no wind estimate; a constant wind with the NDO


def loop_flight(scn, run, timed: bool, **kwargs):
    """``(loop s, controller s, steps)`` of one flight (``run_closed_loop``'s ``kwargs``); ``timed``: each controller
    call timed (their time, else 0)."""
    spent = [0.0]
    plain = core_runner.compute_command
    if timed:
        def command(*args, **kwargs):
            t0 = time.perf_counter()
            out = plain(*args, **kwargs)
            spent[0] += time.perf_counter() - t0
            return out
        core_runner.compute_command = command
    try:
        res = core_runner.run_closed_loop(scn, run, keep_predictions=0, **kwargs)
    finally:
        core_runner.compute_command = plain
    return res.loop_time_s, spent[0], len(res.series["t"])


def measure_loop(flights: int) -> list:
    """Per run of ``LOOP_RUNS`` and flight: the closed loop's wall time per sim step, the controller's and their
    difference [us] (a plain flight and a timed one of the same run, in turn)."""
    out = []
    for scn_name, run_name in LOOP_RUNS:
        scn = dataclasses.replace(load_scenario(scn_name, preset="paper"), duration=10.0)
        run = scn.run(run_name)
        loop_flight(scn, run, False)   # warm-up
        for _ in range(flights):
            loop_s, _, n = loop_flight(scn, run, False)
            _, ctrl_s, n2 = loop_flight(scn, run, True)
            step, ctrl = 1e6 * loop_s / n, 1e6 * ctrl_s / n2
            out.append({"scenario": scn_name, "run": run_name, "steps": n, "step_us": step, "controller_us": ctrl,
                        "loop_us": step - ctrl})
    return out


def loop_table(samples: dict) -> list:
    """Medians per tree and run of :func:`measure_loop`'s samples ``{tree: [sample, ...]}``."""
    rows = []
    for tree, got in samples.items():
        for scn_name, run_name in LOOP_RUNS:
            mine = [g for g in got if (g["scenario"], g["run"]) == (scn_name, run_name)]
            rows.append({"tree": tree, "scenario": scn_name, "run": run_name, "flights": len(mine),
                         "steps": mine[0]["steps"],
                         **{k: statistics.median(g[k] for g in mine) for k in ("step_us", "controller_us", "loop_us")}})
    return rows


def run_loop(trees, rounds: int, flights: int) -> list:
    """:func:`measure_loop` of this tree and of each of ``trees``, each in a process of its own, ``rounds`` times in
    turn; :func:`loop_table` of all."""
    roots = {"this": os.path.abspath(_ROOT), **{t: t for t in trees}}
    samples = {name: [] for name in roots}
    for _ in range(rounds):
        for name, root in roots.items():
            got = subprocess.run([sys.executable, os.path.abspath(__file__), "--package-root", root, "--loop-only",
                                  "--flights", str(flights)], check=True, capture_output=True, text=True).stdout
            samples[name] += json.loads(got.splitlines()[-1])
    return loop_table(samples)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.environ.get("OUT", "results/host_overhead"))
    ap.add_argument("--backends", default="kernel,jit")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--loop", action="store_true", help="time the closed loop without the controller (LOOP_RUNS)")
    ap.add_argument("--tree", action="append", default=[], help="with --loop: another package tree to time beside")
    ap.add_argument("--rounds", type=int, default=3, help="with --loop: rounds of the trees' turns")
    ap.add_argument("--flights", type=int, default=5, help="with --loop: flight pairs per run and round")
    ap.add_argument("--package-root", help=argparse.SUPPRESS)   # read before the imports (the --tree runs)
    ap.add_argument("--loop-only", action="store_true", help=argparse.SUPPRESS)   # a --tree run: JSON samples
    a = ap.parse_args(argv)
    if a.loop_only:
        print(json.dumps(measure_loop(a.flights)))
        return
    os.makedirs(a.out, exist_ok=True)
    rows = []
    loop = []
    if a.loop:
        loop = run_loop(a.tree, a.rounds, a.flights)
        for r in loop:
            print(f"loop {r['tree']:24s} {r['scenario']:22s} {r['run']:8s} step {r['step_us']:6.2f} us  controller "
                  f"{r['controller_us']:6.2f} us  loop {r['loop_us']:6.2f} us ({r['flights']} flights)", flush=True)
    for b in (x for x in a.backends.split(",") if x and x != "none"):
        if b == "kernel" and not cuda_status()[0]:
            print(f"kernel: skipped ({cuda_status()[1]})")
            continue
        dev = "cuda" if b == "kernel" else "cpu"
        for size in SIZES:
            for run_key in RUNS:
                r = measure(b, run_key, size, a.steps, dev)
                rows.append(r)
                print(f"{r['backend']:6s} {size:4s} {run_key:16s} device {r['device_ms']:.3f}  solve "
                      f"{r['solve_ms']:.3f}  command {r['command_ms']:.3f}  closed loop {r['closed_loop_ms']:.3f} ms "
                      f"per step ({r['closed_loop_s']:.2f} s for 10 s, {r['closed_loop_setup_s']:.2f} s of it not "
                      f"in the steps; its controller calls {r['closed_loop_controller_ms']:.3f} ms, the rest of its "
                      f"step {r['closed_loop_ms'] - r['closed_loop_controller_ms']:.3f} ms)",
                      flush=True)
    info = {"date": time.strftime("%Y-%m-%d"), "gpu": None}
    if cuda_status()[0]:
        import cupy as cp  # noqa: PLC0415

        info["gpu"] = cp.cuda.runtime.getDeviceProperties(0)["name"].decode()
    with open(os.path.join(a.out, "host_overhead.json"), "w", encoding="utf-8") as fh:
        json.dump({"info": info, "rows": rows, "loop": loop}, fh, indent=1)
    with open(os.path.join(a.out, "host_overhead.md"), "w", encoding="utf-8") as fh:
        fh.write(f"# Host overhead of one control step ({info['date']}, GPU: {info['gpu']})\n\n")
        fh.write("| backend | sizes | run | device | solve (+host) | command (+host) | closed loop step (+host) | "
                 "its controller calls (the rest) | 10-s flight [s] (not in its steps) |\n")
        fh.write("|---|---|---|---|---|---|---|---|---|\n")
        for r in rows:
            d, s, c, cl = r["device_ms"], r["solve_ms"], r["command_ms"], r["closed_loop_ms"]
            cc = r["closed_loop_controller_ms"]
            fh.write(f"| {r['backend']} | {r['size']} (K {r['K']}, N {r['N']}) | {r['run']} | {d:.3f} | {s:.3f} "
                     f"(+{s - d:.3f}) | {c:.3f} (+{c - s:.3f}) | {cl:.3f} (+{cl - c:.3f}) | {cc:.3f} ({cl - cc:.3f}) | "
                     f"{r['closed_loop_s']:.3f} "
                     f"({r['closed_loop_setup_s']:.3f}) |\n")
        if loop:
            fh.write("\n## The loop without the controller: per sim step [us], medians (10-s flights)\n\n"
                     "| tree | scenario | run | flights | closed-loop step | controller | loop (the difference) |\n"
                     "|---|---|---|---|---|---|---|\n")
            for r in loop:
                fh.write(f"| {r['tree']} | {r['scenario']} | {r['run']} | {r['flights']} | {r['step_us']:.2f} | "
                         f"{r['controller_us']:.2f} | {r['loop_us']:.2f} |\n")
        for r in rows:
            fh.write(f"\n## {r['backend']} {r['size']} {r['run']}: MPPI.command, 500 steps\n\n```\n{r['profile']}```\n")


if __name__ == "__main__":
    main()
