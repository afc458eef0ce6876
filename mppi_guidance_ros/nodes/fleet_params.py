"""The fleet mode's own parameters of ``mppi_controller`` (:mod:`.fleet`): ``vehicles`` and ``fleet_max_wait``,
declared and checked before the node builds its fleet."""

from __future__ import annotations

import re

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.parameter import Parameter

from .params import ParameterError

VEHICLE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*(?:_[A-Za-z0-9]+)*")  # one ROS name token: no '/', '__', trailing '_'
MAX_VEHICLES = 1024
DEFAULT_MAX_WAIT = 0.05  # [s, steady] the longest a due pose waits for the other vehicles


def vehicles_error(value) -> str | None:
    """Why ``value`` is not a usable ``vehicles`` list (or ``None``)."""
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        return f"vehicles: expected a list of strings (e.g. [uav1, uav2]), got {value!r}"
    if len(value) > MAX_VEHICLES:
        return f"vehicles: at most {MAX_VEHICLES} vehicles, got {len(value)}"
    seen = set()
    for i, v in enumerate(value):
        if not VEHICLE_NAME.fullmatch(v):
            return (f"vehicles[{i}]: {v!r} is not a vehicle name (a letter, then letters, digits and single "
                    "underscores: one ROS name token, used as the vehicle's namespace)")
        if v in seen:
            return f"vehicles[{i}]: {v!r} appears twice"
        seen.add(v)
    return None


def declare_fleet(node) -> list:
    """Declare ``vehicles`` (read-only string array, default empty) and ``fleet_max_wait`` on
    ``node``; the validated vehicle names (``[]``: the single-vehicle controller)."""
    d = ParameterDescriptor(name="vehicles", type=Parameter.Type.STRING_ARRAY.value, read_only=True,
                            dynamic_typing=True, description="fleet mode: the vehicles (namespaces) this node "
                            "serves with one batched solve per tick; empty: one vehicle on this node's own topics",
                            additional_constraints="names: a letter, then letters, digits, single underscores; unique")
    p = node.declare_parameter("vehicles", [], d)
    value = p.value
    if p.type_ in (Parameter.Type.NOT_SET, Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY,
                   Parameter.Type.INTEGER_ARRAY, Parameter.Type.DOUBLE_ARRAY) and not list(value or []):
        value = []
    elif p.type_ != Parameter.Type.STRING_ARRAY:
        raise ParameterError(f"vehicles: expected a list of strings (e.g. [uav1, uav2]), got {p.type_.name} "
                             f"{value!r}")
    value = list(value)
    err = vehicles_error(value)
    if err:
        raise ParameterError(err)
    w = ParameterDescriptor(name="fleet_max_wait", type=Parameter.Type.DOUBLE.value, read_only=True,
                            description="fleet mode: the longest a due pose waits for the other vehicles' "
                            "inputs of its tick before it is solved without them [s, steady clock]",
                            floating_point_range=[FloatingPointRange(from_value=1e-3, to_value=10.0, step=0.0)])
    node.declare_parameter("fleet_max_wait", DEFAULT_MAX_WAIT, w)
    return value
