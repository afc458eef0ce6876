"""Closed laps and paths that come back to themselves, flown by the shipped MPPI controller, NPFG and the
same MPPI without the cost-to-go term: completion time, max cross-track error, extra heading turned, cost.

The shipped controller is the ``robust`` preset (config/mppi_controller.yaml's: the minimax cost-to-go at weight 3,
the saturated samples and prefixes, rewarm_wind, plan_margin) at the fast preset's sizes (K = 1024,
N = 20 at 0.05 s, lambda 0.2), NDO wind estimate, jit backend. The loop detector: the heading turned over the
flight (signed, integrated) less the path's own turn; a loop adds about 360 deg.

Usage::

    python benchmarks/closed_laps.py                 # the table of docs/results/closed_laps.md
    python benchmarks/closed_laps.py --sweep         # every shape in winds up to 0.9 V from 8 directions
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: E402
from mppi_guidance_ros.core.scenario import parse_scenario  # noqa: E402

V = 10.0
SHIPPED_COST = {"cost": "robust"}   # the shipped controller's terms (core/settings.py ROBUST_COST)
SCORE = {"cost": "weights", "path_distance": 1.0, "target_distance": 0.5,
         "heading_error": {"weight": 1.0, "reference": "track", "form": "abs"},
         "progress": {"weight": 2.0, "reference": "target"}}
CONTROLLERS = {   # cost robust brings the shipped sampling settings (core/settings.py ROBUST_MPPI)
    "mppi": {"controller": "mppi", "mppi": {"cost": SHIPPED_COST}},
    "mppi_ctg0": {"controller": "mppi", "mppi": {"cost": {**SHIPPED_COST, "cost_to_go": 0.0}}},
    "npfg": {"controller": "npfg"},
}


def polygon(n, r, phase=-90.0):
    """A closed lap of a regular ``n``-gon of circumradius ``r`` [m], starting (and ending) at its first corner."""
    pts = [[r * math.cos(math.radians(phase + 360.0 * k / n)), r * math.sin(math.radians(phase + 360.0 * k / n))]
           for k in range(n)]
    pts = [[round(x - pts[0][0], 6), round(y - pts[0][1], 6)] for x, y in pts]
    return pts + [pts[0]]


def lawnmower(legs=4, length=60.0, spacing=15.0):
    wp = []
    for i in range(legs):
        xs = (0.0, length) if i % 2 == 0 else (length, 0.0)
        wp += [[xs[0], i * spacing], [xs[1], i * spacing]]
    return wp


SHAPES = {
    "square60": [[0, 0], [60, 0], [60, 60], [0, 60], [0, 0]],
    "square80": [[0, 0], [80, 0], [80, 80], [0, 80], [0, 0]],
    "triangle40": [[0, 0], [40, 0], [20, 34.641], [0, 0]],
    "hexagon20": polygon(6, 20.0),
    "orbit12_r25": polygon(12, 25.0),
    "lawnmower15": lawnmower(),
    "out_and_back": [[0, 0], [60, 0], [0, 0.5]],
    "trapezoid": [[0, 0], [20, 0], [30, 20], [0, 20]],
}
# (shape, wind speed [m/s], direction the wind blows towards [deg])
TABLE = [("square60", 6.0, 120.0), ("square80", 6.0, 250.0), ("triangle40", 6.0, 120.0), ("hexagon20", 6.0, 30.0),
         ("orbit12_r25", 6.0, 200.0), ("lawnmower15", 6.0, 120.0), ("out_and_back", 6.0, 120.0),
         ("square60", 9.0, 300.0)]


def path_length(wp):
    return float(np.hypot(*np.diff(np.asarray(wp, float), axis=0).T).sum())


def scenario(wp, wind, ctrl, duration=None):
    seg = np.diff(np.asarray(wp, float), axis=0)
    d = {"name": "closed_lap", "duration": duration or max(60.0, 3 * path_length(wp) / V + 30.0), "sim_dt": 0.01,
         "airspeed": V, "look_ahead": 5.0, "a_max": 30.0, "pursuit": {"gain": 2.0},
         "ndo": {"gain_x": 20.0, "gain_y": 20.0},
         "presets": {"paper": {}, "fast": {"samples": 1024, "horizon": 20, "control_dt": 0.05}},
         "waypoints": wp,
         "initial_state": {"x": wp[0][0], "y": wp[0][1], "heading_deg": math.degrees(math.atan2(seg[0, 1], seg[0, 0]))},
         "score": SCORE,
         "mppi": {"samples": 1024, "horizon": 20, "control_dt": 0.05, "lambda": 0.2, "noise_sigma": 10.0,
                  "nu": 1000.0, "warmup_iterations": 10, "control_weight": 0.0001},
         "wind": {"model": "constant", "x": float(wind[0]), "y": float(wind[1])},
         "npfg": {"period": 1.5, "damping": 0.7},
         "runs": [{"name": ctrl, "wind_estimate": "ndo", **copy.deepcopy(CONTROLLERS[ctrl])}]}
    return parse_scenario(d, "fast")


def extra_turn_deg(heading, wp):
    """The heading turned over the flight (signed) less the path's own turn [deg]: about +-360 per loop (a
    hairpin of the path, about 180 deg, may be flown either way round)."""
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    seg = np.diff(np.asarray(wp, float), axis=0)
    turns = wrap(np.diff(np.arctan2(seg[:, 1], seg[:, 0])))
    raw = math.degrees(float(wrap(np.diff(np.asarray(heading))).sum() - turns.sum()))
    hairpins = int((np.abs(turns) > math.radians(170.0)).sum())   # turned either way round: +-360 each
    return min((raw - 360.0 * k for k in range(-hairpins, hairpins + 1)), key=abs)


def backwards_s(res, path):
    """Seconds of flight with the ground course more than 120 deg off the direction of the virtual target's leg
    (a turn-around; a sharp corner's turn adds a fraction of a second)."""
    s = res.series
    x, y, t = (np.asarray(s[k]) for k in ("x", "y", "t"))
    if len(t) < 3:
        return 0.0
    vx, vy = np.gradient(x, t), np.gradient(y, t)
    seg, arc, legs = 0, 0.0, np.empty(len(t), dtype=int)
    for i, (tx, ty) in enumerate(zip(s["target_x"], s["target_y"])):
        hit = path.locate_from(seg, arc, float(tx), float(ty), tol=1e-3)
        if hit is not None:
            seg, arc = hit
        legs[i] = seg
    d = path.direction[legs]
    off = (vx * d[:, 0] + vy * d[:, 1]) < -0.5 * np.hypot(vx, vy)
    return float(off.sum() * (t[1] - t[0]))


def fly(shape, speed, towards_deg, ctrl, seed=2, backend="jit"):
    wp = SHAPES[shape] if isinstance(shape, str) else shape
    wind = (speed * math.cos(math.radians(towards_deg)), speed * math.sin(math.radians(towards_deg)))
    scn = scenario(wp, wind, ctrl)
    res = run_closed_loop(scn, scn.runs[0], seed=seed, backend=backend)
    extra = extra_turn_deg(res.series["heading"], wp)
    return {"shape": shape, "wind": speed, "towards": towards_deg, "controller": ctrl, "completed": res.completed,
            "time": res.time_to_complete, "max_xte": res.max_cross_track_error, "extra_turn": extra,
            "loops": int(round(abs(extra) / 360.0)), "cost": res.cost_sum, "backwards": backwards_s(res, scn.path),
            "grids": (res.cost_to_go or {}).get("requests")}


def row_text(r):
    t = f"{r['time']:.2f}" if r["time"] is not None else "not done"
    g = "" if r["grids"] is None else str(r["grids"])
    return (f"| {r['shape']} | {r['wind']:g} m/s to {r['towards']:g}° | {r['controller']} | {t} | {r['max_xte']:.2f} | "
            f"{r['extra_turn']:+.0f} | {r['loops']} | {r['backwards']:.1f} | {r['cost']:.0f} | {g} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", action="store_true", help="every shape, winds 0.6 and 0.9 V from 8 directions "
                    "(the shipped controller alone)")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--shapes", default="", help="comma-separated shapes (default: all)")
    a = ap.parse_args(argv)
    print("| path | wind | controller | completes [s] | max XTE [m] | extra turn [deg] | loops | backwards [s] | cost "
          "| grids |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    if a.sweep:
        shapes = a.shapes.split(",") if a.shapes else list(SHAPES)
        cases = [(s, sp, d, "mppi") for s in shapes for sp in (6.0, 9.0) for d in range(0, 360, 45)]
    else:
        cases = [(s, sp, d, c) for s, sp, d in TABLE for c in CONTROLLERS
                 if not a.shapes or s in a.shapes.split(",")]
    for s, sp, d, c in cases:
        print(row_text(fly(s, sp, d, c, seed=a.seed)), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
