"""Wind envelope study: which controllers complete the paper's paths in strong wind, and how well.

Paths: the paper's trapezoid and line (``trapezoid_wind`` / ``line_wind`` geometry, V = 10 m/s,
R_la = 5 m, a_max = 30 m/s^2), fast preset (K = 1024, N = 20, control_dt = 0.05 s), core engine,
CPU, wind estimate from the NDO for every controller (pursuit ignores it). Winds:

* constant, speed ``lambda V`` for lambda = 0, 0.1, ..., 0.9, blowing *towards* 8 directions
  (0, 45, ..., 315 deg, ENU, CCW from east; one case at lambda = 0);
* gusts (:class:`~mppi_guidance_ros.core.wind.GustWind`): mean 0.6 V towards 0, 90, 180, 270
  deg, intensity 1.5 m/s per axis, 0.02-2 Hz, seed = direction index.

Controllers: MPPI with the paper's eq. 13 cost (``complex``, lambda 1), MPPI ``robust``, the
controller the node ships (the preset's cost terms and sampling settings, core/settings.py; its
minimax cost-to-go grid the lockstep runner hands out 1 s after it is requested,
``core/cost_to_go.py``), MPPI with the ``wind_track`` stage costs alone, pursuit (eq. 9), L1 and NPFG. Duration per case: ``20 s + 2 L / (V (1 - lambda))``
(capped at 150 s), and a stall watchdog ends a run whose virtual target advances less than
0.3 m/s for 15 s (after a 5 s window): a stalled run counts as not completed.

MPPI samples its noise from a seed: ``--seeds S`` flies the MPPI controllers with seeds 0 .. S-1 (the
other controllers are deterministic and fly once), and the summary gives the goals per seed and over
all of them. A result that holds for seed 0 only is a result about seed 0.

Writes ``<out>/envelope.csv`` (one row per case, controller and seed), ``<out>/summary.json`` (the study's
three goals evaluated) and ``<out>/wind_envelope.png`` (heat maps of max cross-track error of seed 0, X where
the mission was not completed; the docs show it as ``docs/figures/wind_envelope.png``). Usage::

    python benchmarks/wind_envelope.py --out docs/results/wind_envelope [--jobs 2] [--directions 8]
        [--seeds 1] [--controllers mppi_robust,npfg]
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import json
import math
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from mppi_guidance_ros.core.stall_watchdog import StallConfig, StallWatchdog  # noqa: E402
from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: E402
import yaml  # noqa: E402

from mppi_guidance_ros.core.scenario import parse_scenario, scenario_dir  # noqa: E402

V = 10.0
LAMBDAS = [round(0.1 * i, 1) for i in range(10)]
PATHS = {"trapezoid": "trapezoid_wind", "line": "line_wind"}
CONTROLLERS = {
    "mppi_paper": {"controller": "mppi", "mppi": {"lambda": 1.0, "cost": {"cost": "complex"}}},
    # robust: the controller the node ships (core/settings.py ROBUST_COST and ROBUST_MPPI: the stage terms with the
    # progress along the path, the cost-to-go term, the saturated samples and prefixes, the re-warm, the plan margin)
    "mppi_robust": {"controller": "mppi", "mppi": {"cost": {"cost": "robust"}}},
    # the same with the cost-to-go's weight 2 and 2.5 (shipped 3; docs/RESULTS.md, "Random missions")
    "mppi_robust_cost_to_go_2": {"controller": "mppi",
                                 "mppi": {"cost": {"cost": "robust", "cost_to_go": {"weight": 2.0}}}},
    "mppi_robust_cost_to_go_25": {"controller": "mppi",
                                  "mppi": {"cost": {"cost": "robust", "cost_to_go": {"weight": 2.5}}}},
    # the stage costs alone (wind_track: progress towards the target at weight 2), with the saturated samples
    "mppi_robust_stage": {"controller": "mppi", "mppi": {"lambda": 1.0, "saturated_samples": True,
                                                         "cost": {"cost": "wind_track"}}},
    "pursuit": {"controller": "pursuit"},
    "l1": {"controller": "l1"},
    "npfg": {"controller": "npfg"},
}
GUST_LAMBDA, GUST_INTENSITY = 0.6, 1.5
STALL = StallConfig(min_rate=0.3, window=5.0, warn_after=5.0, error_after=15.0)


def cases(directions: int):
    out = []
    for path in PATHS:
        for lam in LAMBDAS:
            dirs = [0] if lam == 0 else range(directions)
            for k in dirs:
                th = 2 * math.pi * k / directions
                out.append(dict(path=path, kind="constant", lam=lam, dir_deg=round(math.degrees(th)),
                                wind={"model": "constant", "x": lam * V * math.cos(th), "y": lam * V * math.sin(th)}))
        for k in range(4):
            th = 0.5 * math.pi * k
            out.append(dict(path=path, kind="gust", lam=GUST_LAMBDA, dir_deg=90 * k,
                            wind={"model": "gust", "mean": [GUST_LAMBDA * V * math.cos(th), GUST_LAMBDA * V * math.sin(th)],
                                  "intensity": GUST_INTENSITY, "seed": k}))
    return out


def scenario_data(path):
    """The scenario file of ``path`` (``trapezoid`` or ``line``), as a mapping."""
    with open(os.path.join(scenario_dir(), PATHS[path] + ".yaml"), encoding="utf-8") as fh:
        return yaml.safe_load(fh)


def case_duration(waypoints, lam, kind="constant"):
    """A case's flight time [s]: ``min(150, 20 + 2 L / (V (1 - lambda)))``, ``L`` the path's length
    (gusts count as 0.15 more wind, at most 0.95)."""
    length = sum(math.dist(a, b) for a, b in zip(waypoints[:-1], waypoints[1:]))
    lam_eff = min(lam + (0.15 if kind == "gust" else 0.0), 0.95)
    return min(150.0, 20.0 + 2.0 * length / (V * (1.0 - lam_eff)))


def case_scenario(case, controllers=None):
    """The scenario of one case: the path's scenario file with the case's wind and duration and one
    run per controller (``controllers``: names of :data:`CONTROLLERS`, all by default)."""
    d = scenario_data(case["path"])
    d["duration"] = case_duration(d["waypoints"], case["lam"], case["kind"])
    d["wind"] = case["wind"]
    d["runs"] = [{"name": n, "wind_estimate": "ndo", **copy.deepcopy(c)} for n, c in CONTROLLERS.items()
                 if controllers is None or n in controllers]
    return parse_scenario(d, "fast")


def find_case(path, lam, dir_deg, kind="constant", directions=8):
    """The case of :func:`cases` on ``path`` with wind ``lam`` V towards ``dir_deg`` [deg] (``kind``: constant or
    gust)."""
    return next(c for c in cases(directions) if (c["path"], c["kind"], c["lam"], c["dir_deg"]) == (path, kind, lam,
                                                                                                   dir_deg))


def with_cost_to_go(run, **changes):
    """``run`` with fields of its cost's :class:`~mppi_guidance_ros.core.cost_to_go.CostToGoSettings` changed."""
    cost = dataclasses.replace(run.cost, cost_to_go_settings=dataclasses.replace(run.cost.cost_to_go_settings,
                                                                                 **changes))
    return dataclasses.replace(run, cost=cost)


def fly(scn, run, seed=0, backend="auto"):
    """``(RunResult, StallWatchdog)`` of one run of a case, as the study flies it (``backend``: the MPPI backend,
    ``auto`` as in the study)."""
    wd = StallWatchdog(STALL)
    return run_closed_loop(scn, run, device="cpu", seed=seed, backend=backend, keep_predictions=0, watchdog=wd), wd


def run_case(case, seeds=1, controllers=None):
    """The rows of one case: every controller (``controllers``: names, all by default), the MPPI ones with
    seeds ``0 .. seeds-1``."""
    scn = case_scenario(case, controllers)
    rows = []
    for run in scn.runs:
        for seed in range(seeds if run.controller == "mppi" else 1):
            rows.append(_row(case, scn, run, seed))
    return rows


def _row(case, scn, run, seed):
    r, wd = fly(scn, run, seed)
    ctg = r.cost_to_go or {}
    return dict(case, controller=run.name, seed=seed, completed=r.completed,
                stalled=(not r.completed and wd.status.level >= 2),
                time_to_complete=r.time_to_complete, max_xte=r.max_cross_track_error,
                mean_xte=r.mean_cross_track_error, wall_s=r.wall_time_s,
                duration=scn.duration, wind=json.dumps(case["wind"]),
                grid_s=max(ctg.get("seconds") or [0.0]), grids=len(ctg.get("seconds", [])),
                suspensions=ctg.get("suspensions", 0))


def _goals(rows, c, by):
    """The study's goals for controller ``c`` on ``rows`` (one seed), against NPFG's rows ``by``."""
    out = {}
    rob = [r for r in rows if r["controller"] == c]
    out["completed"] = f"{sum(r['completed'] for r in rob)}/{len(rob)}"
    out["completes_all"] = all(r["completed"] for r in rob)
    out["failures"] = [f"{r['path']} {r['kind']} {r['lam']} V to {r['dir_deg']} deg" for r in rob if not r["completed"]]
    pairs = [(r, by[_key(r)]) for r in rob if _key(r) in by and by[_key(r)]["completed"]]
    le = sum(a["max_xte"] <= b["max_xte"] for a, b in pairs)
    out["xte_le_npfg"] = f"{le}/{len(pairs)}"
    out["xte_le_npfg_fraction"] = le / len(pairs) if pairs else None
    out["xte_le_npfg_plus_5cm"] = f"{sum(a['max_xte'] <= b['max_xte'] + 0.05 for a, b in pairs)}/{len(pairs)}"
    for p in PATHS:
        pp = [(a, b) for a, b in pairs if a["path"] == p]
        out[f"{p}_xte_le_npfg"] = f"{sum(a['max_xte'] <= b['max_xte'] for a, b in pp)}/{len(pp)}"
    trap = [r for r in rob if r["path"] == "trapezoid" and r["kind"] == "constant" and r["lam"] <= 0.7]
    out["trapezoid_max_xte_up_to_0.7V"] = max((r["max_xte"] for r in trap), default=None)
    out["trapezoid_cases_over_2m_up_to_0.7V"] = [
        f"{r['lam']} V to {r['dir_deg']} deg: {r['max_xte']:.2f} m" for r in trap if r["max_xte"] > 2.0]
    return out


def _key(r):
    return (r["path"], r["kind"], r["lam"], r["dir_deg"])


def evaluate(rows):
    """The study's goals, from the rows: per controller (seed 0, the heat maps' flights), and for MPPI
    robust and its stage costs per seed and over all seeds."""
    by = {_key(r): r for r in rows if r["controller"] == "npfg"}
    seeds = sorted({int(r.get("seed", 0)) for r in rows})
    s0 = [r for r in rows if int(r.get("seed", 0)) == 0]
    out = {"cases": len({_key(r) for r in rows}), "runs": len(rows), "seeds": len(seeds)}
    for c in CONTROLLERS:
        cr = [r for r in s0 if r["controller"] == c]
        if cr:
            out[f"{c}_completed"] = f"{sum(r['completed'] for r in cr)}/{len(cr)}"
    for c, tag in (("mppi_robust", "robust"), ("mppi_robust_stage", "robust_stage")):
        if not any(r["controller"] == c for r in rows):
            continue
        g0 = _goals(s0, c, by)
        for k, v in g0.items():
            out[f"{tag}_{k}"] = v
        if len(seeds) > 1:
            per = {s: _goals([r for r in rows if int(r.get("seed", 0)) == s], c, by) for s in seeds}
            allr = [r for r in rows if r["controller"] == c]
            pooled = _goals(allr, c, by)
            out[f"{tag}_by_seed"] = {str(s): {k: g[k] for k in ("completed", "xte_le_npfg", "trapezoid_xte_le_npfg",
                                                               "line_xte_le_npfg", "trapezoid_max_xte_up_to_0.7V")}
                                     for s, g in per.items()}
            out[f"{tag}_all_seeds"] = {k: pooled[k] for k in ("completed", "failures", "xte_le_npfg",
                                                               "xte_le_npfg_fraction", "xte_le_npfg_plus_5cm",
                                                               "trapezoid_xte_le_npfg", "line_xte_le_npfg")}
            out[f"{tag}_all_seeds"]["seeds_meeting_2m"] = sum(
                (g["trapezoid_max_xte_up_to_0.7V"] or 0.0) <= 2.0 for g in per.values())
    if "robust_completes_all" in out:
        out["goal_complete_100pct"] = out["robust_completes_all"]
        out["goal_xte_vs_npfg_90pct"] = (out["robust_xte_le_npfg_fraction"] or 0) >= 0.9
        out["goal_trapezoid_2m"] = (out["robust_trapezoid_max_xte_up_to_0.7V"] or 0.0) <= 2.0
    return out


def figure(rows, path_png, directions):
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    rows = [r for r in rows if int(r.get("seed", 0)) == 0]
    ctrls = [c for c in CONTROLLERS if any(r["controller"] == c for r in rows)]
    fig, axes = plt.subplots(len(PATHS), len(ctrls), figsize=(3.0 * len(ctrls) + 1.2, 3.3 * len(PATHS)),
                             squeeze=False, constrained_layout=True)
    vmax = 10.0
    dirs = [round(360 * k / directions) for k in range(directions)]
    for i, p in enumerate(PATHS):
        for j, c in enumerate(ctrls):
            ax = axes[i][j]
            z = np.full((len(dirs), len(LAMBDAS)), np.nan)
            fail = np.zeros_like(z, dtype=bool)
            for r in rows:
                if r["path"] != p or r["controller"] != c or r["kind"] != "constant":
                    continue
                li = LAMBDAS.index(r["lam"])
                for di, dd in enumerate(dirs):
                    if r["lam"] == 0 or dd == r["dir_deg"]:
                        z[di, li] = r["max_xte"]
                        fail[di, li] = not r["completed"]
            im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis", vmin=0, vmax=vmax,
                           extent=(-0.05, 0.95, -0.5, len(dirs) - 0.5))
            for di in range(len(dirs)):
                for li, lam in enumerate(LAMBDAS):
                    if fail[di, li]:
                        ax.text(lam, di, "X", ha="center", va="center", color="red", fontsize=11, fontweight="bold")
            g = [r for r in rows if r["path"] == p and r["controller"] == c and r["kind"] == "gust"]
            gdone = sum(r["completed"] for r in g)
            gx = max((r["max_xte"] for r in g), default=float("nan"))
            done = sum(r["completed"] for r in rows if r["path"] == p and r["controller"] == c and r["kind"] == "constant")
            tot = sum(1 for r in rows if r["path"] == p and r["controller"] == c and r["kind"] == "constant")
            ax.set_title(f"{p}: {c}\ncompleted {done}/{tot}; gusts {gdone}/{len(g)}, max XTE {gx:.1f} m",
                         fontsize=9)
            ax.set_yticks(range(len(dirs)))
            ax.set_yticklabels([f"{d}" for d in dirs], fontsize=7)
            ax.set_xticks(LAMBDAS[::3])
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel("wind towards [deg, ENU]", fontsize=8)
            if i == len(PATHS) - 1:
                ax.set_xlabel("wind speed / airspeed", fontsize=8)
    cb = fig.colorbar(im, ax=axes, shrink=0.8)
    cb.set_label(f"max cross-track error [m] (clipped at {vmax:g}); X: not completed")
    fig.savefig(path_png, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/results/wind_envelope")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (the machine has 2 cores)")
    ap.add_argument("--directions", type=int, default=8)
    ap.add_argument("--figure-only", action="store_true", help="redraw the figure from envelope.csv")
    ap.add_argument("--seeds", type=int, default=1, help="MPPI noise seeds 0 .. SEEDS-1 (the others fly once)")
    ap.add_argument("--controllers", default="", help="comma-separated names (default: all); npfg is the "
                    "reference of the goals")
    a = ap.parse_args(argv)
    ctrls = [c for c in a.controllers.split(",") if c] or None
    unknown = sorted(set(ctrls or ()) - set(CONTROLLERS))
    if unknown or a.seeds < 1:
        ap.error(f"--controllers: unknown {', '.join(unknown)} (known: {', '.join(CONTROLLERS)})" if unknown
                 else f"--seeds: must be >= 1, got {a.seeds}")
    os.makedirs(a.out, exist_ok=True)
    csv_path = os.path.join(a.out, "envelope.csv")
    if a.figure_only:
        with open(csv_path, encoding="utf-8") as fh:
            rows = [dict(r, lam=float(r["lam"]), dir_deg=int(r["dir_deg"]), completed=r["completed"] == "True",
                         max_xte=float(r["max_xte"]), mean_xte=float(r["mean_xte"]), seed=int(r.get("seed") or 0))
                    for r in csv.DictReader(fh)]
        figure(rows, os.path.join(a.out, "wind_envelope.png"), a.directions)
        return 0
    todo = cases(a.directions)
    t0 = time.perf_counter()
    rows = []
    load0 = os.getloadavg()
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            for i, rs in enumerate(ex.map(run_case, todo, [a.seeds] * len(todo), [ctrls] * len(todo))):
                rows += rs
                print(f"[{i + 1}/{len(todo)}] {time.perf_counter() - t0:6.0f} s", end="\r", flush=True)
    else:
        for i, c in enumerate(todo):
            rows += run_case(c, a.seeds, ctrls)
            print(f"[{i + 1}/{len(todo)}] {time.perf_counter() - t0:6.0f} s", end="\r", flush=True)
    wall = time.perf_counter() - t0
    print()
    keys = ["path", "kind", "lam", "dir_deg", "controller", "seed", "completed", "stalled", "time_to_complete", "max_xte",
            "mean_xte", "wall_s", "duration", "wind", "grid_s", "grids", "suspensions"]
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    summ = evaluate(rows)
    summ.update(wall_s=round(wall, 1), jobs=a.jobs, directions=a.directions, controllers=ctrls or list(CONTROLLERS),
                loadavg_start=load0,
                loadavg_end=os.getloadavg(), machine=f"{platform.machine()}, {os.cpu_count()} cores",
                python=platform.python_version())
    with open(os.path.join(a.out, "summary.json"), "w", encoding="utf-8") as fh:
        json.dump(summ, fh, indent=1)
    figure(rows, os.path.join(a.out, "wind_envelope.png"), a.directions)
    print(json.dumps(summ, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
