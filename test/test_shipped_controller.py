"""``robust`` is one controller everywhere: the scenario schema, the node's defaults and its shipped file, a
campaign run, fleet mode and the wind envelope build the same MPPI settings and cost; overriding one term works
the same on the node as in the core."""

from __future__ import annotations

import dataclasses
import os
import sys

import pytest
import yaml

from mppi_guidance_ros.core import settings
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.scenario import parse_scenario
from mppi_guidance_ros.core.validation import ConfigError

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
V, R_LA, GAIN = 10.0, 5.0, 2.0
SIZES = ("samples", "horizon", "control_dt")   # set by the scenario's preset (paper, fast) or the node's sizes


def _scenario(runs, mppi=None, preset="paper"):
    data = {"name": "t", "duration": 5.0, "sim_dt": 0.01, "airspeed": V, "look_ahead": R_LA,
            "waypoints": [[0.0, 0.0], [40.0, 0.0], [40.0, 30.0]], "score": {"cost": "wind_track"}, "runs": runs}
    if mppi is not None:
        data["mppi"] = mppi
    return parse_scenario(data, preset)


def _core():
    """(MPPI settings without the sizes, CostModel) of a scenario run with ``cost: robust``."""
    run = _scenario([{"name": "m", "controller": "mppi", "mppi": {"cost": {"cost": "robust"}}}]).runs[0]
    return _settings(run.mppi), run.cost


def _settings(cfg):
    d = dataclasses.asdict(cfg)
    for k in SIZES:
        d.pop(k)
    return d


def _node_values(over=None):
    pytest.importorskip("rclpy")
    from mppi_guidance_ros.nodes.mppi_controller import mppi_specs  # noqa: PLC0415

    v = {p.name: p.default for p in mppi_specs()}
    v.update(over or {})
    return v


def _node(v):
    from mppi_guidance_ros.nodes.mppi_controller import cost_config, mppi_config  # noqa: PLC0415

    return _settings(mppi_config(v)), cost_from_config(cost_config(v), V, R_LA, v["cost.gain"])


def _shipped_file_values():
    with open(os.path.join(REPO, "config", "mppi_controller.yaml"), encoding="utf-8") as fh:
        body = next(iter(yaml.safe_load(fh).values()))["ros__parameters"]
    flat = {}

    def walk(prefix, v):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else k, x)
        else:
            flat[prefix] = v

    walk("", body)
    return flat


def _same_cost(a, b):
    x, y = vars(a).copy(), vars(b).copy()
    return x == y


def test_the_robust_preset_is_the_shipped_terms_and_sampling_settings():
    cfg, cost = _core()
    for k, v in settings.ROBUST_MPPI.items():
        assert cfg["lambda_" if k == "lambda" else k] == v, k
    assert (cost.name, cost.cost_to_go, cost.progress, cost.progress_reference, cost.heading_reference,
            cost.completion) == ("robust", 3.0, 1.0, "path", "track", "hold")
    assert cfg["saturated_samples"] and cfg["saturated_prefixes"] == 3 and cfg["plan_margin"] == 0.2


def test_the_node_defaults_and_the_shipped_file_build_the_scenarios_robust_controller():
    core_cfg, core_cost = _core()
    default_cfg, default_cost = _node(_node_values())
    file_cfg, file_cost = _node(_node_values(_shipped_file_values()))
    assert default_cfg == file_cfg == core_cfg
    assert _same_cost(default_cost, core_cost) and _same_cost(file_cost, core_cost)
    # the node's sizes are the paper preset's (a 1-s horizon at 100 Hz)
    v = _node_values()
    assert (v["samples"], v["horizon"], v["control_dt"], v["cost.type"]) == (4096, 100, 0.01, "robust")


@pytest.mark.parametrize("over, core", [
    ({"cost.progress": 2.0}, {"progress": 2.0}),
    ({"cost.progress_reference": "target"}, {"progress": {"reference": "target"}}),
    ({"cost.cost_to_go": 0.0}, {"cost_to_go": 0.0}),
    ({"cost.cost_to_go_cell": 1.0}, {"cost_to_go": {"cell": 1.0}}),
    ({"cost.heading_error": 0.0}, {"heading_error": 0.0}),
    ({"cost.corridor": 5.0, "cost.corridor_width": 0.5}, {"corridor": {"weight": 5.0, "width": 0.5}}),
])
def test_overriding_one_term_of_robust_works_the_same_on_the_node_as_in_the_core(over, core):
    _, node_cost = _node(_node_values(over))
    want = cost_from_config({"cost": "robust", **core}, V, R_LA, GAIN)
    assert node_cost.name == "robust" and _same_cost(node_cost, want)
    base = cost_from_config("robust", V, R_LA, GAIN)
    assert not _same_cost(want, base)   # the override changed something


def test_a_scenario_runs_own_keys_override_the_presets_sampling_settings():
    run = _scenario([{"name": "m", "controller": "mppi", "mppi": {"saturated_prefixes": 0, "cost": {"cost": "robust"}}}],
                    mppi={"lambda": 0.2}).runs[0]
    assert run.mppi.saturated_prefixes == 0 and run.mppi.lambda_ == 0.2 and run.mppi.plan_margin == 0.2
    # another cost takes none of them
    other = _scenario([{"name": "m", "controller": "mppi", "mppi": {"cost": {"cost": "wind_track"}}}]).runs[0]
    assert (other.mppi.saturated_samples, other.mppi.plan_margin, other.cost.cost_to_go) == (False, 0.0, 0.0)


def test_the_score_takes_stage_costs_only():
    data = {"name": "t", "duration": 5.0, "sim_dt": 0.01, "airspeed": V, "look_ahead": R_LA,
            "waypoints": [[0.0, 0.0], [40.0, 0.0]], "score": {"cost": "robust"}, "runs": [{"name": "p",
                                                                                           "controller": "pursuit"}]}
    with pytest.raises(ConfigError, match=r"^score.cost_to_go: 3.0"):
        parse_scenario(data)
    data["score"] = {"cost": "robust", "cost_to_go": 0.0}
    assert parse_scenario(data).score.cost_to_go == 0.0


def test_the_wind_envelope_flies_the_robust_preset():
    sys.path.insert(0, os.path.join(REPO, "benchmarks"))
    import wind_envelope as we  # noqa: PLC0415

    run = we.case_scenario(we.find_case("trapezoid", 0.0, 0), ["mppi_robust"]).runs[0]
    core_cfg, core_cost = _core()
    cfg = _settings(run.mppi)
    assert cfg.pop("lambda_") == core_cfg.pop("lambda_") * 0.2   # the fast preset's lambda scale
    assert cfg == core_cfg
    assert _same_cost(run.cost, core_cost)


def test_the_strong_wind_demo_and_a_campaign_run_fly_the_robust_preset():
    from mppi_guidance_ros.core.campaign.spec import flight_case, parse_campaign  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415

    core_cfg, core_cost = _core()
    scn = load_scenario("trapezoid_strong_wind", "fast")
    run = scn.run("mppi_robust")
    cfg = _settings(run.mppi)
    assert cfg.pop("lambda_") == 0.2 and core_cfg.pop("lambda_") == 1.0   # the file's lambda for N = 20
    assert cfg == core_cfg and _same_cost(run.cost, core_cost)
    spec = parse_campaign({"scenario": "trapezoid_strong_wind", "preset": "fast", "flights": 1, "duration": 1.0,
                           "runs": ["mppi_robust"]})
    case = flight_case(spec, 0, "mppi_robust")
    assert case.run.mppi == run.mppi and _same_cost(case.run.cost, run.cost)
