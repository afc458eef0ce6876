"""What the launch files (``launch/*.launch.py``) build: the nodes of one vehicle and of a fleet from the launch
arguments (docs/NODES.md, "Launch files"). Needs ``launch`` and ``launch_ros`` (the ROS 2 launch system; not on
PyPI), imported here only."""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch_ros.actions import Node

PACKAGE = "mppi_guidance_ros"
CONTROLLERS = ("mppi_controller", "pursuit_guidance", "npfg_guidance", "l1_guidance")
ARGUMENTS = (
    ("namespace", "uav1", "the vehicle's namespace"),
    ("controller", "mppi_controller", "the controller node: " + ", ".join(CONTROLLERS)),
    ("simulator", "true", "start uav_simulator (false: odom comes from the vehicle's stack)"),
    ("ndo", "true", "start ndo_estimator (false: no wind estimate, or your own on wind/estimate)"),
    ("params_file", "", "a params file applied after the shipped ones (e.g. <share>/config/vehicle.yaml)"),
    ("use_sim_time", "", "true | false; empty: the params files' (the shipped ones: true, the simulator's /clock)"),
    ("device", "", "mppi_controller's device: auto | cpu | cuda; empty: the params files'"),
    ("lifecycle", "false", "true: managed nodes, started unconfigured for a lifecycle manager (docs/NODES.md)"),
    ("log_level", "info", "the nodes' log level"),
)


_DEFAULTS = {n: d for n, d, _ in ARGUMENTS}


def arg(context, name: str) -> str:
    """A launch argument's value (its default where the launch file does not declare it)."""
    return context.launch_configurations.get(name, _DEFAULTS.get(name, ""))


def flag(context, name: str) -> bool:
    """A true/false launch argument."""
    v = arg(context, name).strip().lower()
    if v not in ("true", "false"):
        raise ValueError(f"{name}: expected true or false, got {v!r}")
    return v == "true"


def share() -> str:
    """The package's installed share folder (its params files)."""
    return get_package_share_directory(PACKAGE)


def vehicle_nodes(context, namespace=None, overrides=None, with_controller=True):
    """The Node actions of one vehicle from the launch arguments (``namespace``, ``overrides`` ``{node: {param:
    value}}`` and ``with_controller``: a fleet's, whose one controller serves every vehicle)."""
    folder = share()
    ns = namespace if namespace is not None else arg(context, "namespace")
    controller = arg(context, "controller")
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: {controller!r} is not one of {', '.join(CONTROLLERS)}")
    extra = arg(context, "params_file")
    if extra and not os.path.isfile(extra):
        raise ValueError(f"params_file: {extra!r} is not a file")
    common = {"lifecycle": flag(context, "lifecycle")}
    sim_time = arg(context, "use_sim_time").strip().lower()
    if sim_time:
        if sim_time not in ("true", "false"):
            raise ValueError(f"use_sim_time: expected true, false or empty, got {sim_time!r}")
        common["use_sim_time"] = sim_time == "true"
    device = arg(context, "device")
    log = ["--ros-args", "--log-level", arg(context, "log_level")]
    names = ["virtual_target"] + (["ndo_estimator"] if flag(context, "ndo") else []) + (
        [controller] if with_controller else []) + (["uav_simulator"] if flag(context, "simulator") else [])
    nodes = []
    for name in names:
        params = [os.path.join(folder, "config", f"{name}.yaml")] + ([extra] if extra else [])
        mine = dict(common)
        if name == "mppi_controller" and device:
            mine["device"] = device
        mine.update((overrides or {}).get(name, {}))
        nodes.append(Node(package=PACKAGE, executable=name, name=name, namespace=ns, parameters=params + [mine],
                          arguments=log, output="screen"))
    return nodes


SPACING = 5.0   # [m] north between neighbouring vehicles' paths and starts
# A fleet vehicle's simulator waits (at most its start_timeout) for its odom's three subscribers: its target, its NDO
# and the fleet controller (which subscribes to a vehicle's odometry when that vehicle's path has come). On the wall clock
# it cannot hold its clock at 0 for the first command (realtime_start), so without the wait a simulator started before
# the controller flies unguided until the controller and the path come.
FLEET_START_SUBSCRIBERS = 3
SHIPPED_PATH = (0.0, 0.0, 20.0, 0.0, 30.0, 20.0, 0.0, 20.0)   # config/virtual_target.yaml's waypoints


def fleet_nodes(context):
    """Each vehicle's target, NDO and simulator (real time, wall clock), vehicle i 5 i m north, and one fleet
    controller (launch/fleet.launch.py)."""
    names = [v.strip() for v in context.launch_configurations.get("vehicles", "uav1,uav2").split(",") if v.strip()]
    if not names:
        raise ValueError("vehicles: give at least one name, e.g. uav1,uav2")
    realtime = {"use_sim_time": False}
    nodes = []
    for i, v in enumerate(names):
        dy = SPACING * i
        path = [c + (dy if j % 2 else 0.0) for j, c in enumerate(SHIPPED_PATH)]
        nodes += vehicle_nodes(context, namespace=v, with_controller=False, overrides={
            "virtual_target": {**realtime, "waypoints": path},
            "ndo_estimator": {**realtime, "stamp_period": 0.0},   # (wall-clock stamps: no snapping)
            "uav_simulator": {**realtime, "mode": "realtime", "publish_clock": False, "initial.y": dy,
                              "start_subscribers": FLEET_START_SUBSCRIBERS}})
    folder = share()
    ctrl = {"vehicles": names, "mode": "realtime", "use_sim_time": False, "on_complete": "zero",
            "lifecycle": flag(context, "lifecycle")}
    device = arg(context, "device")
    if device:
        ctrl["device"] = device
    # The controller first: with LOCALHOST discovery Fast DDS's participants after the first 32 on a host do not
    # discover one another (benchmarks/discovery_limit.py); a vehicle's 3 processes beyond them still see it.
    nodes.insert(0, Node(package=PACKAGE, executable="mppi_controller", name="mppi_controller",
                         parameters=[os.path.join(folder, "config", "mppi_controller.yaml"), ctrl],
                         arguments=["--ros-args", "--log-level", arg(context, "log_level")],
                         output="screen"))
    return nodes
