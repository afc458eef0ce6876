"""The launch files (launch/*.launch.py): their descriptions load and build the nodes the docs name, from the
shipped params files. ``launch`` and ``launch_ros`` are not on PyPI: the tests skip where they do not import (CI);
they run where ROS 2 is installed from apt (docs/NODES.md, "Launch files")."""

from __future__ import annotations

import os

import pytest

launch = pytest.importorskip("launch", reason="the ROS 2 launch system (apt ros-jazzy-launch-ros) is not installed")
pytest.importorskip("launch_ros", reason="launch_ros (apt ros-jazzy-launch-ros) is not installed")

from launch.actions import DeclareLaunchArgument, OpaqueFunction  # noqa: E402
from launch.launch_description_sources import get_launch_description_from_python_launch_file  # noqa: E402
from launch_ros.actions import Node  # noqa: E402

from mppi_guidance_ros import launch_support  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _nodes(name: str, monkeypatch, **args) -> list:
    """``[(executable, namespace, params files, parameters)]`` of ``launch/<name>`` with launch arguments ``args``
    (the others their defaults), the params files read from this checkout (its config/ is the share folder's)."""
    monkeypatch.setattr(launch_support, "share", lambda: ROOT)
    ld = get_launch_description_from_python_launch_file(os.path.join(ROOT, "launch", name))
    ctx = launch.LaunchContext()
    out = []
    for e in ld.entities:
        if isinstance(e, DeclareLaunchArgument):
            ctx.launch_configurations[e.name] = str(args.pop(e.name, e.default_value[0].text if e.default_value
                                                             else ""))
        elif isinstance(e, OpaqueFunction):
            assert not args, f"undeclared arguments {sorted(args)}"
            for a in e.execute(ctx):
                if isinstance(a, Node):
                    files, values = _expanded(a, ctx)
                    out.append((a.node_executable, a.expanded_node_namespace, files, values))
    return out


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _expanded(node, ctx) -> tuple[list, dict]:
    """The node's parameter files as launch_ros hands them to the process (its dicts written to temporary
    files), and the parameters they set, the later file winning."""
    import yaml  # noqa: PLC0415

    class Loader(yaml.SafeLoader):   # launch_ros writes lists as !!python/tuple, which rcl's parser reads as lists
        pass
    Loader.add_constructor("tag:yaml.org,2002:python/tuple", lambda lo, n: list(lo.construct_sequence(n)))
    node._perform_substitutions(ctx)
    files = [p for p, is_file in node._Node__expanded_parameter_arguments if is_file]
    values = {}
    for f in files:
        with open(f, encoding="utf-8") as fh:
            for entry in (yaml.load(fh, Loader=Loader) or {}).values():   # noqa: S506 - SafeLoader + tuples
                values.update(_flat(entry.get("ros__parameters", {})))
    return files, values


def test_the_vehicle_launch_builds_the_four_nodes_from_the_shipped_files(monkeypatch):
    nodes = _nodes("vehicle.launch.py", monkeypatch)
    assert [n[0] for n in nodes] == ["virtual_target", "ndo_estimator", "mppi_controller", "uav_simulator"]
    for exe, ns, files, values in nodes:
        assert ns == "/uav1" and files[0] == os.path.join(ROOT, "config", f"{exe}.yaml")
        assert values["lifecycle"] is False and values["use_sim_time"] is True   # (the shipped simulation set)
    ctrl = dict(nodes[2:3][0][3])
    assert ctrl["cost.type"] == "robust" and ctrl["samples"] == 4096


def test_the_vehicle_launch_arguments(monkeypatch):
    nodes = _nodes("vehicle.launch.py", monkeypatch, namespace="uav7", controller="npfg_guidance", simulator="false",
                   ndo="false", device="cuda", lifecycle="true", use_sim_time="false",
                   params_file=os.path.join(ROOT, "config", "vehicle.yaml"))
    assert [(n[0], n[1]) for n in nodes] == [("virtual_target", "/uav7"), ("npfg_guidance", "/uav7")]
    for _, _, files, values in nodes:
        assert files[1] == os.path.join(ROOT, "config", "vehicle.yaml")
        assert values["lifecycle"] is True and values["use_sim_time"] is False
    ctrl = _nodes("vehicle.launch.py", monkeypatch, device="cuda", params_file=os.path.join(ROOT, "config",
                                                                                           "vehicle.yaml"))[2][3]
    assert ctrl["device"] == "cuda" and ctrl["roll_time_constant"] == 0.5 and ctrl["use_sim_time"] is False
    with pytest.raises(ValueError, match="controller: 'mpc' is not one of"):
        _nodes("vehicle.launch.py", monkeypatch, controller="mpc")
    with pytest.raises(ValueError, match="simulator: expected true or false, got 'yes'"):
        _nodes("vehicle.launch.py", monkeypatch, simulator="yes")
    with pytest.raises(ValueError, match="params_file: '/nonexistent.yaml' is not a file"):
        _nodes("vehicle.launch.py", monkeypatch, params_file="/nonexistent.yaml")


def test_the_fleet_launch_serves_every_vehicle_with_one_controller(monkeypatch):
    nodes = _nodes("fleet.launch.py", monkeypatch, vehicles="uav1,uav2,uav3")
    ctrl = [n for n in nodes if n[0] == "mppi_controller"]
    assert len(ctrl) == 1 and len(nodes) == 1 + 3 * 3
    assert nodes[0][0] == "mppi_controller"   # started first (the discovery limit: benchmarks/discovery_limit.py)
    values = ctrl[0][3]
    assert values["vehicles"] == ["uav1", "uav2", "uav3"] and values["mode"] == "realtime"
    assert "cost.cost_to_go" not in values and "rewarm_wind" not in values   # the shipped file's, on every engine
    sims = [n for n in nodes if n[0] == "uav_simulator"]
    assert [s[1] for s in sims] == ["/uav1", "/uav2", "/uav3"]
    assert [s[3]["initial.y"] for s in sims] == [0.0, 5.0, 10.0]
    assert all(s[3]["mode"] == "realtime" and s[3]["publish_clock"] is False and s[3]["use_sim_time"] is False
               for s in sims)
    # each simulator waits for its target's, its NDO's and the fleet controller's odom subscriptions
    assert all(s[3]["start_subscribers"] == 3 for s in sims)
    targets = [n for n in nodes if n[0] == "virtual_target"]
    assert [t[3]["waypoints"][1] for t in targets] == [0.0, 5.0, 10.0]
    assert _nodes("fleet.launch.py", monkeypatch, device="cpu")[0][3]["device"] == "cpu"
