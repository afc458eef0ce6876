"""One campaign flight again, alone: its flight number decoded, its scenario written as a scenario file.

:func:`scenario_data` turns a flight's case into the mapping of a scenario file (the campaign's
base scenario file with the flight's path, start, duration and wind, the one run with its final
MPPI settings spelled out, and both presets empty so that no preset changes them), which
``mppi_guidance_demo --scenario-file F --runs RUN --seed SEED`` flies to the result of
``run_closed_loop(case.scenario, case.run, seed=case.seed)``: for random missions exactly (every
number is written as the float the case holds), otherwise to round-off (the start heading goes
through degrees).
"""

from __future__ import annotations

import copy
import math
import shlex

import numpy as np
import yaml

from ..scenario import read_scenario_data
from ..validation import ConfigError
from .spec import CampaignSpec, flight_case

PROG = "mppi_guidance_campaign"


def decode_flight(spec: CampaignSpec, flight: int) -> tuple:
    """``(variation, path, run, point)`` of a flight number (:mod:`.planner`'s numbering); a number the
    campaign does not fly raises :class:`ConfigError` naming it."""
    nr, npt, npa = len(spec.runs), len(spec.sweep_points()), len(spec.path_names())
    top = spec.flights * npa * nr * npt
    if isinstance(flight, bool) or not isinstance(flight, (int, np.integer)) or not 0 <= flight < top:
        raise ConfigError(f"flight: expected an integer in [0, {top}), got {flight!r}")
    rest, pi = divmod(int(flight), npt)
    rest, ri = divmod(rest, nr)
    v, pa = divmod(rest, npa)
    if pi and spec.runs[ri].controller != "mppi":
        raise ConfigError(f"flight: {flight} is a sweep point of run {spec.runs[ri].name!r}, which flies point 0 only")
    return v, pa, ri, pi


def case_of_flight(spec: CampaignSpec, flight: int):
    """The :class:`~.spec.FlightCase` of a flight number (its ``flight`` attribute set)."""
    v, pa, ri, pi = decode_flight(spec, flight)
    case = flight_case(spec, v, ri, pi, path=pa)
    case.flight = int(flight)
    return case


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


def scenario_data(spec: CampaignSpec, case) -> dict:
    """The scenario-file mapping of one flight (see the module docstring)."""
    data, _ = read_scenario_data(spec.scenario.source or spec.scenario_ref)
    data = copy.deepcopy(data)
    scn, run, var = case.scenario, case.run, case.variation
    flight = getattr(case, "flight", None)
    data["name"] = f"{spec.name}_flight_{flight}" if flight is not None else f"{spec.name}_variation_{var.index}"
    data["description"] = (f"Flight {flight} of campaign {spec.name} (variation {var.index}, run {run.name}, seed "
                           f"{case.seed}): fly it with --runs {run.name} --seed {case.seed}")
    data["duration"] = float(scn.duration)
    data["waypoints"] = scn.path.waypoints.tolist()
    if var.mission is not None:
        x, y, deg = var.mission.start
        x, y, deg = x + var.dx, y + var.dy, deg + var.dheading_deg
    else:
        x, y, h = scn.initial_state
        deg = math.degrees(h)
    data["initial_state"] = {"x": float(x), "y": float(y), "heading_deg": float(deg)}
    data["wind"] = scn.wind.describe()
    if scn.vehicle.active:
        data["vehicle"] = scn.vehicle.to_dict()
    data["presets"] = {"paper": {}, "fast": {}}
    raw = next(r for r in data["runs"] if isinstance(r, dict) and r.get("name") == run.name)
    raw = copy.deepcopy(raw)
    if run.mppi is not None:
        own = raw.get("mppi") or {}
        raw["mppi"] = dict(run.mppi.to_dict(), **({"cost": own["cost"]} if "cost" in own else {}))
    if "wind" in raw and run.wind is not scn.wind:
        raw["wind"] = run.wind.describe()
    data["runs"] = [raw]
    return _plain(data)


def write_scenario(spec: CampaignSpec, case, path: str) -> str:
    """Write a flight's scenario file; returns the ``mppi_guidance_demo`` command that flies it."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"# {PROG}: flight {getattr(case, 'flight', '?')} of campaign {spec.name}, written to be flown alone\n")
        yaml.safe_dump(scenario_data(spec, case), fh, sort_keys=False, default_flow_style=None, width=120)
    return demo_command(path, case)


def demo_command(path: str, case) -> str:
    return (f"mppi_guidance_demo --scenario-file {shlex.quote(path)} --engine core --device cpu --runs "
            f"{shlex.quote(case.run.name)} --seed {case.seed}")


def replay_command(meta: dict, flight: int) -> str | None:
    """The ``mppi_guidance_campaign`` command that flies one flight of a part again alone (``None``
    without the campaign's arguments in ``meta``)."""
    args = meta.get("replay_args")
    if not args:
        return None
    return " ".join([PROG] + [shlex.quote(a) for a in args] + ["--flight", str(flight), "--output",
                                                                 f"replay_{flight}"])
