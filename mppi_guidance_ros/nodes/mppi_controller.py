"""``mppi_controller``: MPPI path-following guidance (core :class:`MPPI`, Algorithm 1).

Subscribes ``odom``, ``path`` (transient-local), ``virtual_target`` and, with
``use_wind_estimate``, ``wind/estimate``. For every pose whose target (and estimate) of
the same stamp have arrived it publishes ``cmd/lateral_accel`` stamped with that pose:
a new MPPI solution once ``control_dt`` has passed since the last one (the first pose
solves), otherwise the held command (zero-order hold at the pose rate). Also publishes
``~/optimal_path`` (nav_msgs/Path, the predicted trajectory; only when subscribed),
``~/candidate_trajectories`` (visualization_msgs/MarkerArray: real sampled rollouts of
the last MPPI iteration; only when ``publish_candidates`` and subscribed) and
``/diagnostics``.

Structural sizes (``samples``, ``horizon``), ``device``, ``backend`` and ``seed`` are
read-only; the tunables (lambda, sigma, nu, weights, limits, control_dt, cost) are
validated by the core and applied at run time, or refused with the reason.

Faults (docs/RELIABILITY.md): stale odometry -> zero command and ERROR; stale wind estimate -> last
estimate, then no wind (see :class:`GuidanceInputs`); an exception in the solver on CUDA
-> the controller rebuilds MPPI on the CPU (array backend) and carries on; on the CPU ->
zero command for that pose, diagnostics ERROR, the next control tick tries again.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import Path as PathMsg
from visualization_msgs.msg import Marker, MarkerArray

from ..core.backend import resolve_device
from ..core.validation import ConfigError
from ..core import settings
from ..core.value_provider import STATUS_LEVEL
from ..core.costs import cost_from_config
from ..core.limits import check_mppi_memory, lo_hi
from ..core.mppi import MPPI, MPPIConfig, missing_features, prepare_backend, resolve_backend
from ..core.path import TargetTracker
from .base import GuidanceNode, main_for
from .conventions import BASE_FRAME, LOCATE_TOL, MAP_FRAME
from .conversions import set_stamp
from .diagnostics import DIAG_ERROR, DIAG_WARN
from .inputs import GuidanceInputs
from .mission_end import MissionEnd, mission_end_specs
from .outputs import SetpointOutputs, plan_message, setpoint_specs
from .path_input import PathInput
from .params import ParameterSet, ParamSpec, frame_spec, timeout_specs
from .stall import StallMonitor, stall_specs
from .realtime import RealtimeControl, realtime_specs
from .virtual_target import path_from_wire


def setting_specs() -> list[ParamSpec]:
    """The parameter of every MPPI knob the node flies: name, default, description, unit, bounds, choices and
    read-only from its row in :mod:`~mppi_guidance_ros.core.settings`."""
    return [ParamSpec(s.node, list(s.node_value) if s.type is tuple else s.node_value, s.description, s.unit,
                      s.lo, s.hi, choices=s.choices or None, read_only=s.read_only) for s in settings.node_rows()]


def mppi_specs() -> list[ParamSpec]:
    return setting_specs() + [
        ParamSpec("airspeed", 10.0, "airspeed V used in the rollouts", "m/s", *lo_hi("airspeed")),
        ParamSpec("look_ahead", 5.0, "look-ahead distance R_la of the virtual target in the rollouts", "m",
                  *lo_hi("look_ahead")),
        ParamSpec("use_wind_estimate", False, "subscribe wind/estimate and roll out with it (else no wind)",
                  "", read_only=True),
        ParamSpec("max_wind", 0.0, "reject wind estimates faster than this (0: the airspeed)", "m/s",
                  *lo_hi("max_wind")),
        ParamSpec("device", "auto", "compute device: auto (CUDA if usable, else CPU), cpu, cuda", "",
                  choices=("auto", "cpu", "cuda"), read_only=True),
        ParamSpec("backend", "auto", "auto (kernel on CUDA; jit on the CPU when numba imports, else array), "
                  "array (NumPy/CuPy code path), kernel (fused CUDA kernel) or jit (fused CPU kernel, numba)", "",
                  choices=("auto", "array", "kernel", "jit"), read_only=True),
        ParamSpec("seed", 0, "noise generator seed", "", *lo_hi("seed"), read_only=True),
        ParamSpec("publish_candidates", False, "publish ~/candidate_trajectories (when subscribed)", ""),
        ParamSpec("candidates_count", 32, "rollouts drawn in ~/candidate_trajectories", "", 1, 1000),
        frame_spec("map_frame", MAP_FRAME, "frame of odom, path, target and wind", read_only=True),
        frame_spec("base_frame", BASE_FRAME, "frame of the command", read_only=True),
        ParamSpec("diagnostics_period", 1.0, "period of /diagnostics (stamp time)", "s", 0.01, 3600.0),
    ] + mission_end_specs() + setpoint_specs() + timeout_specs(use_wind=True) + realtime_specs() + stall_specs()


def cost_config(v: dict) -> dict:
    """The core's cost mapping from the ``cost.*`` parameters: every cost row of
    :mod:`~mppi_guidance_ros.core.settings` that the cost type reads, at its key (``preset``: the key left
    out, the preset's rule). Under ``robust`` the parameters override the preset's terms (their defaults are
    its values), as the keys of a core mapping do. A mapping whose gate is 0 or empty is off: the cost-to-go
    term as weight 0 (the preset has it on), the keep-out zones left out."""
    kind = v["cost.type"]
    cfg, off = {}, {}
    for s in settings.node_rows():
        if s.group == "mppi" or (s.presets and kind not in s.presets) or v[s.node] == "preset":
            continue
        x = _triples(v[s.node], s.node) if s.type is tuple else v[s.node]
        head, _, sub = s.key.partition(".")
        if sub:
            cfg.setdefault(head, {})[sub] = x
            if s.gate and not x:
                off[head] = x
        else:
            cfg[head] = x
    # a gate at 0 (the cost-to-go weight) turns the term off, also where the preset has it on
    return {k: (off[k] if k in off and k in settings.ROBUST_COST else x) for k, x in cfg.items()
            if k not in off or k in settings.ROBUST_COST}


def unread_cost_parameters(v: dict, given) -> list:
    """The ``cost.*`` parameters among ``given`` (the names a params file or ``-p`` set) that ``cost.type`` does not
    read (the rows of :mod:`~mppi_guidance_ros.core.settings` whose ``presets`` leave the type out), sorted."""
    kind = v["cost.type"]
    return sorted(s.node for s in settings.node_rows()
                  if s.group != "mppi" and s.presets and kind not in s.presets and s.node in given)


def _triples(flat: list, name: str) -> list:
    """``[[x, y, r], ...]`` from a flat ``[x, y, r, ...]``."""
    if len(flat) % 3:
        raise ConfigError(f"{name}: expected [x, y, r, ...] (a multiple of 3 values), got {len(flat)}")
    return [list(flat[i:i + 3]) for i in range(0, len(flat), 3)]


MPPI_KEYS = tuple(MPPIConfig().to_dict())  # the core's MPPI settings, YAML names ('lambda')


def mppi_config(v: dict) -> MPPIConfig:
    """Core :class:`MPPIConfig` from the parameters of the same names (validated by the core)."""
    return MPPIConfig.from_dict({k: v[k] for k in MPPI_KEYS})


class MppiControllerNode(GuidanceNode):
    NODE_NAME = "mppi_controller"

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.mppi: MPPI | None = None
        self.config: MPPIConfig | None = None
        self.cost = None
        self.path = None
        self.result_hook = None       # in-process observer: hook(stamp_ns, MPPIResult)
        self.last_result = None
        self.solves = 0
        self._solve_times = []
        self._accel = 0.0
        self._last_solve_ns = None
        self._pending = None          # (ns, inputs) waiting for the path
        self.tracker = None           # the target's (segment, s), recovered from its points
        self._candidates_note = None  # why ~/candidate_trajectories has nothing (said once)
        self.device_note = ""         # how the device was chosen, for diagnostics
        self.fallback_reason = None   # set when a CUDA error moved the controller to the CPU
        self._solver_failing = False  # the last solve raised (on the CPU): zero command
        self._solver_lock = threading.RLock()  # the solver is used by one thread at a time (realtime: the worker)
        self.rt = None                # real time (nodes/realtime.py): mode, worker, deadline policy, statistics
        self.fleet = None             # fleet mode (nodes/fleet.py): one node serves several vehicles
        self.stall = StallMonitor()   # along-path progress watchdog (nodes/stall.py)
        self.params = ParameterSet(self, mppi_specs(), self._apply)
        from .fleet import FleetControl  # noqa: PLC0415
        from .fleet_params import declare_fleet  # noqa: PLC0415  (fleet mode: docs/NODES.md, "Fleet")

        vehicles = declare_fleet(self)
        self.warn_unknown_parameters()
        self._warn_unread_cost_parameters()
        self.fleet = FleetControl(self, vehicles) if vehicles else None
        if self.fleet is not None:   # nodes/fleet.py serves every vehicle: one batched solve per control tick
            self.when_configured(self.fleet.prepare_device)   # (CUDA: its batched kernel; the CPU jit: built with it)
            return
        p = self.params

        def note(msg):
            self.device_note = msg

        self.device = resolve_device(p["device"], log=note)
        if p["device"] == "auto" and self.device == "cpu":  # said once: WARN when auto fell back, else INFO
            self.get_logger().warning(f"{self.device_note}: falling back to the CPU")
        elif self.device_note:
            self.get_logger().info(self.device_note)
        self.backend = resolve_backend(p["backend"], self.device)
        check_mppi_memory(p["samples"], p["horizon"], self.device, self.backend, where="mppi_controller")
        self.when_configured(self._prepare_backends)   # (unmanaged: now, before any endpoint exists)
        self.setpoints = SetpointOutputs(self, lambda: self.params["airspeed"], p["map_frame"], p["base_frame"])
        self.inputs = GuidanceInputs(self, self.setpoints.wrap(self._on_inputs), p["use_wind_estimate"],
                                     p["map_frame"], p["base_frame"], self._max_wind, on_recover=self._cold_start,
                                     input_depth=RealtimeControl.input_depth(self))
        self.mission_end = MissionEnd(self, self.inputs, self._loiter_command, self._last_waypoint,
                                      on_leave=self._restore_path, setpoints=self.setpoints)
        self.rt = RealtimeControl(self)
        self.path_input = PathInput(self, "path", self._on_path, lambda: self.path, raw=True)  # size checked unread
        self.opt_pub = self.create_publisher(PathMsg, "~/optimal_path", 10)
        self.cand_pub = self.create_publisher(MarkerArray, "~/candidate_trajectories", 10)
        self.get_logger().info(f"MPPI K={p['samples']} N={p['horizon']} control_dt={p['control_dt']} s on "
                               f"{self.device} ({self.backend}), cost {p['cost.type']}, mode {self.rt.mode}"
                               + (" (auto, use_sim_time)" if p["mode"] == "auto" and self.rt.mode == "lockstep" else ""))

    def _prepare_backends(self) -> None:
        """Compile the solver's backend, and on CUDA the CPU jit too where the kernel would not fly the settings (a
        fleet: :meth:`~.fleet.FleetControl.prepare_device`)."""
        self.compile_backend(self.backend)
        if self.backend == "kernel" and self.params["backend"] == "auto" and (
                settings.refused_values(self.config, "kernel") or missing_features(self.cost, "kernel")):
            from ..core.mppi_jit import numba_status  # noqa: PLC0415

            if numba_status()[0]:   # MPPI will fly the CPU jit (settings or cost terms the kernel lacks)
                self.compile_backend("jit")

    def on_deactivating(self) -> None:
        """Deactivate: one zero command (wings level) before the outputs stop (fleet mode: every vehicle's)."""
        if self.fleet is not None:
            self.fleet.command_zero()
        else:
            self.inputs.command_zero()

    def _warn_unread_cost_parameters(self) -> None:
        """Cost parameters given (params file, ``-p``) that the chosen ``cost.type`` does not read are ignored: say
        so once, with how many and which (a cost-to-go weight under ``cost.type: complex`` flies without the term)."""
        unread = unread_cost_parameters(self.params, getattr(self, "_parameter_overrides", {}))
        if not unread:
            return
        self.counters.bump("parameter_unread")
        kind = self.params["cost.type"]
        readers = sorted({t for s in settings.node_rows() if s.node in unread for t in s.presets})
        shown = ", ".join(unread[:6]) + (f", ... ({len(unread)} in all)" if len(unread) > 6 else "")
        self.get_logger().warning(f"cost.type {kind} does not read {shown}: ignored (cost.type "
                                  f"{' or '.join(readers)} reads them)")

    def compile_backend(self, backend: str) -> None:
        """Compile the solver's ``backend`` before any endpoint exists: a simulator that waits for its
        subscribers must not start while the first path's solver is still compiling (a first start compiles
        the jit kernel for ~10 s, and in real time the vehicle would fly that long unguided)."""
        if backend == "array":
            return
        log = self.get_logger()
        log.info(f"preparing the {backend} backend (a first start on this machine compiles it; "
                 "later starts load it from the cache)")
        took = prepare_backend(backend)
        log.info(f"{backend} backend ready in {took:.2f} s")

    # ---------------------------------------------------------------- parameters
    def _apply(self, v: dict, changed: set) -> None:
        if v["candidates_count"] > v["samples"]:
            raise ConfigError(f"candidates_count: {v['candidates_count']} exceeds samples {v['samples']} "
                              "(the rollouts drawn are a subset of the samples)")
        config = mppi_config(v)
        self.stall.configure(v)
        cost = cost_from_config(cost_config(v), v["airspeed"], v["look_ahead"], v["cost.gain"], "cost")
        with self._solver_lock:
            if self.mppi is not None:
                self.mppi.update_config(config, cost)
                self.mppi.airspeed = v["airspeed"]
                self.mppi.look_ahead = v["look_ahead"]
        if getattr(self, "tracker", None) is not None:
            self.tracker.look_ahead = v["look_ahead"]
        self.config, self.cost = config, cost
        self._ctrl_ns = int(round(config.control_dt * 1e9))
        if self.rt is not None:
            self.rt.config_changed()

    def _max_wind(self) -> float:
        m = self.params["max_wind"]
        return m if m > 0 else self.params["airspeed"]

    # ---------------------------------------------------------------- path
    def _new_mppi(self, path):
        v = self.params
        m = MPPI(self.config, self.cost, path, v["airspeed"], v["look_ahead"], device=self.device,
                 seed=v["seed"], backend=self.backend, cost_to_go_mode="worker")
        if m.backend != self.backend and m.fallback_reason:  # auto: a cost term the fused backend lacks
            self.get_logger().warning(f"MPPI: {m.fallback_reason}")
        return m

    def _on_path(self, msg) -> None:
        """A new path (serialized: its size is checked before it is read). Refused, with the
        reason, when it is malformed, beyond the limits, or the solver cannot take it (the
        fused kernel's shared memory); then the controller keeps its current path."""
        try:
            path = path_from_wire(msg, self.params["map_frame"], "path")
            with self._solver_lock:
                if self.mppi is None:
                    self.mppi = self._new_mppi(path)
                else:
                    old = self.mppi.path
                    try:
                        self.mppi.set_path(path)
                    except Exception:
                        self.mppi.set_path(old)
                        raise
                    self._cold_start()
                self.rt.on_new_mppi()
        except Exception as exc:  # noqa: BLE001 - ConfigError, or a device error: never kill the node
            self.counters.bump("path_rejected", f"{type(exc).__name__}: {exc}; "
                               + ("keeping the current path" if self.path is not None else "waiting for a usable path"))
            return
        self.path = path
        self.tracker = TargetTracker(path, self.params["look_ahead"], LOCATE_TOL)
        self.stall.reset()
        if self._pending is not None:
            ns, got = self._pending
            self._pending = None
            self.inputs.process(ns, got)

    def _cold_start(self) -> None:
        """Forget the warm start (new path, odometry back after a gap): the next pose solves afresh."""
        if self.rt is not None and self.rt.realtime:
            self.rt.cold_start()      # now, or (the worker is solving) before its next solve
        elif self.mppi is not None:
            self.mppi.reset()
        self._last_solve_ns = None

    # ---------------------------------------------------------------- control
    def _on_inputs(self, ns, pose, target, wind):
        if self.mppi is None:
            self._pending = (ns, [pose, target, wind])
            self.counters.bump("waiting_for_path")
            return None
        # Every pose: the target's (segment, s) follows the section 2.2 rule from the last one,
        # checked against the transported point (a point alone is ambiguous where the path
        # overlaps or crosses itself).
        ts, how = self.tracker.follow(pose[0], pose[1], target[0], target[1])
        self.stall.update(ns, self.path, ts, self.inputs.complete)
        if how == "relocated":
            self.counters.bump("target_relocated", f"virtual_target: ({target[0]}, {target[1]}) is not ahead of the "
                               "tracked target on the path; relocated to the nearest path point (segment "
                               f"{ts.seg}, s={ts.s:.3f} m)")
        if self.rt.realtime:
            if not self.rt.due(ns):
                return self._accel  # between control ticks (a grid of control_dt on the pose stamps): hold
        elif self._last_solve_ns is not None and 0 <= ns - self._last_solve_ns < self._ctrl_ns - 1000:
            return self._accel  # between control ticks: hold
        state = np.array(pose, dtype=float)
        if self.mppi is not None and self.mppi.config.rollout_vehicle.active and math.isfinite(self.inputs.yaw_rate):
            # the rollouts' roll model starts from the acceleration flown now: V psi_dot (eqs. 1-3)
            state = np.append(state, self.params["airspeed"] * self.inputs.yaw_rate)
        want_candidates = bool(self.params["publish_candidates"] and self.cand_pub.get_subscription_count())
        if self.rt.realtime:
            return self.rt.submit(ns, state, ts, wind, want_candidates)  # answered by _solve_done
        return self._solved(ns, self._solve(state, ts, wind, want_candidates), want_candidates)

    def _solve_done(self, ns: int, res, want_candidates: bool, loiter_yaw: float | None = None) -> None:
        """Real time, on the executor thread: the worker's solve of the pose ``ns`` is done
        (``loiter_yaw``: a loiter solve, of a pose with that heading)."""
        accel = self._solved(ns, res, want_candidates)
        if loiter_yaw is not None:
            self.mission_end.publish(ns, accel, loiter_yaw)
            lat = self.get_clock().now().nanoseconds - ns
            if 0 <= lat <= int(self.params["max_stamp_jump"] * 1e9):
                self.inputs.latency.add(lat / 1e9)  # (the mission's commands add theirs in publish_command)
        else:
            self.inputs.publish_command(ns, accel)

    def _solved(self, ns: int, res, want_candidates: bool) -> float:
        """Book-keeping and outputs of a solve of the pose ``ns``; the command."""
        self._solver_failing = res is None
        if res is None:
            self._accel = 0.0
            return 0.0
        self._last_solve_ns = ns
        self._accel = res.accel
        self.last_result = res
        self.solves += 1
        self._solve_times.append(res.solve_time_s)
        if len(self._solve_times) > 1000:
            del self._solve_times[:500]
        if self.result_hook is not None:
            self.result_hook(ns, res)
        if self.opt_pub.get_subscription_count():
            self._publish_optimal(ns, res)
        if want_candidates:
            self._publish_candidates(ns)
        return res.accel

    def _solve(self, state, target, wind, keep_rollouts: bool):
        """One MPPI step; a solver exception moves a CUDA controller to the CPU (and retries
        once), and on the CPU gives ``None`` (the caller commands zero)."""
        self.mppi.keep_rollouts = keep_rollouts
        try:
            return self.mppi.command(state, target, wind, now=self.get_clock().now().nanoseconds * 1e-9)
        except Exception as exc:  # noqa: BLE001 - a device error must not kill the node
            why = f"{type(exc).__name__}: {exc}"
            if self.device != "cuda":
                self.counters.bump("solver_error", f"MPPI failed ({why}); commanding zero", level="error")
                return None
            self.counters.bump("solver_error")
            self.fallback_reason = why
            self.get_logger().error(f"MPPI failed on {self.device} ({self.backend}): {why}; switching to the CPU "
                                    "(array backend), cold start")
            self.device, self.backend = "cpu", "array"
            try:
                self.mppi = self._new_mppi(self.path)
                self.mppi.keep_rollouts = keep_rollouts
                return self.mppi.command(state, target, wind)
            except Exception as exc2:  # noqa: BLE001
                self.counters.bump("solver_error", f"MPPI failed on the CPU too ({type(exc2).__name__}: {exc2}); "
                                   "commanding zero", level="error")
                return None

    # ---------------------------------------------------------------- outputs
    def _publish_optimal(self, ns: int, res) -> None:
        self.opt_pub.publish(plan_message(ns, self.params["map_frame"], res.optimal_trajectory))

    def _publish_candidates(self, ns: int) -> None:
        """``candidates_count`` of the K rollouts MPPI weighted in its last iteration (evenly
        downsampled), as LINE_STRIPs. The fused kernel keeps no rollouts: then nothing is
        published, and the log and diagnostics say why (once)."""
        traj = self.mppi.candidate_trajectories(self.params["candidates_count"])
        if traj is None:
            if self._candidates_note is None:
                self._candidates_note = (f"the {self.backend} backend keeps no sampled rollouts: "
                                         "~/candidate_trajectories stays empty (use backend array to see them)")
                self.get_logger().warning(self._candidates_note)
            return
        arr = MarkerArray()
        frame = self.params["map_frame"]
        for j in range(traj.shape[0]):
            mk = Marker()
            set_stamp(mk.header.stamp, ns)
            mk.header.frame_id = frame
            mk.ns = "candidates"
            mk.id = j
            mk.type = Marker.LINE_STRIP
            mk.action = Marker.ADD
            mk.scale.x = 0.05
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = 0.3, 0.6, 1.0, 0.4
            mk.pose.orientation.w = 1.0
            mk.points = [Point(x=float(a), y=float(b)) for a, b in traj[j]]
            arr.markers.append(mk)
        self.cand_pub.publish(arr)

    # ---------------------------------------------------------------- end of mission (nodes/mission_end.py)
    def _last_waypoint(self):
        return None if self.path is None else self.path.waypoints[-1]

    def _loiter_command(self, ns, pose, target, point, wind, path):
        """MPPI on the loiter circle: the same solver, its path swapped for the circle."""
        if self.mppi is None:
            return 0.0
        if self.rt is not None and self.rt.realtime and self.rt.worker.busy:
            return self._accel  # the worker holds the solver: hold the command (never wait on it here)
        lock = getattr(self, "_solver_lock", None)
        if lock is not None:
            lock.acquire()
        try:
            if self.mppi.path is not path:
                self.mppi.set_path(path)
                self._cold_start()
            if self.rt is not None and self.rt.realtime:  # the worker solves it, as on the path
                if not self.rt.due(ns):
                    return self._accel  # between control ticks: hold
                return self.rt.submit(ns, np.array(pose, dtype=float), target, wind, False, loiter=True)
            if self._last_solve_ns is not None and 0 <= ns - self._last_solve_ns < self._ctrl_ns - 1000:
                return self._accel  # between control ticks: hold
            res = self._solve(np.array(pose, dtype=float), target, wind, False)
            self._accel = 0.0 if res is None else res.accel
            if res is not None:
                self._last_solve_ns = ns
            return self._accel
        finally:
            if lock is not None:
                lock.release()

    def _restore_path(self) -> None:
        """A new mission: the mission path back in the solver, cold start."""
        if self.mppi is not None and self.path is not None and self.mppi.path is not self.path:
            self.mppi.set_path(self.path)
            self._cold_start()

    def watchdog(self) -> None:
        if self.fleet is not None:
            return self.fleet.watchdog()
        self.inputs.watchdog()
        if self.rt.realtime and self.rt.worker is not None:
            self.rt.worker.poll()  # a finished solve not yet handed back (see SolveWorker.poll)
        if self.rt.realtime and self.rt.level()[0] > self.rt.last_level:
            self.publish_diagnostics(None)  # a real-time WARN/ERROR goes out now, not at the next period

    def destroy_node(self):
        if self.rt is not None:
            self.rt.stop()
        if self.mppi is not None:
            self.mppi.close()
        if getattr(self, "fleet", None) is not None:
            self.fleet.stop()
        return super().destroy_node()

    def on_time_base_reset(self) -> None:
        if self.fleet is not None:
            return self.fleet.reset_time_base()   # every vehicle's inputs and warm start
        return super().on_time_base_reset()

    def health(self):
        if self.fleet is not None:
            return self.fleet.health()
        level, message, values = self.inputs.health()
        m = self.mppi
        values = {"device": m.device if m is not None else self.device,
                  "backend": m.backend if m is not None else self.backend, "samples": self.config.samples,
                  "horizon": self.config.horizon, "solves": self.solves, **values}
        if self.device_note:
            values["device_note"] = self.device_note
        res = self.last_result
        if res is not None:
            times = self._solve_times
            values.update({"solve_time_ms": 1e3 * res.solve_time_s,
                           "solve_time_mean_ms": 1e3 * sum(times) / len(times), "ess": res.ess,
                           "min_cost": res.min_cost})
        if self._candidates_note:
            values["candidates"] = self._candidates_note
        if self.fallback_reason:
            values["fallback_reason"] = self.fallback_reason
        ctg = self.mppi.cost_to_go if self.mppi is not None else None
        if ctg is not None:
            ctg_level, ctg_msg = ctg.status()
            values["cost_to_go"] = ctg_msg
        if res is not None and res.override:
            values["command_source"] = res.override   # the grid's policy flies instead of MPPI's plan
        if self.mppi is not None and self.mppi.fallback_reason and "fallback_reason" not in values:
            values["fallback_reason"] = self.mppi.fallback_reason
        if self._solver_failing:
            level, message = DIAG_ERROR, f"solver error: commanding zero; {message}"
        elif self.fallback_reason and level < DIAG_WARN:
            level, message = DIAG_WARN, "running on the CPU after a CUDA error"
        if self.mppi is None and level < DIAG_WARN:
            level, message = DIAG_WARN, "no path yet"
        if ctg is not None and STATUS_LEVEL.get(ctg_level, 0) > level:   # off, slow: WARN; failed: ERROR
            level, message = STATUS_LEVEL[ctg_level], ctg_msg
            if ctg_level == "off":
                message += " (flying without the term)"
        if res is not None and not math.isfinite(res.min_cost) and level < DIAG_WARN:
            level, message = DIAG_WARN, "non-finite cost"
        values.update(self.rt.values())
        rt_level, why = self.rt.level()
        if rt_level > level:
            level, message = rt_level, why
        elif why:
            message += "; " + why
        self.rt.last_level = rt_level  # the real-time level last published (a rise goes out at once)
        level, message = self.stall.apply(level, message, values)
        return level, message, values


main = main_for(MppiControllerNode)

if __name__ == "__main__":
    main()
