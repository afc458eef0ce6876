"""The random-mission benchmark: N missions x {the shipped MPPI, NPFG, L1, pursuit}, with its report and figures.

Flies the shipped campaign ``config/campaigns/missions.yaml`` (or ``--campaign``: another file or shipped name) with
the campaign engine (``--solver``: by default the batched engine of ``--device``, every mission on its own path in
one batch per controller; ``runner``: every flight alone), then writes into ``--out``:

* ``flights.csv``, ``part.json`` (the campaign's own outputs: one row per flight, with its failure detectors);
* ``report.json`` and ``report.md``: per controller, overall, per mission family and per wind-ratio band:
  completion, loops, stalls, turn-arounds, flights over the excursion limit, the max cross-track error after the path
  is acquired (the start lies off it) and the mean cross-track error, time
  over ideal, and against NPFG (the same mission): the fraction with max cross-track error <= NPFG's and the
  fraction completing within 1.1 x NPFG's time, each with its 95 % Wilson interval; the goals of the shipped
  MPPI (100 % completed, 0 loops, 0 stalls, <= NPFG's max XTE in >= 90 %, time <= 1.1 x NPFG's in >= 95 %);
  the worst flights, each with the command that flies it again alone;
* ``cdf_max_xte.png`` (the CDF of max cross-track error per controller), ``xte_vs_wind.png`` (max cross-track
  error against the wind ratio) and ``worst.png`` (the worst missions of the shipped MPPI, flown again alone,
  with NPFG's flight of the same mission).

    python benchmarks/missions.py --flights 200 --out docs/results/missions
    python benchmarks/missions.py --flights 10000 --device cuda --preset paper --gallery 0 --out /tmp/missions_gpu
    python benchmarks/missions.py --flights 200 --jobs 2 --vehicle realistic --out docs/results/missions_realistic
    python benchmarks/missions.py --flights 20 --out /tmp/m --reuse     # the report of an earlier run again

A flight of the shipped MPPI is ``mppi_shipped`` (cost ``robust``: config/scenarios/missions_base.yaml).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import textwrap
import time

import numpy as np

from mppi_guidance_ros.core.campaign import report
from mppi_guidance_ros.core.campaign.planner import SOLVERS, run_campaign
from mppi_guidance_ros.core.campaign.replay import case_of_flight
from mppi_guidance_ros.core.campaign.spec import load_campaign
from mppi_guidance_ros.core.smoothness import SMOOTHNESS_METRICS
from mppi_guidance_ros.core.vehicle import IDEAL, VEHICLES

SHIPPED, BASELINE = "mppi_shipped", "npfg"
# The cross-track error compared: the path-following error once the flight has reached the path (the start lies
# 3-15 m off it and every controller's approach has that error): the detectors' ``max_tracking_error``, the largest
# distance to the stretch of path just behind the target (a lap's other legs do not count) from the end of the
# approach (the first sample within 1 m of it at which the distance stops falling), sampled every 0.1 s. A flight that
# never tracks the path counts as infinitely far off.
XTE = "max_tracking_error"


def _xte(r):
    return math.inf if r.get(XTE) is None else r[XTE]
WIND_BANDS = ((0.0, 0.3), (0.3, 0.6), (0.6, 0.9 + 1e-9))
GOALS = {"complete": 1.0, "xte_le_npfg": 0.90, "time_le_1.1_npfg": 0.95}
TIME_SLACK = 1.1


def _num(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def _pct(x, q):
    """The ``q`` th percentile, an observed value (a flight that never tracked the path is ``inf``)."""
    x = [v for v in x if v is not None]
    return float(np.percentile(x, q, method="nearest")) if x else None


def _rate(k, n):
    p, lo, hi = report.wilson(k, n)
    return {"k": k, "n": n, "p": p, "lo95": lo, "hi95": hi}


def run_stats(rows) -> dict:
    """What one controller did over ``rows`` (its flights of a group of missions)."""
    n = len(rows)
    xte = [_xte(r) for r in rows]
    return {"flights": n, "completed": _rate(sum(bool(r["completed"]) for r in rows), n),
            "never_acquired": sum(1 for r in rows if r.get("acquired") is False),
            "loops": sum(1 for r in rows if (r.get("loops") or 0) > 0),
            "stalled": sum(1 for r in rows if r.get("stalled")),
            "turned_around": sum(1 for r in rows if r.get("turned_around")),
            "excursion_exceeded": sum(1 for r in rows if r.get("excursion_exceeded")),
            "max_xte_p50": _pct(xte, 50), "max_xte_p95": _pct(xte, 95), "max_xte_max": max(xte) if xte else None,
            "never_tracked": sum(1 for x in xte if not math.isfinite(x)),
            "mean_xte_p50": _pct([r["mean_cross_track_error"] for r in rows], 50),
            "time_over_ideal_p50": _pct([_num(r.get("time_over_ideal")) for r in rows], 50),
            "time_over_ideal_p95": _pct([_num(r.get("time_over_ideal")) for r in rows], 95),
            # the command's smoothness (core/smoothness.py), the median flight
            **{f"{m}_p50": _pct([_num(r.get(m)) for r in rows], 50) for m in SMOOTHNESS_METRICS}}


def against(rows, base) -> dict:
    """Paired with the baseline's flight of the same mission (``base``: variation -> row): the fraction whose
    max XTE is <= the baseline's, and whose completion time is <= 1.1 x the baseline's (a flight that does not
    complete loses; one that completes where the baseline does not wins)."""
    xte_wins = time_wins = n = 0
    for r in rows:
        b = base.get(r["variation"])
        if b is None:
            continue
        n += 1
        xte_wins += _xte(r) <= _xte(b) and math.isfinite(_xte(r))
        if r["completed"]:
            time_wins += (not b["completed"]) or r["time_to_complete"] <= TIME_SLACK * b["time_to_complete"]
    return {"xte_le_baseline": _rate(xte_wins, n), "time_le_1.1_baseline": _rate(time_wins, n)}


def groups(rows):
    """``{group name: rows}``: all, each family, each wind-ratio band."""
    out = {"all": rows}
    for fam in sorted({r.get("family") for r in rows if r.get("family")}):
        out[f"family {fam}"] = [r for r in rows if r.get("family") == fam]
    for lo, hi in WIND_BANDS:
        out[f"wind {lo:.1f}-{min(hi, 0.9):.1f} V"] = [r for r in rows if r.get("wind_ratio") is not None
                                                    and lo <= r["wind_ratio"] < hi]
    return out


def build_report(rows, meta) -> dict:
    runs = meta["runs"]
    base = {r["variation"]: r for r in rows if r["run"] == BASELINE}
    out = {"campaign": meta["campaign"], "flights": meta["flights"], "runs": runs, "baseline": BASELINE,
           "wall_time_s": meta.get("wall_time_s"), "jobs": meta.get("jobs"),
           "solver": str(meta.get("solver", "?")) + (f", {meta['jobs']} processes" if meta.get("jobs") else ""), "groups": {}}
    for gname, g in groups(rows).items():
        gb = {r["variation"]: r for r in g if r["run"] == BASELINE} if g is not rows else base
        out["groups"][gname] = {}
        for run in runs:
            rr = [r for r in g if r["run"] == run]
            st = run_stats(rr)
            if run != BASELINE:
                st.update(against(rr, gb))
            out["groups"][gname][run] = st
    if SHIPPED in runs:
        goals = {}
        for gname, g in out["groups"].items():
            s = g[SHIPPED]
            if not s["flights"]:
                continue
            goals[gname] = {"complete_100pct": s["completed"]["p"] == 1.0, "no_loops": s["loops"] == 0,
                            "no_stalls": s["stalled"] == 0,
                            "xte_le_npfg_90pct": (s["xte_le_baseline"]["p"] or 0) >= GOALS["xte_le_npfg"],
                            "time_le_1.1_npfg_95pct": (s["time_le_1.1_baseline"]["p"] or 0) >= GOALS["time_le_1.1_npfg"]}
        out["goals"] = goals
    out["worst"] = report.worst_flights(rows, meta, n=5)
    return out


def _f(v, fmt="{:.2f}"):
    return "-" if v is None else fmt.format(v)


def _r(rate):
    return "-" if rate is None or rate["p"] is None else (f"{100 * rate['p']:.0f} % ({100 * rate['lo95']:.0f}-"
                                                          f"{100 * rate['hi95']:.0f})")


def report_md(rep, card: str) -> str:
    lines = [f"# Random missions: {rep['campaign']}, {rep['flights']} missions", "",
             f"{card}; wall time {_f(rep['wall_time_s'], '{:.0f}')} s ({rep['solver']}). Vehicle: "
             f"{rep.get('vehicle', IDEAL.describe())}.", ""]
    for gname, g in rep["groups"].items():
        lines += [f"## {gname}", "",
                  "| controller | flights | completed | never acquired | loops | stalls | turned around | excursion over limit | "
                  "max tracking error p50 / p95 / max [m] | mean XTE p50 [m] | time / ideal p50 / p95 | tracking error <= "
                  "NPFG's | time <= 1.1 x NPFG's |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for run, s in g.items():
            lines.append(f"| {run} | {s['flights']} | {_r(s['completed'])} | {s['never_acquired']} | {s['loops']} | "
                         f"{s['stalled']} | "
                         f"{s['turned_around']} | {s['excursion_exceeded']} | {_f(s['max_xte_p50'])} / "
                         f"{_f(s['max_xte_p95'])} / {_f(s['max_xte_max'])} | {_f(s['mean_xte_p50'])} | "
                         f"{_f(s['time_over_ideal_p50'])} / {_f(s['time_over_ideal_p95'])} | "
                         f"{_r(s.get('xte_le_baseline'))} | {_r(s.get('time_le_1.1_baseline'))} |")
        lines.append("")
    lines += ["## Command smoothness (the median flight)", "",
              "What a vehicle with roll dynamics would be asked to fly (core/smoothness.py): RMS and mean magnitude "
              "of the lateral-acceleration command, RMS of its change per simulation step, sign changes per second, "
              "the bank angle of a coordinated turn at its largest value.", "",
              "| controller | RMS command [m/s²] | mean abs command [m/s²] | RMS d(command)/dt [m/s³] | "
              "sign changes per s | peak bank [deg] |", "|---|---|---|---|---|---|"]
    for run, s in rep["groups"]["all"].items():
        lines.append(f"| {run} | " + " | ".join(_f(s.get(f"{m}_p50")) for m in SMOOTHNESS_METRICS) + " |")
    lines.append("")
    if "goals" in rep:
        lines += ["## Goals of the shipped MPPI", "", "| group | 100 % completed | 0 loops | 0 stalls | XTE <= NPFG's in "
                  ">= 90 % | time <= 1.1 x NPFG's in >= 95 % |", "|---|---|---|---|---|---|"]
        for gname, gl in rep["goals"].items():
            lines.append(f"| {gname} | " + " | ".join("met" if v else "**not met**" for v in gl.values()) + " |")
        lines.append("")
    lines += ["## Worst flights", "", "| run | flight | family | fired | time / ideal | command |", "|---|---|---|---|---|---|"]
    for w in rep["worst"]:
        lines.append(f"| {w['run']} | {w['flight']} | {w['family']} | {', '.join(w['fired']) or '-'} | "
                     f"{_f(_num(w['time_over_ideal']))} | `{w['command'] or ''}` |")
    return "\n".join(lines) + "\n"


def figures(rows, meta, rep, spec, out: str, gallery: int, device: str = "cpu") -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    runs = meta["runs"]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for run in runs:
        x = np.sort([_xte(r) for r in rows if r["run"] == run])
        ax.step(np.maximum(x, 1e-3), np.arange(1, x.size + 1) / x.size, where="post", label=run)
    ax.set_xscale("log")
    ax.set_xlabel("max tracking error of a mission (after reaching the path) [m]")
    ax.set_ylabel("fraction of missions")
    ax.set_title(f"{meta['flights']} random missions")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "cdf_max_xte.png"), dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for run in runs:
        g = [r for r in rows if r["run"] == run]
        g = [r for r in g if math.isfinite(_xte(r))]
        ax.scatter([r["wind_ratio"] for r in g], [max(_xte(r), 1e-3) for r in g], s=10,
                   alpha=0.6, label=run)
    ax.set_yscale("log")
    ax.set_xlabel("wind ratio (peak wind speed / airspeed)")
    ax.set_ylabel("max tracking error (after reaching the path) [m]")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "xte_vs_wind.png"), dpi=120)
    plt.close(fig)

    worst = [w for w in rep["worst"] if w["run"] == SHIPPED][:gallery]
    if not worst or spec is None:
        return
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415

    cols = min(3, len(worst))
    nrow = math.ceil(len(worst) / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(4.5 * cols, 4.2 * nrow), squeeze=False)
    base_ri = runs.index(BASELINE)
    ship_ri = runs.index(SHIPPED)
    for ax, w in zip(axes.ravel(), worst):
        case = case_of_flight(spec, w["flight"])
        wp = np.asarray(case.scenario.path.waypoints)
        ax.plot(wp[:, 0], wp[:, 1], "k--", lw=1, label="path")
        other = w["flight"] + (base_ri - ship_ri) * len(spec.sweep_points())
        for c, style in ((case, "C0"), (case_of_flight(spec, other), "C1")):
            res = run_closed_loop(c.scenario, c.run, device=device, seed=c.seed, keep_predictions=0)
            row = next(r for r in rows if r["flight"] == c.flight)
            ax.plot(res.series["x"], res.series["y"], style, lw=1.2, label=f"{c.run.name}: {_xte(row):.1f} m")
        ax.set_aspect("equal")
        ax.set_title(textwrap.fill(f"flight {w['flight']}: {w['family']}, {', '.join(w['fired']) or 'worst'}", 48),
                     fontsize=8)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(worst):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "worst.png"), dpi=110)
    plt.close(fig)


def card_name(device: str = "cpu") -> str:
    import platform  # noqa: PLC0415

    cpu = f"{os.cpu_count()}-core CPU ({platform.processor() or platform.machine()})"
    if device != "cuda":
        return cpu
    import cupy as cp  # noqa: PLC0415

    name = cp.cuda.runtime.getDeviceProperties(cp.cuda.Device().id)["name"]
    return f"{name.decode() if isinstance(name, bytes) else name}, {cpu}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--campaign", default="missions", help="campaign file or shipped name (default: missions)")
    p.add_argument("--flights", type=int, help="missions (default: the campaign file's)")
    p.add_argument("--jobs", type=int, default=None, help="processes of the per-flight engine (default: the cores)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--solver", choices=SOLVERS, default="auto", help="the campaign engine (default: the batched one "
                   "of --device; runner: every flight alone)")
    p.add_argument("--preset", choices=("paper", "fast"), help="MPPI sizes (default: the campaign's; paper: the "
                   "node's K 4096, N 100 at 100 Hz)")
    p.add_argument("--out", required=True)
    p.add_argument("--reuse", action="store_true", help="report on the flights.csv already in --out")
    p.add_argument("--gallery", type=int, default=6, help="worst missions of the shipped MPPI drawn again (0: none)")
    p.add_argument("--no-figures", action="store_true", help="write the report only (draw it later with --reuse)")
    p.add_argument("--vehicle", choices=tuple(VEHICLES), help="the vehicle's roll dynamics (core/vehicle.py; "
                   "default: the campaign's, the paper's ideal vehicle)")
    a = p.parse_args(argv)
    spec = load_campaign(a.campaign, preset=a.preset, flights=a.flights, vehicle=a.vehicle)
    os.makedirs(a.out, exist_ok=True)
    if a.reuse:
        part = report.read_part(a.out)
        if part["meta"]["digest"] != spec.digest:
            print(f"missions: {a.out} holds another campaign (digest {part['meta']['digest']}, not {spec.digest})",
                  file=sys.stderr)
            return 2
        rows, meta = part["rows"], part["meta"]
    else:
        t0 = time.perf_counter()
        res = run_campaign(spec, device=a.device, solver=a.solver, jobs=a.jobs)
        res["meta"]["replay_args"] = ["--campaign-file", a.campaign, "--flights", str(spec.flights)] + (
            ["--vehicle", a.vehicle] if a.vehicle else []) + (["--preset", a.preset] if a.preset else [])
        report.write_part(res, a.out)
        rows, meta = res["rows"], res["meta"]
        print(f"missions: {len(rows)} flights in {time.perf_counter() - t0:.0f} s")
    rep = build_report(rows, meta)
    old = os.path.join(a.out, "report.json")
    machine = None
    if a.reuse and os.path.isfile(old):   # the machine that flew them, not this one
        with open(old, encoding="utf-8") as fh:
            machine = json.load(fh).get("machine")
    rep["machine"] = machine or card_name(a.device)
    rep["vehicle"] = spec.scenario.vehicle.describe()
    with open(os.path.join(a.out, "report.json"), "w", encoding="utf-8") as fh:
        json.dump(rep, fh, indent=1)
    md = report_md(rep, rep["machine"])
    with open(os.path.join(a.out, "report.md"), "w", encoding="utf-8") as fh:
        fh.write(md)
    if not a.no_figures:
        figures(rows, meta, rep, spec, a.out, a.gallery, a.device)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
