#!/usr/bin/env python3
"""The host work of the batched campaign engine per flight and control step (the per-step rules around the solve).

Flies one batch of random missions (the campaign ``--campaign``, default the shipped ``missions``; its MPPI run
``--run``) with the CPU batched engine (:func:`~mppi_guidance_ros.core.campaign.engine.fly_batch`,
:class:`~mppi_guidance_ros.core.campaign.engine.CpuBatchedMPPI`) at small MPPI sizes (``--samples``, ``--horizon``,
``--control-dt``: the solve is cheap and the per-step rules of
:class:`~mppi_guidance_ros.core.mppi_steps.FlightSteps` show; the cost-to-go grids coarse, ``--grid-cell``,
``--heading-cell``, so that their value iteration is quick too), every flight at most ``--duration`` seconds, and
times, over ``--repeats`` repeats (medians):

* ``wall_s``: the batch's wall time (``fly_batch``);
* ``flight_steps``: the control steps of all flights together (one flight solved once is one);
* ``host_us``: the time of ``FlightSteps.begin``, ``smooth`` and ``finish`` per flight-step [us] (the warm-up rule,
  the cost-to-go providers, the grids' policy, the smoothers), less the time they waited on a grid computing on a
  thread (``grid_wait_s``: the value iteration, not the rules);
* ``rules_us``: ``host_us`` less the grid's own policy (``ValueGrid.policy``, or ``cost_to_go.grid_policies`` of
  the flights where it flies: ``grid_policy_us``) and the grid requests (``ValueProvider._request``,
  ``request_us``: the window, the grid's submission), the rules alone;
* ``command_us``: ``CpuBatchedMPPI.command`` per flight-step [us] (the rules and the solve).

``--profile`` prints cProfile's top functions (``--top``) of one more flight of the batch. ``--package-root DIR``
times another tree of the package (e.g. ``git archive HEAD | tar -x -C /tmp/base``); ``--csv`` writes each flight's
row (the engine's metrics) for comparing two trees.

    python3 benchmarks/bench_campaign_host.py --flights 40 --repeats 3
    python3 benchmarks/bench_campaign_host.py --flights 40 --repeats 3 --package-root /tmp/base
    python3 benchmarks/bench_campaign_host.py --flights 10 --repeats 1 --profile --top 30
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import io
import json
import os
import pstats
import statistics
import sys
import time
from dataclasses import replace

_ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
if "--package-root" in sys.argv:
    _ROOT = sys.argv[sys.argv.index("--package-root") + 1]
sys.path.insert(0, os.path.abspath(_ROOT))

from mppi_guidance_ros.core import cost_to_go, mppi_steps, value_provider  # noqa: E402
from mppi_guidance_ros.core.campaign import engine  # noqa: E402
from mppi_guidance_ros.core.campaign.planner import plan  # noqa: E402
from mppi_guidance_ros.core.campaign.spec import load_campaign  # noqa: E402


def cases_of(a):
    spec = load_campaign(a.campaign, preset="fast", flights=a.flights)
    run = a.run or next(r.name for r in spec.runs if r.controller == "mppi")
    over = {"samples": int(a.samples), "horizon": int(a.horizon), "control_dt": float(a.control_dt)}
    cost = None
    out = []
    for c in plan(spec):
        if c.run.name != run:
            continue
        if cost is None:
            cost = c.run.cost
            if cost.cost_to_go and a.grid_cell:
                cost = replace(cost, cost_to_go_settings=replace(cost.cost_to_go_settings, cell=a.grid_cell,
                                                                 heading_cell=a.heading_cell))
        c = replace(c, run=replace(c.run, mppi=replace(c.run.mppi, **over).validated("mppi"), cost=cost),
                    scenario=replace(c.scenario, duration=min(c.scenario.duration, a.duration)))
        out.append(c)
    return out


class Timers:
    """Wall time inside the wrapped methods (and the calls of ``command``)."""

    def __init__(self):
        self.t = {}
        self.calls = {}
        self.flight_steps = 0
        self._orig = []

    def wrap(self, cls, name, key, count=False):
        fn = getattr(cls, name)
        tm = self

        def timed(*args, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                tm.t[key] = tm.t.get(key, 0.0) + time.perf_counter() - t0
                if count:
                    tm.flight_steps += len(args[1])

        setattr(cls, name, timed)
        self._orig.append((cls, name, fn))

    def unwrap(self):
        for cls, name, fn in reversed(self._orig):
            setattr(cls, name, fn)
        self._orig = []


def fly(cases, timed=True):
    tm = Timers()
    if timed:
        tm.wrap(engine.CpuBatchedMPPI, "command", "command", count=True)
        for n in ("begin", "smooth", "finish"):
            tm.wrap(mppi_steps.FlightSteps, n, "host")
        tm.wrap(mppi_steps._Copy, "result", "grid_wait")
        tm.wrap(cost_to_go.ValueGrid, "policy", "grid_policy")
        if hasattr(mppi_steps, "grid_policies"):   # the batched solvers' policies, all flights' at once
            tm.wrap(mppi_steps, "grid_policies", "grid_policy")
        tm.wrap(value_provider.ValueProvider, "_request", "request")
    t0 = time.perf_counter()
    try:
        rows = engine.fly_batch(cases)
    finally:
        wall = time.perf_counter() - t0
        tm.unwrap()
    return rows, wall, tm


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--campaign", default="missions")
    p.add_argument("--run", help="the MPPI run flown (default: the campaign's first MPPI run)")
    p.add_argument("--flights", type=int, default=40)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--control-dt", type=float, default=0.01)
    p.add_argument("--grid-cell", type=float, default=2.0, help="[m] the cost-to-go grid's cell (0: the run's; a "
                   "coarse grid computes fast and leaves the rules to time)")
    p.add_argument("--heading-cell", type=float, default=30.0, help="[deg] its heading cell (with --grid-cell)")
    p.add_argument("--duration", type=float, default=30.0, help="[s] each flight at most this long")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--profile", action="store_true")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--package-root", help="the package tree timed (default: this checkout's)")
    p.add_argument("--csv", help="write the flights' rows here")
    p.add_argument("--json", help="write the medians here")
    a = p.parse_args(argv)
    cases = cases_of(a)
    runs = []
    rows = None
    for _ in range(a.repeats):
        rows, wall, tm = fly(cases)
        fs = max(1, tm.flight_steps)
        host = tm.t.get("host", 0.0) - tm.t.get("grid_wait", 0.0)
        rules = host - tm.t.get("grid_policy", 0.0) - tm.t.get("request", 0.0)
        runs.append({"wall_s": wall, "flight_steps": tm.flight_steps, "host_us": 1e6 * host / fs,
                     "rules_us": 1e6 * rules / fs, "grid_policy_us": 1e6 * tm.t.get("grid_policy", 0.0) / fs,
                     "request_us": 1e6 * tm.t.get("request", 0.0) / fs,
                     "command_us": 1e6 * tm.t.get("command", 0.0) / fs, "grid_wait_s": tm.t.get("grid_wait", 0.0)})
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in runs[-1].items()}), flush=True)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]} if runs else {}
    out = {"tree": os.path.abspath(_ROOT), "flights": len(cases), "samples": a.samples, "horizon": a.horizon,
           "control_dt": a.control_dt, "duration": a.duration, "repeats": a.repeats, "median": med, "runs": runs}
    print("median", json.dumps({k: round(v, 3) for k, v in med.items()}))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    if a.csv and rows is not None:
        keys = sorted({k for r in rows for k in r})
        with open(a.csv, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, keys)
            w.writeheader()
            for r in rows:
                w.writerow({k: repr(v) for k, v in r.items()})
    if a.profile:
        pr = cProfile.Profile()
        pr.enable()
        fly(cases, timed=False)
        pr.disable()
        s = io.StringIO()
        st = pstats.Stats(pr, stream=s)
        st.sort_stats("cumulative").print_stats(a.top)
        st.sort_stats("tottime").print_stats(a.top)
        print(s.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
