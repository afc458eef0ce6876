"""ROS-free core: dynamics, wind, path and virtual target, costs, MPPI, observer,
pursuit guidance and the closed-loop scenario runner. Imports no rclpy."""

from .backend import DeviceError, resolve_device
from .validation import ConfigError
from .costs import CostModel, cost_from_config
from .dynamics import rollout, step, wrap_angle
from .mppi import MPPI, MPPIConfig, MPPIResult
from .observer import DisturbanceObserver
from .path import Path, TargetState, VirtualTarget, advance_target
from .pursuit import PursuitGuidance
from .runner import Recorder, RunResult, run_closed_loop, run_scenario
from .scenario import Scenario, list_scenarios, load_scenario, parse_scenario
from .simulator import Simulator
from .wind import wind_from_config

__all__ = ["DeviceError", "resolve_device", "ConfigError", "CostModel", "cost_from_config", "rollout", "step",
           "wrap_angle", "MPPI", "MPPIConfig", "MPPIResult", "DisturbanceObserver", "Path", "TargetState",
           "VirtualTarget", "advance_target", "PursuitGuidance", "Recorder", "RunResult", "run_closed_loop",
           "run_scenario", "Scenario", "list_scenarios", "load_scenario", "parse_scenario", "Simulator",
           "wind_from_config"]
