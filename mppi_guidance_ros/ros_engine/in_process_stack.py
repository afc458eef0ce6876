""":class:`InProcessStack`: the nodes of one scenario run in this process, on one executor;
:func:`run_scenario_ros`: every run of a scenario through it."""

from __future__ import annotations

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
from rclpy.signals import SignalHandlerOptions

from ..core.runner import RunResult
from ..core.scenario import RunSpec, Scenario
from ..nodes.mppi_controller import MppiControllerNode
from ..nodes.ndo_estimator import NdoEstimatorNode
from ..nodes.uav_simulator import UavSimulatorNode
from ..nodes.virtual_target import VirtualTargetNode
from .parameters import CONTROLLER_NODES, _overrides, node_parameters
from .topic_recorder import TopicRecorder

EXECUTORS = ("auto", "events", "single")
_COUNTER = itertools.count()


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
        from ..recording import McapRecorder  # noqa: PLC0415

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
                            log_clock="system" if self.mode == "realtime" else "node",   # (real time: the date)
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

        from ..recording import RecordingError  # noqa: PLC0415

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
