"""The launch-free ROS engine against the core engine: same trajectory, same scores."""

from __future__ import annotations

import copy
import inspect
import math
import os

import numpy as np
import pytest
import yaml

import ros_fixtures  # noqa: F401  (sets the ROS environment first)

from mppi_guidance_ros.core import load_scenario, parse_scenario, run_scenario  # noqa: E402
from mppi_guidance_ros.core.scenario import scenario_dir  # noqa: E402
from mppi_guidance_ros.ros_engine import (InProcessStack, max_position_difference, node_parameters,  # noqa: E402
                                          run_scenario_ros)

TOL = 1e-6  # [m] the acceptance bound; on the CPU the engines agree bit for bit


def _same(core, ros, exact=True):
    assert [r.name for r in core] == [r.name for r in ros]
    for a, b in zip(core, ros):
        assert len(a.series["t"]) == len(b.series["t"]), a.name
        assert max_position_difference(a, b) < TOL, a.name
        assert (a.completed, a.time_to_complete) == (b.completed, b.time_to_complete), a.name
        for col in ("t", "heading", "accel_cmd", "target_x", "target_y", "wind_x", "wind_y", "wind_est_x",
                    "wind_est_y", "cost"):
            if exact:
                np.testing.assert_array_equal(a.series[col], b.series[col], err_msg=f"{a.name}.{col}")
            else:
                np.testing.assert_allclose(a.series[col], b.series[col], atol=1e-9, err_msg=f"{a.name}.{col}")
        sa, sb = a.summary(), b.summary()
        for k in ("wall_time_s", "mppi_ms_per_iteration"):
            sa.pop(k), sb.pop(k)
        assert sa == sb, a.name
        assert len(a.ess) == len(b.ess) and len(a.predictions) == len(b.predictions), a.name


def test_signature_matches_the_core():
    assert inspect.signature(run_scenario_ros).parameters.keys() >= inspect.signature(run_scenario).parameters.keys()
    core, ros = inspect.signature(run_scenario).parameters, inspect.signature(run_scenario_ros).parameters
    assert list(ros)[:len(core)] == list(core)
    assert all(ros[k].default == core[k].default for k in core)


@pytest.mark.parametrize("scenario,runs", [
    ("line_wind", ["mppi_without_ndo", "mppi_with_ndo"]),   # MPPI in wind without and with the NDO
    ("trapezoid_pursuit", ["pursuit"]),                      # pursuit guidance, corners
])
def test_ros_engine_equals_core_engine(scenario, runs):
    scn = load_scenario(scenario, preset="fast")
    _same(run_scenario(scn, device="cpu", seed=3, runs=runs), run_scenario_ros(scn, device="cpu", seed=3, runs=runs))


def test_ros_engine_flies_the_wind_baselines_and_the_robust_cost_like_the_core():
    """The strong-wind scenario's MPPI on the wind stage costs (wind_track: saturated samples, track reference,
    progress term; the shipped robust adds the cost-to-go, whose grid the node computes in a worker), NPFG
    and L1 on the NDO: each run through its own node (l1_guidance, npfg_guidance; an earlier engine flew
    pursuit_guidance for both and dropped the robust cost's progress term) equals the core engine."""
    with open(os.path.join(scenario_dir(), "trapezoid_strong_wind.yaml"), encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data["duration"] = 3.0
    data["mppi"].update(samples=256)
    scn = parse_scenario(data, preset="paper")
    runs = ["mppi_wind_track", "npfg", "l1"]
    core, ros = run_scenario(scn, seed=2, runs=runs), run_scenario_ros(scn, seed=2, runs=runs)
    _same(core, ros)
    assert len({round(r.cost_sum, 6) for r in core}) == 3   # three different controllers flew
    assert set(node_parameters(scn, scn.run("l1"))) == {"virtual_target", "ndo_estimator", "l1_guidance",
                                                         "uav_simulator"}
    assert node_parameters(scn, scn.run("npfg"))["npfg_guidance"]["period"] == 1.5


def _small_scenario(**run):
    """The trapezoid in a gust, small MPPI, wind estimate from the truth (a remapped topic)."""
    with open(os.path.join(scenario_dir(), "trapezoid_wind.yaml"), encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data = copy.deepcopy(data)
    data["wind"] = {"model": "gust", "mean": [-2.0, 1.0], "intensity": 1.0, "seed": 4}
    data["duration"] = 3.0
    data["mppi"].update(samples=128, horizon=15, control_dt=0.03)
    data["runs"] = [dict({"name": "r", "controller": "mppi", "mppi": {"lambda": 0.5}}, **run)]
    return parse_scenario(data, preset="paper")


def test_ros_engine_equals_core_with_true_wind_and_single_threaded_executor():
    scn = _small_scenario(wind_estimate="truth")
    core = run_scenario(scn, seed=1)
    _same(core, run_scenario_ros(scn, seed=1, executor="single"))
    assert not core[0].completed and len(core[0].series["t"]) == 300  # ran the full duration


def test_in_process_stack_api_and_realtime_latency():
    scn = _small_scenario(wind_estimate="ndo")
    run = scn.runs[0]
    params = node_parameters(scn, run)
    assert set(params) == {"virtual_target", "ndo_estimator", "mppi_controller", "uav_simulator"}
    with InProcessStack(scn, run, namespace="/engine_api_test") as stack:
        assert stack.nodes["uav_simulator"].get_namespace() == "/engine_api_test"
        res = stack.run()
        assert stack.recorder.done and stack.nodes["mppi_controller"].solves == 100
    assert len(res.series["t"]) == 300 and res.mppi_ms_per_iteration > 0
    # realtime at 100 Hz (sim_dt 0.01 s, real-time factor 1): 0.3 s of flight, latency measured
    data = _small_scenario(wind_estimate="none")
    data.duration = 0.3
    with InProcessStack(data, data.runs[0], mode="realtime") as stack:
        res = stack.run()
        lat = stack.nodes["uav_simulator"].latency_stats()
    assert lat["count"] >= 20 and 0 < lat["median"] < 0.05
    assert 0.25 < res.wall_time_s < 2.0 and len(res.series["t"]) == 30
    assert math.isfinite(res.cost_sum)


def test_two_vehicles_in_one_context_do_not_cross_talk():
    """Two namespaced vehicles on one executor (each simulator's /clock remapped into its namespace)."""
    from ros_fixtures import RosHarness  # noqa: PLC0415

    from mppi_guidance_ros.core import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415
    from mppi_guidance_ros.ros_engine import TopicRecorder, _overrides  # noqa: PLC0415

    vehicles = {"/uav1": load_scenario("line_pursuit"), "/uav2": load_scenario("trapezoid_complex")}
    with RosHarness() as h:
        recs = {}
        for ns, scn in vehicles.items():
            run = scn.run("pursuit")
            p = node_parameters(scn, run, start_subscribers=3)
            args = ["--ros-args", "-r", f"/clock:={ns}/clock"]
            for cls, name in ((VirtualTargetNode, "virtual_target"), (PursuitGuidanceNode, "pursuit_guidance")):
                h.add(cls, namespace=ns, parameter_overrides=_overrides(p[name]), cli_args=args)
            recs[ns] = h.add(TopicRecorder, scn=scn, run=run, namespace=ns, cli_args=args)
            h.add(UavSimulatorNode, namespace=ns, parameter_overrides=_overrides(p["uav_simulator"]), cli_args=args)
        h.spin_until(lambda: all(r.done for r in recs.values()), timeout=60.0, what="both vehicles")
        for ns, scn in vehicles.items():
            core = run_closed_loop(scn, scn.run("pursuit"))
            assert max_position_difference(core, recs[ns].result(0.0)) == 0.0, ns
