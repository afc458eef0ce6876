"""The ``ros`` engine: every run of a scenario flown through the ROS 2 nodes and topics,
in one process, on one executor, in lockstep sim time, with no launch files.

::

    from mppi_guidance_ros.core import load_scenario
    from mppi_guidance_ros.ros_engine import InProcessStack, run_scenario_ros

    scn = load_scenario("line_wind", preset="fast")
    results = run_scenario_ros(scn, device="cpu", seed=0)      # same list[RunResult] as the core

    with InProcessStack(scn, scn.run("mppi_with_ndo")) as stack:  # one run, nodes at hand
        result = stack.run()
        stack.nodes["uav_simulator"].latency_stats()

Per run the stack starts, in a fresh ``rclpy.Context`` and a unique namespace (``/clock``
and ``/diagnostics`` remapped into it, so stacks never cross-talk):
``virtual_target``, ``ndo_estimator`` (runs with ``wind_estimate: ndo``),
``mppi_controller``, ``pursuit_guidance``, ``l1_guidance`` or ``npfg_guidance``, a :class:`TopicRecorder`, and
``uav_simulator`` in ``lockstep`` mode publishing ``/clock`` (every node has
``use_sim_time``). The closed loop of step k (stamp t_k) is::

    uav_simulator --odom(t_k)--> virtual_target --virtual_target(t_k)--> controller
                  --odom(t_k)--> ndo_estimator  --wind/estimate(t_k)---> controller
                  --odom(t_k)------------------------------------------> controller
    controller --cmd/lateral_accel(t_k)--> uav_simulator: step to t_k+1, publish ...

which is the order of :func:`mppi_guidance_ros.core.runner.run_closed_loop`: the target
updates from the pose of step k, the NDO has taken that pose, the controller solves on a
control tick (else holds), the simulator applies the command for one ``sim_dt``. The
recorder rebuilds each row from the topics (pose, command, true wind, estimate), runs the
core :class:`VirtualTarget` on the recorded poses for the target column and the
completion test, and scores with the core :class:`Recorder`. Hence, on the CPU backend,
the trajectory equals the core engine's to float rounding (the heading travels as a
quaternion).

Executors: ``events`` (rclpy's EventsExecutor, ~3x faster) is used only because the
stack spins it from the calling thread, which does everything; ``single``
(SingleThreadedExecutor) is the conservative choice. ``auto`` picks ``events``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import time

import numpy as np
import rclpy
from geometry_msgs.msg import AccelStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from .core.path import VirtualTarget
from .core import limits, settings
from .core.runner import Recorder, RunResult, step_count
from .core.scenario import RunSpec, Scenario
from .nodes.base import GuidanceNode
from .nodes.conventions import RECORD_QOS
from .nodes.conversions import quaternion_to_yaw
from .nodes.l1_guidance import L1GuidanceNode
from .nodes.mppi_controller import MppiControllerNode, mppi_specs
from .nodes.ndo_estimator import NdoEstimatorNode
from .nodes.npfg_guidance import NpfgGuidanceNode
from .nodes.pursuit_guidance import PursuitGuidanceNode
from .nodes.uav_simulator import UavSimulatorNode
from .nodes.virtual_target import VirtualTargetNode

EXECUTORS = ("auto", "events", "single")
_COUNTER = itertools.count()


# --------------------------------------------------------------------------- parameters
def _floats(v):
    return [float(x) for x in v]


def simulator_parameters(scn: Scenario, run: RunSpec, mode: str = "lockstep", real_time_factor: float = 1.0,
                         command_timeout: float = 10.0, start_subscribers: int = 0) -> dict:
    """Parameters of ``uav_simulator`` for a scenario run."""
    p = {"airspeed": float(scn.airspeed), "sim_dt": float(scn.sim_dt), "a_max": float(scn.a_max),
         "initial.x": float(scn.initial_state[0]), "initial.y": float(scn.initial_state[1]),
         "initial.yaw": float(scn.initial_state[2]), "mode": mode, "real_time_factor": float(real_time_factor),
         "command_timeout": float(command_timeout), "duration": float(scn.duration),
         "start_subscribers": int(start_subscribers)}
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


# --------------------------------------------------------------------------- recorder
class TopicRecorder(GuidanceNode):
    """Records one run from the topics and scores it with the core :class:`Recorder`.

    Subscribes ``odom``, ``cmd/lateral_accel``, ``wind/true`` and (``wind_estimate``
    ``ndo``) ``wind/estimate``. Rows are indexed by step ``k = stamp / sim_dt``. The
    target column and the completion test come from a core :class:`VirtualTarget` fed
    with the recorded poses in order (the same update the ``virtual_target`` node runs).
    The run is over at completion (rows ``0..k_done-1``, as the core engine) or after
    ``duration``; :attr:`done` turns true once every row up to there is complete.
    ``strict=False`` (realtime mode) fills a missing command or estimate with the last one.

    Memory is bounded by the result itself: a row is scored into the core :class:`Recorder`
    (96 bytes) as soon as it is complete (strict) or :attr:`FILL_LAG` steps old (not strict),
    and its messages are dropped; of the MPPI results only the solve time, the ESS and every
    ``keep_predictions``-th predicted trajectory are kept.
    """

    FILL_LAG = 200  # steps: not strict, a row this old is filled with the last command / estimate

    def __init__(self, scn: Scenario, run: RunSpec, node_name: str = "recorder", strict: bool = True,
                 progress=None, **kwargs):
        super().__init__(node_name, **kwargs)
        self.scn, self.run_spec, self.strict, self.progress = scn, run, strict, progress
        self.dt_ns = int(round(scn.sim_dt * 1e9))
        self.n_steps = step_count(scn.duration, scn.sim_dt)
        self.target = VirtualTarget(scn.path, scn.look_ahead)
        self.poses, self.targets, self.cmds, self.winds, self.ests = {}, {}, {}, {}, {}
        self.mppi = []                 # (k, solve_time_s, ess, trajectory or None), from the controller's hook
        self.keep_predictions = 10
        self.rec = Recorder(scn.score, scn.path)
        self.row_k = 0                 # rows 0..row_k-1 are scored into self.rec, their messages dropped
        self._fill = (0.0, (0.0, 0.0), (0.0, 0.0))  # last accel, wind, estimate (the fill of missing ones)
        self.next_k = 0                # next pose the virtual target takes
        self.k_end = None
        self.completed = False
        self.gaps = 0
        self.last_progress = time.perf_counter()
        self.create_subscription(Odometry, "odom", self._on_odom, RECORD_QOS)
        self.create_subscription(AccelStamped, "cmd/lateral_accel", self._on_cmd, RECORD_QOS)
        self.create_subscription(Vector3Stamped, "wind/true", self._on_wind, RECORD_QOS)
        if run.wind_estimate == "ndo":
            self.create_subscription(Vector3Stamped, "wind/estimate", self._on_est, RECORD_QOS)
        self.done = False
        self.on_done = None            # called once when the run is complete
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

    def _set_done(self) -> None:
        self.done = True
        if self.on_done is not None:
            self.on_done()

    def _k(self, stamp) -> int:
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        return (ns + self.dt_ns // 2) // self.dt_ns

    def _on_odom(self, msg: Odometry) -> None:
        k = self._k(msg.header.stamp)
        if k < self.next_k or self.k_end is not None:
            return  # a republished state
        if k > self.next_k:
            self.gaps += 1  # lost poses: the target column can't follow; flagged in the result
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        x, y = p.x, p.y
        self.poses[k] = (x, y, quaternion_to_yaw(q.x, q.y, q.z, q.w))
        self.next_k = k + 1
        self.last_progress = time.perf_counter()
        if k >= self.n_steps:
            self.k_end = self.n_steps
        else:
            ts = self.target.update(x, y)
            if self.target.complete(x, y):
                self.k_end, self.completed = k, True
            else:
                self.targets[k] = ts
        if self.progress is not None and k % 50 == 0:
            self.progress(min(1.0, (k + 1) / max(1, self.n_steps)))
        self._check()

    def _on_cmd(self, msg: AccelStamped) -> None:
        k = self._k(msg.header.stamp)
        if k >= self.row_k:            # (a command for a row already scored is a republish)
            self.cmds[k] = msg.accel.linear.y
            self._check()

    def _on_wind(self, msg: Vector3Stamped) -> None:
        k = self._k(msg.header.stamp)
        if k >= self.row_k:
            self.winds[k] = (msg.vector.x, msg.vector.y)
            self._check()

    def _on_est(self, msg: Vector3Stamped) -> None:
        k = self._k(msg.header.stamp)
        if k >= self.row_k:
            self.ests[k] = (msg.vector.x, msg.vector.y)
            self._check()

    def _estimate(self, k):
        west = self.run_spec.wind_estimate
        if west == "truth":
            return self.winds.get(k)
        if west == "ndo":
            return self.ests.get(k)
        return (0.0, 0.0)

    def missing(self, upto: int | None = None) -> list[str]:
        """What is still missing for rows ``0..upto-1`` (default: up to the end)."""
        n = self.k_end if upto is None else upto
        if n is None:
            return [f"end of run (last pose k={self.next_k - 1})"]
        out = []
        for k in range(self.row_k, n):  # rows before row_k are complete (scored)
            for name, have in (("odom", k in self.poses), ("cmd", k in self.cmds), ("wind/true", k in self.winds),
                               ("wind/estimate", self._estimate(k) is not None)):
                if not have:
                    out.append(f"{name}@k={k}")
        return out

    def _score_rows(self, final: bool = False) -> None:
        """Score every row that is complete (or, not strict, old enough / the run over) and drop its
        messages. A row waits for its pose, command, true wind and estimate; a gap in the poses
        (never filled: poses arrive in order) is skipped only at the end (``final``)."""
        scn = self.scn
        end = self.k_end if self.k_end is not None else self.next_k
        accel, wind, west = self._fill
        while self.row_k < end:
            k = self.row_k
            if k not in self.poses:
                if not final:
                    return
                self.row_k += 1
                continue
            have = k in self.cmds and k in self.winds and self._estimate(k) is not None
            if not have and not (final or (not self.strict and k < self.next_k - self.FILL_LAG)):
                break
            accel = self.cmds.pop(k, accel)
            accel = max(-scn.a_max, min(scn.a_max, float(accel)))
            e = self._estimate(k)
            wind = self.winds.pop(k, wind)
            west = e if e is not None else west
            self.ests.pop(k, None)
            self.rec.record(k * scn.sim_dt, self.poses.pop(k), accel, self.targets.pop(k), wind, west)
            self.row_k += 1
        self._fill = (accel, wind, west)

    def _check(self) -> None:
        if self.done:
            return
        self._score_rows()
        if self.k_end is None:
            return
        if not self.strict:
            if all(k in self.poses for k in range(self.row_k, self.k_end)):
                self._set_done()
            return
        if self.row_k >= self.k_end:
            self._set_done()

    def on_mppi_result(self, ns: int, res) -> None:
        """In-process hook of the MPPI node: solve times, ESS and predictions per control call."""
        k = (ns + self.dt_ns // 2) // self.dt_ns
        keep = self.keep_predictions and len(self.mppi) % max(1, self.keep_predictions) == 0
        self.mppi.append((k, res.solve_time_s, res.ess, res.optimal_trajectory if keep else None))

    def result(self, wall_time_s: float, keep_predictions: int = 10) -> RunResult:
        scn, run = self.scn, self.run_spec
        if self.gaps:
            self.get_logger().warning(f"{self.gaps} gap(s) in the recorded poses: the target and cost columns "
                                      "after a gap are approximate")
        self._score_rows(final=True)
        rec = self.rec
        n = self.k_end if self.k_end is not None else self.next_k
        # Solves at steps the core engine would not reach (after the end) are dropped.
        rec.mppi_times, rec.ess, rec.predictions = [], [], []
        for k, solve_time, ess, traj in sorted(self.mppi, key=lambda e: e[0]):
            if k >= n:
                continue
            rec.mppi_times.append(solve_time)
            rec.ess.append(ess)
            if traj is not None:
                rec.predictions.append((k * scn.sim_dt, traj))
        t_done = self.k_end * scn.sim_dt if self.completed else None
        return rec.result(run.name, run.controller, self.completed, t_done, wall_time_s)


# --------------------------------------------------------------------------- the stack
class InProcessStack:
    """The nodes of one scenario run, started in this process on one executor.

    ``InProcessStack(scn, run, device, seed, backend)`` builds the parameter sets from the
    scenario (:func:`node_parameters`); :meth:`start` creates the context and nodes,
    :meth:`run` spins until the recorder has the whole run and returns its
    :class:`RunResult`; :meth:`close` stops everything (also on ``with`` exit). The nodes
    are in :attr:`nodes` by name (``uav_simulator``, ``virtual_target``, ``ndo_estimator``,
    ``mppi_controller`` / ``pursuit_guidance``, ``recorder``).

    ``mode='realtime'`` steps the simulator on a wall timer (``real_time_factor``) instead;
    the recorder then fills missing commands with the last one. ``namespace`` defaults to
    a unique ``/mppi_engine_<pid>_<n>``. ``executor``: ``auto`` | ``events`` | ``single``.
    ``lean`` skips the parameter and type-description services (not needed in-process).

    ``record``: an MCAP file every topic of the run is written to (:class:`McapRecorder`;
    the namespace is stripped from the recorded names when ``isolate``). ``isolate``
    (default) remaps ``/clock`` and ``/diagnostics`` into the namespace; ``isolate=False`` with
    ``args`` (a ``--ros-args`` list) is the ``guidance_stack`` set-up: real names, the user's
    remappings, namespace and parameters applied to every node (the scenario's values win).
    ``extra_parameters``: ``{node: {param: value}}`` merged over the scenario's.
    """

    def __init__(self, scn: Scenario, run: RunSpec, device: str = "cpu", seed: int = 0, backend: str = "auto",
                 namespace: str | None = None, executor: str = "auto", mode: str = "lockstep",
                 real_time_factor: float = 1.0, progress=None, lean: bool = True, domain_id: int | None = None,
                 stall_timeout: float = 120.0, record: str | None = None, isolate: bool = True,
                 args: list | None = None, extra_parameters: dict | None = None):
        if executor not in EXECUTORS:
            raise ValueError(f"executor: unknown value {executor!r} (expected one of {', '.join(EXECUTORS)})")
        self.scn, self.run_spec = scn, run
        self.device, self.seed, self.backend = device, seed, backend
        self.namespace = namespace or f"/mppi_engine_{os.getpid()}_{next(_COUNTER)}"
        if executor == "events" and record:
            raise ValueError("executor: 'events' cannot record (rclpy's EventsExecutor fails on raw "
                             "subscriptions); use auto or single")
        # auto: events (~3x faster), except when recording (raw subscriptions need the single executor)
        self.executor_kind = ("single" if record else "events") if executor == "auto" else executor
        self.mode = mode
        self.progress = progress
        self.lean = lean
        self.domain_id = domain_id
        self.stall_timeout = stall_timeout
        self.n_odom_subscribers = 3 + (run.wind_estimate == "ndo")
        self.parameters = node_parameters(scn, run, device, seed, backend, mode=mode,
                                          real_time_factor=real_time_factor,
                                          start_subscribers=self.n_odom_subscribers)
        for node, extra in (extra_parameters or {}).items():
            self.parameters.setdefault(node, {}).update(extra)
        self.record = record
        self.isolate = isolate
        self.args = list(args or [])
        self.mcap = None
        self.context = None
        self.executor = None
        self.nodes: dict[str, Node] = {}

    # -- lifecycle -----------------------------------------------------------
    def start(self) -> "InProcessStack":
        self.context = rclpy.Context()
        kw = {} if self.domain_id is None else {"domain_id": self.domain_id}
        rclpy.init(args=["mppi_guidance_ros"] + self.args, context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO, **kw)
        ns = self.namespace
        if self.isolate:
            remap = ["--ros-args", "-r", f"/clock:={ns}/clock", "-r", f"/diagnostics:={ns}/diagnostics"]
        else:
            remap = ["--ros-args"]
        common = {"context": self.context, "namespace": ns, "use_global_arguments": not self.isolate}
        if self.lean:
            common["start_parameter_services"] = False

        def make(cls, name, extra_remap=()):
            node = cls(parameter_overrides=_overrides(self.parameters.get(name, {}), lean=self.lean),
                       cli_args=remap + list(extra_remap), **common)
            self.nodes[name] = node
            return node

        try:
            run = self.run_spec
            make(VirtualTargetNode, "virtual_target")
            if run.wind_estimate == "ndo":
                make(NdoEstimatorNode, "ndo_estimator")
            name, cls = CONTROLLER_NODES[run.controller]
            extra = ["-r", "wind/estimate:=wind/true"] if run.wind_estimate == "truth" else []  # (pursuit: unused)
            ctrl = make(cls, name, extra)
            rec = TopicRecorder(self.scn, run, strict=self.mode == "lockstep", progress=self.progress,
                                parameter_overrides=_overrides({}, lean=self.lean), cli_args=remap, **common)
            self.nodes["recorder"] = rec
            if isinstance(ctrl, MppiControllerNode):
                ctrl.result_hook = rec.on_mppi_result
            if self.record:
                self.mcap = self._make_mcap_recorder(rec, remap, common)
                self.nodes["mcap_recorder"] = self.mcap
            make(UavSimulatorNode, "uav_simulator")
            if self.mcap is not None:  # every topic the stack's nodes publish, before the first state
                self.mcap.subscribe_publishers(self.nodes.values())
            if self.executor_kind == "events":
                from rclpy.experimental import EventsExecutor  # noqa: PLC0415

                self.executor = EventsExecutor(context=self.context)
            else:
                self.executor = SingleThreadedExecutor(context=self.context)
            for node in self.nodes.values():
                self.executor.add_node(node)
        except BaseException:
            self.close()
            raise
        return self

    def _make_mcap_recorder(self, rec, remap, common):
        """The MCAP recorder: the run's streams subscribed at once (resolved like the nodes'
        names: namespace and remappings), the rest (path, optimal path, markers, setpoints) found
        on the graph under the namespace, ``/clock`` and ``/diagnostics``."""
        from .recording import McapRecorder  # noqa: PLC0415

        streams = {"odom": Odometry, "cmd/lateral_accel": AccelStamped, "wind/true": Vector3Stamped}
        if self.run_spec.wind_estimate == "ndo":
            streams["wind/estimate"] = Vector3Stamped
        from geometry_msgs.msg import PointStamped  # noqa: PLC0415
        from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: PLC0415

        streams["virtual_target"] = PointStamped
        topics = {rec.resolve_topic_name(k): v for k, v in streams.items()}
        topics[rec.resolve_topic_name("/clock")] = ClockMsg
        ns = rec.get_namespace()
        scope = [ns if ns != "/" else "/", rec.resolve_topic_name("/clock"), rec.resolve_topic_name("/diagnostics")]
        return McapRecorder(self.record, topics=topics, scope=scope,
                            strip_prefix=self.namespace if self.isolate else "",
                            parameter_overrides=_overrides({}, lean=self.lean), cli_args=remap, **common)

    def drain_recording(self, timeout: float = 3.0) -> bool:
        """Spin until the MCAP recorder has every pose the run's recorder saw (or ``timeout``)."""
        if self.mcap is None:
            return True
        rec, mc = self.recorder, self.mcap
        odom = mc.recorded_name(rec.resolve_topic_name("odom"))
        return self.spin_until(lambda: mc.counts.get(odom, 0) >= rec.next_k, timeout=timeout, poll=0.01)

    def close(self) -> None:
        """Stop the executor and every node. When the MCAP file could not be written, raise its
        :class:`~mppi_guidance_ros.recording.RecordingError` after the teardown, unless an exception
        is already on its way (a ``with`` body or :meth:`start` that failed)."""
        import sys  # noqa: PLC0415

        from .recording import RecordingError  # noqa: PLC0415

        failed = None
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None
        for node in self.nodes.values():
            try:
                node.destroy_node()
            except RecordingError as exc:
                failed = exc
            except Exception:  # noqa: BLE001 - best effort teardown
                pass
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)
            self.context = None
        if failed is not None and sys.exc_info()[1] is None:
            raise failed

    def __enter__(self):
        if self.context is None:
            self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def recorder(self) -> TopicRecorder:
        return self.nodes["recorder"]

    # -- running -------------------------------------------------------------
    def spin_until(self, predicate, timeout: float | None = None, poll: float = 0.05) -> bool:
        """Spin the executor from this thread until ``predicate()`` (or ``timeout`` wall seconds).

        The executor runs natively between polls: a steady-clock timer evaluates the
        predicate every ``poll`` seconds and wakes the spin when it holds.
        """
        from rclpy.task import Future  # noqa: PLC0415

        done = Future()
        deadline = None if timeout is None else time.perf_counter() + timeout

        def check():
            if done.done():
                return
            if self.stop_requested:  # set by a signal handler: stop here, between callbacks
                done.set_exception(KeyboardInterrupt())
                return
            try:
                if predicate():
                    done.set_result(True)
                elif deadline is not None and time.perf_counter() > deadline:
                    done.set_result(False)
            except BaseException as exc:  # noqa: BLE001 - re-raised below in the caller's thread
                done.set_exception(exc)

        check()
        if done.done():
            return done.result()
        node = self.recorder
        timer = node.create_timer(poll, check, clock=node._steady)
        self._done_future = done
        try:
            while not done.done():
                if not self.context.ok():  # rclpy's signal handler (if installed) shut it down
                    raise KeyboardInterrupt
                try:
                    self.executor.spin_until_future_complete(done, timeout_sec=1.0)
                except ExternalShutdownException:
                    raise KeyboardInterrupt from None
        finally:
            self._done_future = None
            node.destroy_timer(timer)
        return done.result()

    def run(self) -> RunResult:
        """Fly the run to completion (or ``duration``) and return its :class:`RunResult`."""
        if self.context is None:
            self.start()
        rec = self.recorder
        wall0 = time.perf_counter()
        rec.last_progress = wall0

        def finished():
            if rec.done:
                return True
            if time.perf_counter() - rec.last_progress > self.stall_timeout:
                raise RuntimeError(f"ros engine: run {self.run_spec.name!r} stalled for {self.stall_timeout} s "
                                   f"at step {rec.next_k}; missing {rec.missing(rec.next_k)[:8]}")
            return False

        rec.on_done = lambda: self._done_future is not None and not self._done_future.done() and \
            self._done_future.set_result(True)
        self.spin_until(finished)
        wall = time.perf_counter() - wall0
        self.drain_recording()
        if self.progress is not None:
            self.progress(1.0)
        return rec.result(wall)

    _done_future = None
    # Set (e.g. from a SIGINT handler that only sets it) to end spin_until / run with
    # KeyboardInterrupt at the next poll, between callbacks: a KeyboardInterrupt raised inside
    # rclpy's message conversion would surface as an unrelated RuntimeError.
    stop_requested = False


def run_scenario_ros(scn: Scenario, device: str = "cpu", seed: int = 0, backend: str = "auto", progress=None,
                     runs=None, executor: str = "auto", record=None) -> list[RunResult]:
    """Every run of a scenario (or those named in ``runs``) through the ROS nodes.

    Same signature and result as :func:`mppi_guidance_ros.core.runner.run_scenario`.
    ``record``: ``callable(run_name) -> MCAP path`` (or ``None``): each run is recorded.
    """
    out = []
    for r in scn.runs:
        if runs and r.name not in runs:
            continue
        cb = (lambda f, name=r.name: progress(name, f)) if progress else None
        with InProcessStack(scn, r, device=device, seed=seed, backend=backend, executor=executor,
                            progress=cb, record=record(r.name) if record else None) as stack:
            out.append(stack.run())
    return out


def record_paths(base: str, names: list[str], prefix: str | None = None) -> dict:
    """MCAP path per run for ``--record FILE.mcap``: ``FILE.mcap`` for a single run (and no
    ``prefix``), else ``FILE_[<prefix>_]<run>.mcap``."""
    if len(names) == 1 and prefix is None:
        return {names[0]: base}
    stem, ext = os.path.splitext(base)
    tag = "".join(c if c.isalnum() or c in "-_." else "_" for c in prefix) + "_" if prefix else ""
    return {n: f"{stem}_{tag}{n}{ext or '.mcap'}" for n in names}


def max_position_difference(a: RunResult, b: RunResult) -> float:
    """Largest distance [m] between two runs' positions at the same step (inf if lengths differ)."""
    xa, ya, xb, yb = a.series["x"], a.series["y"], b.series["x"], b.series["y"]
    if len(xa) != len(xb):
        return math.inf
    if not len(xa):
        return 0.0
    return float(np.max(np.hypot(xa - xb, ya - yb)))
