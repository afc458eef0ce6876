"""The node parameters of a scenario run: ``{node_name: {param: value}}`` (:func:`node_parameters`), each
node's set built from the scenario and the run as the core engine flies them."""

from __future__ import annotations

import dataclasses

import numpy as np
from rclpy.parameter import Parameter

from ..core import limits, settings
from ..core.scenario import RunSpec, Scenario
from ..nodes.l1_guidance import L1GuidanceNode
from ..nodes.mppi_controller import MppiControllerNode, mppi_specs
from ..nodes.npfg_guidance import NpfgGuidanceNode
from ..nodes.pursuit_guidance import PursuitGuidanceNode


def _floats(v):
    return [float(x) for x in v]


def simulator_parameters(scn: Scenario, run: RunSpec, mode: str = "lockstep", real_time_factor: float = 1.0,
                         command_timeout: float = 10.0, start_subscribers: int = 0) -> dict:
    """Parameters of ``uav_simulator`` for a scenario run."""
    p = {"airspeed": float(scn.airspeed), "sim_dt": float(scn.sim_dt), "a_max": float(scn.a_max),
         "initial.x": float(scn.initial_state[0]), "initial.y": float(scn.initial_state[1]),
         "initial.yaw": float(scn.initial_state[2]), "mode": mode, "real_time_factor": float(real_time_factor),
         "command_timeout": float(command_timeout), "duration": float(scn.duration),
         "start_subscribers": int(start_subscribers),
         "vehicle.roll_time_constant": scn.vehicle.time_constant, "vehicle.roll_rate_max_deg": scn.vehicle.rate_max_deg,
         "vehicle.roll_max_deg": scn.vehicle.roll_max_deg}
    w = run.wind.describe()
    p["wind.model"] = w["model"]
    for k, v in w.items():
        if k == "model":
            continue
        if isinstance(v, (list, tuple)):
            p[f"wind.{k}"] = _floats(v)
        elif isinstance(v, bool) or isinstance(v, int) and k in ("components", "seed"):
            p[f"wind.{k}"] = int(v)
        else:
            p[f"wind.{k}"] = float(v)
    return p


def target_parameters(scn: Scenario) -> dict:
    return {"waypoints": _floats(np.asarray(scn.path.waypoints).ravel()), "look_ahead": float(scn.look_ahead)}


def ndo_parameters(scn: Scenario, run: RunSpec) -> dict:
    return {"gain_x": float(run.ndo_gain[0]), "gain_y": float(run.ndo_gain[1]), "airspeed": float(scn.airspeed),
            "stamp_period": float(scn.sim_dt)}


def cost_parameters(cost) -> dict:
    """``cost.*`` parameters reproducing a core :class:`CostModel`: the value of every cost and cost-to-go row
    of :mod:`~mppi_guidance_ros.core.settings` with a node parameter that the node's cost type reads (pursuit
    and complex fly as themselves, robust and weights as the weights that spell them out).

    The cost-to-go grid's ``delay`` has none: the node computes the grid in a worker process (real time), so a
    run with the term is not step-for-step the core engine's, which hands the grid out a fixed delay after its
    request."""
    kind = cost.name if cost.name in ("pursuit", "complex") else "weights"
    p = {}
    for s in settings.node_rows():
        if s.group == "mppi" or (s.presets and kind not in s.presets):
            continue
        v = kind if s.attr == "name" else getattr(cost.cost_to_go_settings if s.group == "cost_to_go" else cost,
                                                     s.attr)
        p[s.node] = _floats(np.asarray(v, dtype=float).ravel()) if s.type is tuple else s.type(v)
    return p


def mppi_parameters(scn: Scenario, run: RunSpec, device: str = "cpu", seed: int = 0,
                    backend: str = "auto") -> dict:
    known = {s.name: s for s in mppi_specs()}
    p = {}
    for k, v in run.mppi.to_dict().items():
        if k not in known:
            raise ValueError(f"mppi_controller has no parameter for the core's MPPI setting {k!r}")
        d = known[k].default
        p[k] = bool(v) if isinstance(d, bool) else int(v) if isinstance(d, int) else float(v)
    p.update({"airspeed": float(scn.airspeed), "look_ahead": float(scn.look_ahead),
              "use_wind_estimate": run.wind_estimate != "none", "device": device, "backend": backend,
              "seed": int(seed),
              # the core engine takes every estimate: so does the controller here (the limit's top)
              "max_wind": float(limits.LIMITS["max_wind"][1]),
              # the drawn candidates are a subset of the samples (a scenario may have K < 32)
              "candidates_count": min(int(known["candidates_count"].default), int(run.mppi.samples))})
    p.update(cost_parameters(run.cost))
    return p


def pursuit_parameters(scn: Scenario, run: RunSpec) -> dict:
    return {"gain": float(run.pursuit_gain), "look_ahead": float(scn.look_ahead), "airspeed": float(scn.airspeed),
            "a_max": float(scn.a_max)}


def _baseline_wind(run: RunSpec) -> dict:
    # the core engine hands L1 and NPFG every estimate: so does the node here (the limit's top)
    return {"use_wind_estimate": run.wind_estimate != "none", "max_wind": float(limits.LIMITS["max_wind"][1])}


def l1_parameters(scn: Scenario, run: RunSpec) -> dict:
    return {"gain": float(run.l1.gain), "look_ahead": float(scn.look_ahead), "airspeed": float(scn.airspeed),
            "a_max": float(scn.a_max), **_baseline_wind(run)}


def npfg_parameters(scn: Scenario, run: RunSpec) -> dict:
    # the node's parameters carry the names of the core's NPFGConfig fields
    return {**{k: float(v) for k, v in dataclasses.asdict(run.npfg).items()},
            "look_ahead": float(scn.look_ahead), "airspeed": float(scn.airspeed), "a_max": float(scn.a_max),
            **_baseline_wind(run)}


# The node (name, class) that flies each core controller.
CONTROLLER_NODES = {"mppi": ("mppi_controller", MppiControllerNode), "l1": ("l1_guidance", L1GuidanceNode),
                    "npfg": ("npfg_guidance", NpfgGuidanceNode), "pursuit": ("pursuit_guidance", PursuitGuidanceNode)}


def node_parameters(scn: Scenario, run: RunSpec, device: str = "cpu", seed: int = 0, backend: str = "auto",
                    **sim_kw) -> dict:
    """``{node_name: {param: value}}`` for every node a run needs (also what a params file holds)."""
    out = {"virtual_target": target_parameters(scn)}
    if run.wind_estimate == "ndo":
        out["ndo_estimator"] = ndo_parameters(scn, run)
    out[CONTROLLER_NODES[run.controller][0]] = (
        mppi_parameters(scn, run, device, seed, backend) if run.controller == "mppi" else
        {"l1": l1_parameters, "npfg": npfg_parameters, "pursuit": pursuit_parameters}[run.controller](scn, run))
    out["uav_simulator"] = simulator_parameters(scn, run, **sim_kw)
    return out


def _overrides(d: dict, use_sim_time: bool = True, lean: bool = False) -> list[Parameter]:
    ps = [Parameter(k, value=v) for k, v in d.items()]
    ps.append(Parameter("use_sim_time", value=use_sim_time))
    if lean:
        ps.append(Parameter("start_type_description_service", value=False))
    return ps
