"""One vehicle of fleet mode (:mod:`.fleet`): its :class:`VehicleView` of the node (relative topic names get the
vehicle's name in front; its own stamp checks, counters and log prefix) and the :class:`Vehicle` (its inputs,
outputs, path and solver book-keeping, row ``index`` of the batch)."""

from __future__ import annotations

import time

import numpy as np
from nav_msgs.msg import Path as PathMsg

from ..core.path import TargetTracker
from .diagnostics import Counters
from .input_checks import StampGate
from .inputs import PENDING, GuidanceInputs
from .mission_end import MissionEnd
from .outputs import SetpointOutputs, plan_message
from .path_input import PathInput
from .realtime import RealtimeControl
from .stats import RollingStats
from .virtual_target import path_from_wire


class _VehicleCounters:
    """A vehicle's counters: its own throttled warnings (the message names the vehicle) and
    every bump also counted, under the same key, in the node's counters (``/diagnostics``)."""

    def __init__(self, view, node_counters):
        self._own = Counters(view)
        self._node = node_counters
        self.counts = self._own.counts

    def bump(self, key: str, message: str | None = None, level: str = "warning") -> None:
        self._own.bump(key, message, level)
        self._node.bump(key)


class _VehicleLogger:
    def __init__(self, logger, vehicle: str):
        self._logger, self._prefix = logger, f"{vehicle}: "

    # One method per severity: rclpy's logger keys its call context by the calling line, and refuses
    # one line that logs at several severities.
    def debug(self, msg, **kw):
        return self._logger.debug(self._prefix + str(msg), **kw)

    def info(self, msg, **kw):
        return self._logger.info(self._prefix + str(msg), **kw)

    def warning(self, msg, **kw):
        return self._logger.warning(self._prefix + str(msg), **kw)

    warn = warning

    def error(self, msg, **kw):
        return self._logger.error(self._prefix + str(msg), **kw)

    def fatal(self, msg, **kw):
        return self._logger.fatal(self._prefix + str(msg), **kw)


class VehicleView:
    """The node as one vehicle's helpers see it: relative topic names get the vehicle's name in front
    (``odom`` -> ``uav1/odom``), stamp checks and counters are the vehicle's, log lines name it;
    everything else is the node's. With a ``drain`` (a real-time fleet, :mod:`.fleet_inputs`) the subscriptions
    it creates are the drain's, read at the real-time side's backstop, not the executor's."""

    def __init__(self, node, vehicle: str, drain=None):
        self._node = node
        self.vehicle = vehicle
        self._drain = drain
        self._logger = _VehicleLogger(node.get_logger(), vehicle)
        self.counters = _VehicleCounters(self, node.counters)
        self.stamp_gate = StampGate()
        self.time_base_resets = 0
        self.on_time_base_reset = None  # the vehicle's reset (Vehicle sets it)

    def __getattr__(self, name):
        return getattr(self._node, name)

    def topic(self, name: str) -> str:
        return name if name.startswith(("/", "~")) else f"{self.vehicle}/{name}"

    def create_publisher(self, msg_type, topic, qos_profile, **kw):
        return self._node.create_publisher(msg_type, self.topic(topic), qos_profile, **kw)

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kw):
        if self._drain is not None:
            return self._drain.subscribe(self._node, msg_type, self.topic(topic), callback, qos_profile,
                                         raw=kw.get("raw", False))
        return self._node.create_subscription(msg_type, self.topic(topic), callback, qos_profile, **kw)

    def check_stamp(self, name, ns, last_ns, allow_old=False):
        """The node's stamp rules on this vehicle's own :class:`StampGate`: a time-base change of one
        vehicle resets that vehicle only (:meth:`reset_time_base`)."""
        return self._node.stamp_check(self.stamp_gate, f"{self.vehicle}/{name}", ns, last_ns, allow_old,
                                      self.counters, self.reset_time_base)

    def reset_time_base(self, why: str) -> None:
        """This vehicle's inputs changed time base: forget its stamps and state, not the others'."""
        self.stamp_gate.reset()
        self.time_base_resets += 1
        self.counters.bump("time_base_reset")
        self._node.note_time_base(f"{self.vehicle}: {why}")
        self._logger.warning(f"time base changed ({why}): this vehicle's state reset, following the new stamps")
        if self.on_time_base_reset is not None:
            self.on_time_base_reset()

    def get_logger(self):
        return self._logger


class Vehicle:
    """One vehicle's inputs, outputs and solver state (its row ``index`` of the batch)."""

    def __init__(self, fleet, index: int, name: str):
        node = fleet.node
        p = node.params
        self.fleet, self.index, self.name = fleet, index, name
        self.seed = int(p["seed"]) + index
        self.view = VehicleView(node, name, drain=fleet.drain)
        self.view.on_time_base_reset = lambda: fleet.reset_vehicle(self)
        self.path = None
        self.path_key = None
        self.path_steady = None      # steady time the current path arrived
        self.tracker = None
        self.accel = 0.0             # the held command
        self.last_solve_ns = None
        self.steps = 0               # solves since the last cold start (0: warm-up iterations)
        self.iters = 0               # MPPI iterations since the last cold start (the CUDA noise counter)
        self.solves = 0
        self.ess = None
        self.seen_ns = None          # newest stamp whose inputs were complete
        self.job_ns = None           # realtime: the pose of its last solve (the warm start's)
        self.reset_requested = False  # realtime: cold start before the worker's next solve
        self.solve_latency = RollingStats(50)  # realtime: pose stamp -> publish of its solved commands [s]
        self.pending_path = None     # (ns, inputs) that came before any path
        self.setpoints = SetpointOutputs(self.view, lambda: node.params["airspeed"], p["map_frame"], p["base_frame"])
        self.inputs = GuidanceInputs(self.view, self._on_inputs, p["use_wind_estimate"], p["map_frame"],
                                     p["base_frame"], node._max_wind, on_recover=self.cold_start,
                                     input_depth=RealtimeControl.input_depth(node) if fleet.drain is None else
                                     fleet.drain.depth, drain=fleet.drain, subscribe=False)
        self.mission_end = MissionEnd(self.view, self.inputs, lambda *a: 0.0, self._last_waypoint,
                                      setpoints=self.setpoints)
        self.path_input = PathInput(self.view, "path", self._on_path, lambda: self.path, raw=True)
        self.lock = node._solver_lock
        self.opt_pub = node.create_publisher(PathMsg, f"{name}/{node.get_name()}/optimal_path", 10)

    def publish_optimal(self, ns: int, traj) -> None:
        """The plan of the pose of stamp ``ns``, ``traj`` ``(n, 3)`` (x, y, yaw), on ``<vehicle>/<node>/optimal_path``."""
        self.opt_pub.publish(plan_message(ns, self.fleet.node.params["map_frame"], traj))

    def _last_waypoint(self):
        return None if self.path is None else self.path.waypoints[-1]

    @property
    def live(self) -> bool:
        """Waited for at a tick: a path, odometry seen and fresh, mission not complete."""
        i = self.inputs
        return (self.path is not None and i.last_rx_ns[0] is not None and not i.odom_stale and not i.complete)

    def cold_start(self) -> None:
        self.fleet.cold_start(self)

    def _on_path(self, msg) -> None:
        with self.lock:  # realtime: the worker is not solving meanwhile
            try:
                path = path_from_wire(msg, self.fleet.node.params["map_frame"], "path")
                key = np.asarray(path.waypoints, dtype=float).tobytes()
                self.fleet.accept_path(self, key, path)  # may refuse it (the kernel's shared memory)
            except Exception as exc:  # noqa: BLE001 - never kill the node
                self.view.counters.bump("path_rejected", f"{type(exc).__name__}: {exc}; "
                                        + ("keeping the current path" if self.path is not None else
                                           "waiting for a usable path"))
                return
            self.fleet.drop_pending(self)
            self.path, self.path_key, self.path_steady = path, key, time.monotonic()
            self.inputs.subscribe()   # the vehicle's odometry is taken from its first path on (NODES.md, fleet)
            self.tracker = TargetTracker(path, self.fleet.node.params["look_ahead"], self.fleet.locate_tol)
            self.fleet.cold_start(self)
            self.fleet.prune_solvers()
            if self.fleet.jit:
                self.fleet.jit_vehicles.mppi(self.index)  # its buffers and grid worker now, not in the first tick
        if self.pending_path is not None:
            ns, got = self.pending_path
            self.pending_path = None
            self.inputs.process(ns, got)

    def _on_inputs(self, ns, pose, target, wind):
        accel = self.fleet.on_inputs(self, ns, pose, target, wind)
        if accel is not None and accel is not PENDING:
            self.setpoints.publish(ns, accel, pose[2])
        return accel
