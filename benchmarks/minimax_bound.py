"""The smallest max cross-track error any controller can fly on a mission: minimax dynamic programming.

The model the wind envelope flies (eqs. 1-3: constant airspeed ``V``, lateral acceleration
``|a| <= a_max``, so a heading rate of at most ``a_max / V``, constant wind ``w``), from the
scenario's initial state, along its polyline, until the vehicle reaches an exit set (the
trapezoid: ``along`` metres of the last leg flown; the line: the first ``along`` metres). The
value of a state is the least, over control histories that reach the exit, of the largest
distance to the polyline on the way::

    J(s) = min_u max(d(s), J(f(s, u)))      (J = d on the exit set, +inf outside the grid)

computed by value iteration on a grid over ``(x, y, psi)`` (semi-Lagrangian: bilinear in ``x, y``;
the controls ``a in {-a_max, -a_max/2, 0, a_max/2, a_max}`` turn the heading by a whole number of
heading cells per step, so ``psi`` needs no interpolation: the step is ``dt = 2 dpsi V / a_max``).
Every flown trajectory of the model that reaches the exit is a candidate of the minimum, so
``J(start)`` estimates the **best possible** max cross-track error of the mission up to the exit,
the one no controller of this model can beat. It is a numerical estimate, not a proof: the grid
interpolation errs by up to about a cell either way (``--cells`` compares resolutions). The flight
that follows the value function (:func:`greedy_flight`, flown exactly, the grid only picks its
controls) is an **achievable** trajectory: its max distance is an upper bound on the best, and
where it is below a goal the goal is within reach of some controller. Every flown max XTE in
``docs/results/wind_envelope/envelope.csv`` is checked against ``J`` (printed where one is lower
by more than a cell).

Usage (NumPy; CuPy when ``--device cuda`` and a GPU is there)::

    python benchmarks/minimax_bound.py --cases trapezoid:0.7:90,line:0:0 --cells 0.2,0.1 \\
        --out docs/results/wind_envelope/minimax_bound.json
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from mppi_guidance_ros.core.backend import array_module, to_numpy  # noqa: E402
from mppi_guidance_ros.core.cost_to_go import bilinear, minimax_value  # noqa: E402
from mppi_guidance_ros.core.dynamics import step  # noqa: E402
from mppi_guidance_ros.core.path import Path  # noqa: E402
import wind_envelope as we  # noqa: E402

V, A_MAX = 10.0, 30.0
MISSIONS = {
    # waypoints, initial (x, y, psi), exit: (kind, value)
    "trapezoid": ([[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]], (0.0, 0.0, 0.0), 15.0),
    "line": ([[0.0, 0.0], [20.0, 20.0]], (0.0, 0.0, 0.0), 15.0),
}


def exit_mask(name, X, Y):
    """The exit set on the grid: the trapezoid's last leg flown ``along`` m (x <= 30 - along, within
    5 m of the leg); the line's first ``along`` m (arc >= along)."""
    wps, _, along = MISSIONS[name]
    if name == "trapezoid":
        return (X <= wps[2][0] - along) & (np.abs(Y - wps[3][1]) <= 5.0)
    d = np.array(wps[1]) - np.array(wps[0])
    d = d / np.linalg.norm(d)
    return (X - wps[0][0]) * d[0] + (Y - wps[0][1]) * d[1] >= along


def envelope_duration(name, lam):
    """The flight time ``benchmarks/wind_envelope.py`` allows the constant-wind case (its scenario
    file's path, not the shorter line of :data:`MISSIONS`)."""
    return we.case_duration(we.scenario_data(name)["waypoints"], lam)


def solve(name, lam, dir_deg, cell, dpsi_deg=5.0, margin=6.0, xp=np, max_time=None, settle_time=20.0, tol=1e-5,
          trajectory=False):
    """``(J at the start, iterations, seconds)`` for one mission and constant wind; with ``trajectory``
    a fourth item, the flight that follows the value function from the start (:func:`greedy_flight`).

    Iteration ``n`` gives the best over trajectories that reach the exit within ``n`` steps, so the
    value only falls as ``n`` grows; it stops when the grid has converged, when the start's value
    has not moved for ``settle_time`` seconds of flight, or after ``max_time`` seconds of flight (by
    default the case's duration in the wind envelope: a slower trajectory is not a completion there)."""
    wps, (x0, y0, psi0), _ = MISSIONS[name]
    max_time = envelope_duration(name, lam) if max_time is None else max_time
    path = Path(wps)
    w = lam * V
    wind = (w * math.cos(math.radians(dir_deg)), w * math.sin(math.radians(dir_deg)))
    sol = minimax_value(path, wind, V, A_MAX, lambda X, Y: exit_mask(name, X, Y), cell, dpsi_deg, margin,
                        distance_weight=0.0, max_time=max_time, tol=tol, xp=xp, watch=(x0, y0, psi0),
                        settle_time=settle_time)
    k0 = int(round(psi0 / sol.dpsi)) % sol.J.shape[0]   # the start's heading cell (psi0 is on the grid)
    out = (bilinear(sol.J[k0], sol.xs, sol.ys, cell, x0, y0), sol.iterations, sol.seconds)
    if trajectory:
        X, Y = np.meshgrid(sol.xs, sol.ys, indexing="ij")
        out = out + (greedy_flight(to_numpy(sol.J), to_numpy(sol.T), sol.xs, sol.ys, sol.dpsi, sol.dt, sol.moves,
                                   cell, (x0, y0, k0), exit_mask(name, X, Y), path, max_time, wind, out[0]),)
    return out


def greedy_flight(J, T, xs, ys, dpsi, dt, moves, cell, start, ex, path, max_time, wind, promise, tie=0.01):
    """The flight that takes, at every step, of the controls whose next state's value is at most
    ``promise`` (the start's value; or the least value, if larger) plus ``tie`` [m], the one whose
    value was reached in the fewest steps (``T``: the quickest to the exit that keeps the promise):
    rows ``(t, x, y, psi, a, d)`` until the exit set (or ``max_time``), ``d`` the largest distance
    to the path over the step's arc. It is flown exactly (the grid only chooses the controls), so
    its max ``d`` is achievable: an upper bound on the best, which ``J(start)`` estimates to about
    a grid cell either way."""
    x, y, k = start
    P = J.shape[0]
    rows = []

    def steps(kk, px, py):
        i, j = int(math.floor((px - xs[0]) / cell)), int(math.floor((py - ys[0]) / cell))
        if not (0 <= i < len(xs) - 1 and 0 <= j < len(ys) - 1):
            return 1 << 30
        return int(T[kk, i:i + 2, j:j + 2].max())

    for n in range(int(max_time / dt) + 1):
        d = float(path.distance(np.array([x]), np.array([y]))[0])
        fi, fj = int(round((x - xs[0]) / cell)), int(round((y - ys[0]) / cell))
        if 0 <= fi < len(xs) and 0 <= fj < len(ys) and ex[fi, fj]:
            rows.append((n * dt, x, y, k * dpsi, 0.0, d))
            break
        cand = []
        for m, ax, ay in moves:
            nx_, ny_ = x + ax[k] * cell, y + ay[k] * cell
            cand.append((bilinear(J[(k + m) % P], xs, ys, cell, nx_, ny_), steps((k + m) % P, nx_, ny_), m, nx_, ny_))
        # any next state whose value stays within the start's (the promised maximum) keeps the promise;
        # of those, the quickest to the exit
        limit = max(min(c[0] for c in cand), promise) + tie
        _, _, m, nx_, ny_ = min((c for c in cand if c[0] <= limit), key=lambda c: (c[1], c[0]))
        # the largest distance along the step's arc (10 points), not only at its ends
        f = np.linspace(0.1, 1.0, 10)
        ax_, ay_, _ = step(np.full(10, x), np.full(10, y), k * dpsi, m * A_MAX / 2, wind[0], wind[1], V, dt * f)
        d = max(d, float(path.distance(ax_, ay_).max()))
        rows.append((n * dt, x, y, k * dpsi, m * dpsi * V / dt, d))
        x, y, k = nx_, ny_, (k + m) % P
    return np.array(rows)


def figure(cases, cell, dpsi, path_png):
    """One panel per case: the value function's flight (achievable, see :func:`greedy_flight`) against
    MPPI ``robust`` and NPFG as the wind envelope flies them, near the trapezoid's (30, 20) corner."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(1, len(cases), figsize=(4.6 * len(cases), 4.4), squeeze=False)
    for ax, (name, lam, dd) in zip(axes[0], cases):
        j, _, _, tr = solve(name, lam, dd, cell, dpsi, trajectory=True)
        th = math.radians(dd)
        case = dict(path=name, kind="constant", lam=lam, dir_deg=dd,
                    wind={"model": "constant", "x": lam * V * math.cos(th), "y": lam * V * math.sin(th)})
        scn = we.case_scenario(case, ("mppi_robust", "npfg"))
        wps = np.array(MISSIONS[name][0])
        ax.plot(wps[:, 0], wps[:, 1], "k-", lw=1, label="path")
        ax.plot(tr[:, 1], tr[:, 2], "g-", lw=2, label=f"DP flight, achievable (max {tr[:, 5].max():.2f} m)")
        for run, col in zip(scn.runs, ("C0", "C3")):
            r, _ = we.fly(scn, run)
            ax.plot(r.series["x"], r.series["y"], col, lw=1.2,
                    label=f"{run.name} (max {r.max_cross_track_error:.2f} m)")
        if lam > 0:
            ax.annotate("", xy=(8 + 3 * math.cos(th), 10 + 3 * math.sin(th)), xytext=(8, 10),
                        arrowprops=dict(arrowstyle="->", color="0.4"))
            ax.text(8, 8.5, f"wind {lam:.1f} V", color="0.4", ha="center", fontsize=8)
        ax.set_title(f"{name}, wind {lam:.1f} V towards {dd} deg (J = {j:.2f} m)", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(-3, 38)
        ax.set_ylim(-5, 27)
        ax.set_xlabel("x (east) [m]")
        ax.legend(fontsize=7, loc="lower right")
    axes[0][0].set_ylabel("y (north) [m]")
    fig.tight_layout()
    fig.savefig(path_png, dpi=110)
    print(f"wrote {path_png}")


def _job(job):
    (name, lam, dd), cell, dpsi, device = job
    j, it, sec, flight = solve(name, lam, dd, cell, dpsi, xp=array_module(device), trajectory=True)
    last = flight[-1]
    reached = bool(exit_mask(name, np.array([last[1]]), np.array([last[2]]))[0])
    return j, it, sec, float(flight[:, 5].max()), float(last[0]), reached


def full_left_turn_peak(wx, wy, dt=2e-5, t_end=1.5):
    """The line's start-up in closed form (integrated finely): the largest distance from the line
    y = x of the flight from (0, 0), heading east (45 deg right of the line), that turns left at
    ``a_max`` from the first instant in the constant wind ``(w_x, w_y)``, until the distance stops
    growing. Where the start-up is the largest excursion of the mission (winds that blow the vehicle
    off the line or along it: towards 270, 315 and 0 deg), this is the best possible max XTE: any
    later or gentler turn lets it run further off."""
    x = y = psi = 0.0
    peak = 0.0
    for _ in range(int(t_end / dt)):
        x += (V * math.cos(psi) + wx) * dt
        y += (V * math.sin(psi) + wy) * dt
        psi += A_MAX / V * dt
        d = abs(x - y) / math.sqrt(2.0)
        if d < peak - 1e-3:
            break
        peak = max(peak, d)
    return peak


def line_start_up(ref):
    """Rows ``(lam, dir, best, {controller: flown max XTE})`` for the line's start-up cases."""
    out = []
    for lam in [round(0.1 * i, 1) for i in range(10)]:
        for dd in ([0] if lam == 0 else [0, 270, 315]):
            th = math.radians(dd)
            best = full_left_turn_peak(lam * V * math.cos(th), lam * V * math.sin(th))
            out.append({"lam": lam, "dir_deg": dd, "best": best, "flown": ref.get(("line", lam, dd), {})})
    return out


def flown(csv_path):
    """``{(path, lam, dir): {controller: max_xte}}`` of the completed constant-wind runs."""
    out = {}
    if not os.path.exists(csv_path):
        return out
    for r in csv.DictReader(open(csv_path, encoding="utf-8")):
        if r["kind"] == "constant" and r["completed"] == "True":
            out.setdefault((r["path"], float(r["lam"]), int(r["dir_deg"])), {})[r["controller"]] = float(r["max_xte"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="line:0:0,trapezoid:0:0,trapezoid:0.7:90",
                    help="comma-separated path:lambda:direction_deg (constant wind lambda V towards direction)")
    ap.add_argument("--cells", default="0.2,0.1", help="grid cells [m] to compare, comma-separated")
    ap.add_argument("--dpsi", type=float, default=5.0, help="heading cell [deg]")
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--jobs", type=int, default=1, help="cases in parallel (CPU processes)")
    ap.add_argument("--envelope", default=os.path.join(os.path.dirname(HERE), "docs", "results", "wind_envelope",
                                                        "envelope.csv"))
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--figure", default=None, help="also draw the best flights against MPPI robust and NPFG "
                    "(first cell of --cells; trapezoid cases) into this PNG")
    ap.add_argument("--line-start-up", action="store_true",
                    help="only the line's start-up cases, in closed form (full_left_turn_peak), against the envelope")
    a = ap.parse_args(argv)
    ref = flown(a.envelope)
    if a.line_start_up:
        rows = line_start_up(ref)
        for r in rows:
            f = r["flown"]
            print(f"line {r['lam']:.1f} V towards {r['dir_deg']:3d} deg: best {r['best']:.4f} m; " + ", ".join(
                f"{k} +{1e3 * (v - r['best']):.1f} mm" for k, v in sorted(f.items(), key=lambda kv: kv[1])))
        if a.out:
            with open(a.out, "w", encoding="utf-8") as fh:
                json.dump({"what": "line start-up: best possible max XTE (full left turn from t = 0) against the "
                           "envelope's flown max XTE", "cases": rows}, fh, indent=1)
        return
    cases = []
    for c in a.cases.split(","):
        name, lam, dd = c.split(":")
        if name not in MISSIONS:
            ap.error(f"--cases: unknown path {name!r} in {c!r} (expected one of {', '.join(MISSIONS)})")
        cases.append((name, float(lam), int(dd)))
    jobs = [(c, float(cell), a.dpsi, a.device) for c in cases for cell in a.cells.split(",")]
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            done = list(ex.map(_job, jobs))
    else:
        done = [_job(j) for j in jobs]
    rows = []
    for (name, lam, dd) in cases:
        row = {"path": name, "lam": lam, "dir_deg": dd, "bound": {}, "achievable": {}, "flight_time": {},
               "flight_reached_exit": {}, "iterations": {}, "seconds": {}}
        for (c, cell, _, _), (j, it, sec, ach, tf, reached) in zip(jobs, done):
            if c == (name, lam, dd):
                key = str(cell)
                row["bound"][key], row["achievable"][key], row["flight_time"][key] = j, ach, round(tf, 2)
                row["flight_reached_exit"][key] = reached
                if not reached:
                    row["achievable"][key] = None  # not a completed flight: no upper bound
                row["iterations"][key], row["seconds"][key] = it, round(sec, 1)
                print(f"{name} {lam:.1f} V towards {dd:3d} deg, cell {cell} m, dpsi {a.dpsi} deg: best max XTE "
                      f"{j:.3f} m, its flight {ach:.3f} m in {tf:.1f} s"
                      f"{'' if reached else ' (DID NOT REACH THE EXIT)'} "
                      f"({it} iterations, {sec:.0f} s)", flush=True)
        row["flown"] = ref.get((name, lam, dd), {})
        tol = max(float(c) for c in row["bound"])
        below = {k: v for k, v in row["flown"].items() if v < min(row["bound"].values()) - tol}
        if below:
            print(f"  CHECK: flown below the bound by more than a cell: {below}")
        if row["flown"]:
            order = sorted(row["flown"].items(), key=lambda kv: kv[1])
            print("  flown: " + ", ".join(f"{k} {v:.2f}" for k, v in order))
        rows.append(row)
    if a.figure:
        figure([c for c in cases if c[0] == "trapezoid"], float(a.cells.split(",")[0]), a.dpsi, a.figure)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as fh:
            json.dump({"machine": platform.machine(), "python": platform.python_version(), "device": a.device,
                       "dpsi_deg": a.dpsi, "exit": "trapezoid: 15 m flown along the last leg; line: the first 15 m",
                       "cases": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
