"""The controllers on a vehicle with roll dynamics (core/vehicle.py): a scenario flown by each controller for a sweep
of roll time constants and roll-rate limits, as a markdown table (completion time, max cross-track error, sign
changes of the command per second).

The guidance laws assume the commanded lateral acceleration is flown at once (the paper's vehicle); so do MPPI's
rollouts unless a run's name carries ``+model`` (its rollouts fly the vehicle's roll model, ``mppi.roll_*`` set to the
vehicle's), ``+vehicle`` (that and config/vehicle.yaml's smoothing, read from the file: ``noise_correlation``, ``savgol_window``) or
``+sgN`` (the plan smoothed by a Savitzky-Golay filter of N values, ``mppi.savgol_window``).

    python benchmarks/roll_lag.py                                    # trapezoid_strong_wind, fast preset
    python benchmarks/roll_lag.py --runs mppi_robust,mppi_robust+model+sg9,npfg
    python benchmarks/roll_lag.py --scenario trapezoid_wind --runs mppi_with_ndo --preset paper
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dataclasses import replace  # noqa: E402

from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: E402
from mppi_guidance_ros.core.scenario import parse_scenario, read_scenario_data  # noqa: E402

def vehicle_smoothing() -> dict:
    """config/vehicle.yaml's smoothing settings of the controller (the file is their one home)."""
    import yaml  # noqa: PLC0415

    with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "config", "vehicle.yaml"),
              encoding="utf-8") as fh:
        p = yaml.safe_load(fh)["/**/mppi_controller"]["ros__parameters"]
    return {k: p[k] for k in ("noise_correlation", "savgol_window")}


VEHICLES = [("ideal (the paper's)", {}), ("tau 0.1 s", {"roll_time_constant": 0.1}),
            ("tau 0.3 s", {"roll_time_constant": 0.3}), ("tau 0.5 s", {"roll_time_constant": 0.5}),
            ("roll rate <= 180 deg/s", {"roll_rate_max_deg": 180.0}),
            ("roll rate <= 60 deg/s", {"roll_rate_max_deg": 60.0}),
            ("realistic: tau 0.5 s, 60 deg/s", {"roll_time_constant": 0.5, "roll_rate_max_deg": 60.0})]


def _variant(scn, spec: str):
    """The run ``name[+model][+sgN]`` of ``scn`` (module docstring)."""
    name, *mods = spec.split("+")
    run = scn.run(name)
    over = {}
    for m in mods:
        if m == "model":
            over.update(roll_time_constant=scn.vehicle.time_constant, roll_rate_max_deg=scn.vehicle.rate_max_deg,
                        roll_max_deg=scn.vehicle.roll_max_deg)
        elif m == "vehicle":   # config/vehicle.yaml's controller: the model, correlated noise, the smoothing
            over.update(roll_time_constant=scn.vehicle.time_constant, roll_rate_max_deg=scn.vehicle.rate_max_deg,
                        roll_max_deg=scn.vehicle.roll_max_deg, **vehicle_smoothing())
        elif m.startswith("sg") and m[2:].isdigit():
            over["savgol_window"] = int(m[2:])
        else:
            raise SystemExit(f"--runs: {spec!r}: unknown modifier {m!r} (model, vehicle, sgN)")
    if over and run.mppi is None:
        raise SystemExit(f"--runs: {spec!r}: {name} is not an MPPI run")
    return replace(run, mppi=replace(run.mppi, **over)) if over else run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="trapezoid_strong_wind")
    p.add_argument("--runs", default="mppi_robust,mppi_robust+model,mppi_robust+vehicle,npfg,l1,pursuit")
    p.add_argument("--preset", default="fast", choices=("paper", "fast"))
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    data, _ = read_scenario_data(a.scenario)
    runs = a.runs.split(",")
    print(f"{a.scenario}, {a.preset} preset, seed {a.seed}: time to complete [s] (X: not completed), max XTE [m], "
          "command sign changes per s\n")
    print("| vehicle | " + " | ".join(runs) + " |")
    print("|---|" + "---|" * len(runs))
    for label, veh in VEHICLES:
        scn = parse_scenario({**data, "vehicle": veh} if veh else data, a.preset)
        cells = []
        for rn in runs:
            r = run_closed_loop(scn, _variant(scn, rn), seed=a.seed, keep_predictions=0)
            t = f"{r.time_to_complete:.1f}" if r.completed else "X"
            cells.append(f"{t}, {r.max_cross_track_error:.2f}, {r.smoothness['sign_changes_per_s']:.1f}")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
