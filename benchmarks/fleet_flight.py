#!/usr/bin/env python3
"""A fleet flown in real time as separate processes: each vehicle's maximum tracking error next to a single
controller's on the same start.

Every vehicle ``uavK`` (K = 1..N) flies its own copy of a shipped scenario's path (``--scenario``, the paper's
trapezoid by default), translated ``--spacing`` m north per vehicle, from one of ``--starts`` S start offsets
(vehicle ``uavK`` from start ``(K - 1) % S``; start j is ``--offset`` x j / (S - 1) m to the right of the first
leg and turned ``--heading`` x j / (S - 1) deg, to the left for even j and to the right for odd j). Its
``uav_simulator`` (``mode: realtime``, ``use_sim_time: false``, ``publish_clock: false``, the scenario's wind and
vehicle, ``start_subscribers: 4``: its target, its NDO, the fleet controller and this process's recorder),
``virtual_target`` and ``ndo_estimator`` (``stamp_period: 0``, wall-clock stamps, as launch/fleet.launch.py sets
them) run under ``/uavK`` with the shipped params files, then a file of these values. ``--stack process`` (the
default) runs the three nodes of a vehicle in ONE process on one executor (``--stack-executor``: rclpy's
EventsExecutor by default, or its SingleThreadedExecutor; this script's ``--vehicle-stack`` mode: the package has
no launch-free start of a vehicle without its controller, ``guidance_stack`` also starts the controller, on sim
time); ``--stack nodes`` runs each node its own process, as ``ros2 run`` and the launch files do (measured on 2 CPU
cores, one vehicle at 100 Hz: 0.25 cores for the stack on the events executor, 0.41 on the single-threaded one,
0.52 as three processes). The N vehicles are split over ``--nodes`` P fleet ``mppi_controller``
processes (``mppi_controller`` for P = 1, else ``mppi_controller_0`` .. ``_{P-1}``, the shipped params file keyed
to that name), each with ``vehicles: [its subset]`` (contiguous, sizes as even as can be), ``mode: realtime``,
``device``, ``on_complete: zero``, ``use_sim_time: false``, the sizes and every ``--set``. The fleet nodes start
first, then the vehicles' processes (``--controllers-after S``: the vehicles first, the controllers S s later); the
simulators wait for their odometry's subscribers (``start_subscribers``) and the flight is timed once each vehicle's
odometry has its target's, its NDO's and the recorder's.

This process records each vehicle's odometry and commands (raw messages taken from subscriptions that no executor
waits on, read after the flight), its ``guidance/complete`` and the controllers' ``/diagnostics``. Per vehicle:
``max_tracking_error`` (the campaign detectors' tracking error, core/campaign/detectors.py: the largest distance to
the stretch of path behind the target once the approach to the path is over, on the trajectory sampled every
0.1 s, the target replayed by the core's VirtualTarget), ``xte_max`` (the largest distance to the path over the
whole flight to completion, the approach included), completion (the topic) and its time (the replayed target:
from the first pose to the completing pose, stamp time), the time from the first pose to the first pose that flies a
command (unguided: from the simulator's twist; the first command received here, ``first_command_rx_s``, comes later
where this process's subscription matched the controller's publisher late), the command latency (pose stamp to receipt
here: one hop more than the node's), the node's
``v.latency_*`` and the worst level of the statuses that name the vehicle. Per fleet node: ticks, tick solve time
p50 / p95 / p99 / max, deadline misses, late commands, its worst level and messages (all from its last status
before its last vehicle completed). CPU: each process group's user + system time over the flight
(``/proc``), as cores: per vehicle stack and per controller (its cost-to-go workers included).

``--singles``: first, for each start j, one vehicle (``/singleJ``) with an ordinary ``mppi_controller`` (no
``vehicles``; the same sizes, device and ``--set``, real time) flown alone, ``--single-repeats`` times; the
reference of start j is the median of its max tracking errors. Each fleet vehicle's ratio to the reference of its
start, and whether it is within 10 % (the goal: every vehicle of a 32-vehicle fleet within 10 % of a single
controller on the same start).

Shutdown: SIGINT to every process group at once, SIGKILL 10 s later; non-zero exit codes are reported in the row.
Logs (one per process), the params files written, go to a temp folder whose path is printed. ``--install DIR``
runs the nodes of a colcon install (``ros2 run``'s executables, its share/config files); by default the source
tree's modules (``python -m mppi_guidance_ros.nodes.<node>``) and config/.

    python3 benchmarks/fleet_flight.py --vehicles 2 --nodes 1 --device cpu --samples 64 --horizon 10 \\
        --control_dt 0.05 --singles --starts 2
    python3 benchmarks/fleet_flight.py --vehicles 4 --nodes 2 --device cpu --samples 64 --horizon 10 --control_dt 0.05
    python3 benchmarks/fleet_flight.py --vehicles 32 --nodes 4,8 --device cuda --singles --single-repeats 3 --out DIR
    python3 benchmarks/fleet_flight.py --vehicles 8,16,32 --nodes 4 --device cuda --set cost.cost_to_go=0.0
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.abspath(__file__)
REPO = os.path.dirname(os.path.dirname(HERE))
try:
    import mppi_guidance_ros  # noqa: F401 - the installed package (a colcon install's, with --install)
except ImportError:
    sys.path.insert(0, REPO)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from mppi_guidance_ros.nodes.fleet_realtime import SPLIT  # noqa: E402

STACK_NODES = ("uav_simulator", "virtual_target", "ndo_estimator")
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
GOAL = 1.10   # a fleet vehicle's max tracking error within 10 % of the single controller's on its start


# --------------------------------------------------------------------------- a vehicle's three nodes in one process
def vehicle_stack(ns: str, config: str, pfile: str, executor: str = "single") -> int:
    """The simulator, target and NDO of namespace ``ns`` on one executor (``single``: rclpy's
    SingleThreadedExecutor, ``events``: its EventsExecutor) until SIGINT / SIGTERM (each node: ``config``'s shipped
    file, then ``pfile``); exit code 0, or 1 when a node failed."""
    import rclpy  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

    from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    if executor == "events":
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415

        ex = EventsExecutor()
    else:
        ex = SingleThreadedExecutor()
    nodes, rc = [], 0
    try:
        for cls, name in ((VirtualTargetNode, "virtual_target"), (NdoEstimatorNode, "ndo_estimator"),
                          (UavSimulatorNode, "uav_simulator")):
            args = ["--ros-args", "--params-file", os.path.join(config, f"{name}.yaml"), "--params-file", pfile]
            nodes.append(cls(namespace=ns, cli_args=args))
            ex.add_node(nodes[-1])
        while not stop and rclpy.ok():
            ex.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - a node that refused to start or failed: say why, exit 1
        print(f"[FATAL] vehicle stack {ns}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        rc = 1
    finally:
        ex.shutdown(timeout_sec=5.0)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return rc


# --------------------------------------------------------------------------- set-up
class Setup:
    """What every flight shares: the scenario, the shipped files, the commands that start the processes."""

    def __init__(self, a):
        from mppi_guidance_ros.core import load_scenario  # noqa: PLC0415
        from mppi_guidance_ros.ros_engine.parameters import simulator_parameters  # noqa: PLC0415

        self.a = a
        self.scn = load_scenario(a.scenario)
        run = self.scn.run(a.run) if a.run else self.scn.runs[0]
        sim = simulator_parameters(self.scn, run)
        self.sim_scenario = {k: v for k, v in sim.items() if k.startswith(("wind.", "vehicle."))
                             or k in ("airspeed", "sim_dt", "a_max")}
        self.tmp = tempfile.mkdtemp(prefix="fleet_flight_")
        self.traces = {}   # --trace: "<row>/<vehicle>/poses" and "/commands" -> the recorded arrays
        if a.install:
            from ros_fixtures import ros2_run_path, sourced_env  # noqa: PLC0415

            self.env = sourced_env(a.install)
            self.config = os.path.join(a.install, "mppi_guidance_ros", "share", "mppi_guidance_ros", "config")
            self.exe = {n: [ros2_run_path(a.install, n)] for n in STACK_NODES + ("mppi_controller",)}
        else:
            self.env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONWARNINGS="ignore::DeprecationWarning")
            self.env["PYTHONPATH"] = os.pathsep.join([REPO] + [p for p in self.env.get("PYTHONPATH", "").split(
                os.pathsep) if p])
            self.config = os.path.join(REPO, "config")
            self.exe = {n: [sys.executable, "-m", f"mppi_guidance_ros.nodes.{n}"] for n in
                        STACK_NODES + ("mppi_controller",)}
        with open(os.path.join(self.config, "mppi_controller.yaml"), encoding="utf-8") as fh:
            self.shipped_ctrl = next(iter(yaml.safe_load(fh).values()))["ros__parameters"]
        with open(os.path.join(self.config, "uav_simulator.yaml"), encoding="utf-8") as fh:
            self.airspeed = float(next(iter(yaml.safe_load(fh).values()))["ros__parameters"]["airspeed"])
        self.airspeed = float(self.sim_scenario.get("airspeed", self.airspeed))
        self.controller = {"mode": "realtime", "use_sim_time": False, "device": a.device, "on_complete": "zero"}
        if a.backend:
            self.controller["backend"] = a.backend
        for key in ("samples", "horizon", "control_dt"):
            if getattr(a, key):
                self.controller[key] = getattr(a, key)
        for item in a.set:
            key, value = item.split("=", 1)
            self.controller[key] = yaml.safe_load(value)
        self.sizes = {k: self.controller.get(k, self.shipped_ctrl[k]) for k in ("samples", "horizon", "control_dt")}

    def start(self, j: int) -> dict:
        """Start ``j`` on the untranslated path: ``{x, y, yaw, offset, heading_offset_deg}``."""
        s = self.a.starts
        f = j / (s - 1) if s > 1 else 0.0
        x0, y0, yaw0 = (float(v) for v in self.scn.initial_state)
        d = self.a.offset * f
        h = math.radians(self.a.heading * f) * (1.0 if j % 2 == 0 else -1.0)
        return {"x": x0 + d * math.sin(yaw0), "y": y0 - d * math.cos(yaw0), "yaw": yaw0 + h, "offset_m": d,
                "heading_offset_deg": math.degrees(h)}

    def waypoints(self, dy: float) -> list:
        return [float(c) + (dy if i % 2 else 0.0) for i, c in enumerate(np.asarray(self.scn.path.waypoints).ravel())]

    def vehicle_params(self, ns: str, j: int, dy: float) -> str:
        """The params file of a vehicle's three nodes (after their shipped files)."""
        st = self.start(j)
        sim = {"mode": "realtime", "use_sim_time": False, "publish_clock": False, "start_subscribers": 4,
               "start_timeout": float(self.a.startup_timeout), "stop_on_complete": True,
               "duration": float(self.a.seconds), "initial.x": st["x"], "initial.y": st["y"] + dy,
               "initial.yaw": st["yaw"], **self.sim_scenario}
        target = {"use_sim_time": False, "waypoints": self.waypoints(dy), "look_ahead": float(self.scn.look_ahead)}
        ndo = {"use_sim_time": False, "stamp_period": 0.0, "airspeed": self.airspeed}
        path = os.path.join(self.tmp, f"{ns.strip('/')}.yaml")
        with open(path, "w", encoding="utf-8") as fh:
            yaml.safe_dump({f"{ns}/uav_simulator": {"ros__parameters": sim},
                            f"{ns}/virtual_target": {"ros__parameters": target},
                            f"{ns}/ndo_estimator": {"ros__parameters": ndo}}, fh)
        return path

    def stack_commands(self, ns: str, pfile: str) -> list:
        """``[(label, argv)]`` of one vehicle's processes."""
        if self.a.stack == "process":
            py = [sys.executable] if not self.a.install else ["python3"]
            return [("stack", py + [HERE, "--vehicle-stack", ns, "--stack-config", self.config,
                                    "--stack-params", pfile, "--stack-executor", self.a.stack_executor])]
        return [(n, self.exe[n] + ["--ros-args", "--params-file", os.path.join(self.config, f"{n}.yaml"),
                                   "--params-file", pfile, "-r", f"__ns:={ns}"]) for n in STACK_NODES]

    def controller_command(self, tag: str, name: str, ns: str, vehicles) -> list:
        """A controller process: the shipped file (keyed to ``name`` when it is not ``mppi_controller``), then
        the benchmark's values (``vehicles``: a fleet's, or ``None`` for a single controller)."""
        shipped = os.path.join(self.config, "mppi_controller.yaml")
        key = f"{ns.rstrip('/')}/{name}" if ns != "/" else f"/{name}"
        if name != "mppi_controller":
            shipped = os.path.join(self.tmp, f"{tag}_shipped.yaml")
            with open(shipped, "w", encoding="utf-8") as fh:
                yaml.safe_dump({key: {"ros__parameters": self.shipped_ctrl}}, fh)
        over = dict(self.controller)
        if vehicles is not None:
            over["vehicles"] = list(vehicles)
        pfile = os.path.join(self.tmp, f"{tag}.yaml")
        with open(pfile, "w", encoding="utf-8") as fh:
            yaml.safe_dump({key: {"ros__parameters": over}}, fh)
        return self.exe["mppi_controller"] + ["--ros-args", "--params-file", shipped, "--params-file", pfile,
                                              "-r", f"__node:={name}", "-r", f"__ns:={ns}"]


# --------------------------------------------------------------------------- recording
class Recorder:
    """Each vehicle's odometry and commands (raw, taken by :meth:`poll`), its completion and the controllers'
    and simulators' statuses."""

    def __init__(self, namespaces, controllers):
        import rclpy  # noqa: PLC0415
        from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
        from geometry_msgs.msg import AccelStamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: PLC0415
        from rclpy.parameter import Parameter  # noqa: PLC0415
        from std_msgs.msg import Bool  # noqa: PLC0415

        from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, RECORD_QOS  # noqa: PLC0415

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx)
        self.node = rclpy.create_node("fleet_flight_recorder", context=self.ctx,
                                      parameter_overrides=[Parameter("use_sim_time", value=False)])
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.controllers = set(controllers)
        self.ns = list(namespaces)
        self.odom = {ns: [] for ns in self.ns}     # (received ns, bytes)
        self.cmds = {ns: [] for ns in self.ns}
        self.complete = {}                         # ns -> wall ns of the first True
        self.diags = []                            # (wall ns, status name, level, message, values)
        self.sims = {}                             # ns -> [(wall ns, level, message)] of its simulator
        self._types = (Odometry, AccelStamped)
        self._subs = []
        qos = RECORD_QOS.get_c_qos_profile()
        from rclpy.type_support import check_is_valid_msg_type  # noqa: PLC0415

        for typ in self._types:
            check_is_valid_msg_type(typ)   # (imports its type support)
        for ns in self.ns:
            for typ, topic, store in ((Odometry, f"{ns}/odom", self.odom[ns]),
                                      (AccelStamped, f"{ns}/cmd/lateral_accel", self.cmds[ns])):
                with self.node.handle:
                    self._subs.append((_rclpy.Subscription(self.node.handle, typ, topic, qos), typ, store))
            self.node.create_subscription(Bool, f"{ns}/guidance/complete", self._on_complete(ns), LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 1000)

    def _on_complete(self, ns):
        def cb(m):
            if m.data and ns not in self.complete:
                self.complete[ns] = time.time_ns()
        return cb

    def _diag(self, arr):
        now = time.time_ns()
        for st in arr.status:
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            if st.name in self.controllers:
                self.diags.append((now, st.name, level, st.message, {kv.key: kv.value for kv in st.values}))
            elif st.name.endswith("/uav_simulator"):
                ns = st.name[:-len("/uav_simulator")]
                if ns in self.odom:
                    self.sims.setdefault(ns, []).append((now, level, st.message))

    def poll(self) -> None:
        for h, typ, store in self._subs:
            with h:
                while True:
                    r = h.take_message(typ, True)
                    if r is None:
                        break
                    store.append((r[1].get("received_timestamp") or time.time_ns(), r[0]))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            self.ex.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))
            self.poll()
            if time.monotonic() >= end:
                return

    def odom_subscribers(self, ns: str) -> int:
        return self.node.count_subscribers(f"{ns}/odom")

    def poses(self, ns: str) -> np.ndarray:
        """``(n, 6)``: stamp ns, x, y, yaw, received ns, yaw rate [rad/s] (the simulator's twist: the lateral
        acceleration it applied over the airspeed; in stamp order, repeated stamps dropped)."""
        from mppi_guidance_ros.nodes import cdr  # noqa: PLC0415
        from mppi_guidance_ros.nodes.conversions import quaternion_to_yaw, stamp_ns  # noqa: PLC0415

        rows = []
        for rx, raw in self.odom[ns]:
            m = cdr.odometry(raw)
            q = m.pose.pose.orientation
            rows.append((stamp_ns(m.header.stamp), m.pose.pose.position.x, m.pose.pose.position.y,
                         quaternion_to_yaw(q.x, q.y, q.z, q.w), rx, m.twist.twist.angular.z))
        out = np.array(rows, dtype=float).reshape(-1, 6)
        if len(out):
            out = out[np.argsort(out[:, 0], kind="stable")]
            out = out[np.concatenate([[True], np.diff(out[:, 0]) > 0])]
        return out

    def commands(self, ns: str) -> np.ndarray:
        """``(n, 3)``: stamp ns, lateral acceleration, received ns."""
        from rclpy.serialization import deserialize_message  # noqa: PLC0415

        from mppi_guidance_ros.nodes.conversions import stamp_ns  # noqa: PLC0415

        rows = []
        for rx, raw in self.cmds[ns]:
            m = deserialize_message(raw, self._types[1])
            rows.append((stamp_ns(m.header.stamp), m.accel.linear.y, rx))
        return np.array(rows, dtype=float).reshape(-1, 3)

    def close(self) -> None:
        for h, _, _ in self._subs:
            h.destroy_when_not_in_use()
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


# --------------------------------------------------------------------------- processes and CPU
def start_process(argv, env, log_path):
    log = open(log_path, "wb")
    return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True), log


def group_cpu(pgids) -> dict:
    """``{pgid: user + system CPU seconds}`` of every live process in each process group (/proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    want = set(pgids)
    out = dict.fromkeys(want, 0.0)
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat", "rb") as fh:
                f = fh.read().rsplit(b")", 1)[1].split()
        except OSError:
            continue
        pg = int(f[2])
        if pg in want:
            out[pg] += (int(f[11]) + int(f[12])) / tick
    return out


def stop_all(procs, timeout: float = 10.0) -> dict:
    """SIGINT to every process group at once, then wait; SIGKILL the groups still there after ``timeout``.
    ``{label: exit code}`` (a killed one: its negative signal)."""
    for _, p, _ in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    end = time.monotonic() + timeout
    for _, p, _ in procs:
        try:
            p.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    codes = {}
    for label, p, log in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(5.0)
            codes[label] = f"killed ({p.returncode})"
        else:
            codes[label] = p.returncode
        try:   # what the group left behind (cost-to-go workers)
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        log.close()
    return codes


# --------------------------------------------------------------------------- scoring
def rank(xs, q):
    s = sorted(x for x in xs if x is not None)
    return s[min(len(s) - 1, max(0, int(math.ceil(q / 100.0 * len(s))) - 1))] if s else None


def median(xs):
    s = sorted(x for x in xs if x is not None)
    if not s:
        return None
    return s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])


def score(setup: Setup, poses: np.ndarray, dy: float) -> dict:
    """The flight's tracking figures on its recorded poses. Pose k is the simulator's step k (it publishes every
    step; the recorder's reliable subscription keeps 2000): times are sim time, k sim_dt, which is the wall time
    only while the simulator keeps real time (``sim_rate_hz``: its steps per second of stamp time)."""
    from mppi_guidance_ros.core.campaign.detectors import DetectorSettings, detect  # noqa: PLC0415
    from mppi_guidance_ros.core.path import Path, VirtualTarget  # noqa: PLC0415

    out = {"poses": int(len(poses)), "completed_replay": False, "t_complete": None, "t_complete_wall": None,
           "sim_rate_hz": None, "max_tracking_error": None,
           "xte_max": None, "max_excursion": None, "loops": None, "acquired": False}
    if len(poses) < 2:
        return out
    path = Path(np.array(setup.waypoints(dy)).reshape(-1, 2))
    vt = VirtualTarget(path, setup.scn.look_ahead)
    t = (poses[:, 0] - poses[0, 0]) / 1e9
    arc = np.empty(len(poses))
    k_end = len(poses) - 1
    for k in range(len(poses)):
        st = vt.update(poses[k, 1], poses[k, 2])
        arc[k] = path.arc_start[st.seg] + st.s
        if vt.complete(poses[k, 1], poses[k, 2]):
            k_end, out["completed_replay"] = k, True
            break
    n = k_end + 1
    if out["completed_replay"]:   # sim time: the simulator publishes every step; stamp (wall) time
        out["t_complete"] = float(k_end * setup.scn.sim_dt)
        out["t_complete_wall"] = float(t[k_end])
    if t[k_end] > 0:
        out["sim_rate_hz"] = float(k_end / t[k_end])   # its steps per wall second (1 / sim_dt in real time)
    x, y = poses[:n, 1], poses[:n, 2]
    out["xte_max"] = float(np.max(path.distance(x, y)))
    ds = DetectorSettings()
    from mppi_guidance_ros.core.campaign.detectors import stride  # noqa: PLC0415

    idx = np.arange(0, n, stride(ds, setup.scn.sim_dt))   # every stride-th step, as the campaigns sample
    grid = idx * setup.scn.sim_dt
    traj = {"t": grid, "x": x[idx], "y": y[idx], "heading": poses[idx, 3], "arc": arc[idx],
            "wind_x": np.zeros(len(grid)), "wind_y": np.zeros(len(grid))}
    wind = setup.sim_scenario
    if wind.get("wind.model") == "constant":   # the detectors' wind: the legs' crab angles (a constant wind only)
        traj["wind_x"][:] = wind.get("wind.x", 0.0)
        traj["wind_y"][:] = wind.get("wind.y", 0.0)
    d = detect(traj, path, setup.airspeed, setup.scn.look_ahead, out["t_complete"], ds)
    out.update({"max_tracking_error": d["max_tracking_error"], "max_excursion": d["max_excursion"],
                "loops": d["loops"], "acquired": d["acquired"]})
    return out


def status_before(diags, name, until_ns):
    """The statuses of controller ``name`` up to ``until_ns`` (all of them when ``until_ns`` is None)."""
    return [d for d in diags if d[1] == name and (until_ns is None or d[0] <= until_ns)]


SETTLE_NS = int(0.5e9)   # statuses received this soon after a flight's first pose may still describe the wait


def in_flight(statuses, since_ns):
    """The statuses (wall ns first) from :data:`SETTLE_NS` after ``since_ns`` on (none when the flight never
    started)."""
    return [] if since_ns is None else [d for d in statuses if d[0] >= since_ns + SETTLE_NS]


def present(xs) -> list:
    return [x for x in xs if x is not None]


def fv(values, key):
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return None


# --------------------------------------------------------------------------- one flight
def fly(setup: Setup, vehicles, controllers, label: str) -> dict:
    """Fly ``vehicles`` ``[(ns, start j, dy)]`` with ``controllers`` ``[(tag, node name, namespace, vehicle names or
    None)]``: the row (per vehicle, per controller, CPU, exit codes)."""
    a = setup.a
    names = [f"{ns.rstrip('/')}/{n}" if ns != "/" else f"/{n}" for _, n, ns, _ in controllers]
    rec = Recorder([v[0] for v in vehicles], names)
    procs, groups = [], {}
    t_start = time.monotonic()
    aborted = None
    samples = []     # (wall ns, {pgid: cpu s})
    try:
        def start_controllers():
            for tag, name, ns, vnames in controllers:
                argv = setup.controller_command(f"{label}_{tag}", name, ns, vnames)
                p, log = start_process(argv, setup.env, os.path.join(setup.tmp, f"{label}_{tag}.log"))
                procs.append((f"{label}_{tag}", p, log))
                groups[("controller", tag)] = [p.pid]

        def start_vehicles():
            for ns, j, dy in vehicles:
                pfile = setup.vehicle_params(ns, j, dy)
                for what, argv in setup.stack_commands(ns, pfile):
                    tag = f"{label}_{ns.strip('/')}_{what}"
                    p, log = start_process(argv, setup.env, os.path.join(setup.tmp, f"{tag}.log"))
                    procs.append((tag, p, log))
                    groups.setdefault(("stack", ns), []).append(p.pid)

        # The controllers first (by default): with LOCALHOST discovery Fast DDS's participants after the first 32 on a
        # host do not discover one another (benchmarks/discovery_limit.py), and a controller must see its vehicles.
        if a.controllers_after > 0.0:
            start_vehicles()
            rec.spin(a.controllers_after)   # the vehicles' paths are latched by then; their simulators wait
            start_controllers()
        else:
            start_controllers()
            start_vehicles()
        deadline = time.monotonic() + a.startup_timeout
        waiting = [v[0] for v in vehicles]
        while waiting and time.monotonic() < deadline:   # each odom: its target's, its NDO's, the recorder's
            rec.spin(0.1)
            waiting = [ns for ns in waiting if rec.odom_subscribers(ns) < 3]
            dead = [(t, p.returncode) for t, p, _ in procs if p.poll() is not None]
            if dead:
                aborted = f"exited before the stacks were up: {dead}"
                break
        if waiting and not aborted:
            aborted = f"vehicles not up after {a.startup_timeout:.0f} s: {waiting}"
        t_stacks = time.monotonic() - t_start
        pg = [pid for g in groups.values() for pid in g]
        first_pose, done_at = {}, {}
        deadline = time.monotonic() + a.startup_timeout + a.seconds + 10.0
        last_sample = 0.0
        while not aborted and time.monotonic() < deadline:
            rec.spin(0.05)
            now = time.monotonic()
            if now - last_sample >= 1.0:
                samples.append((time.time_ns(), dict(group_cpu(pg), recorder=time.process_time())))
                last_sample = now
            for ns, _, _ in vehicles:
                if ns not in first_pose and rec.odom[ns]:
                    first_pose[ns] = now
                if ns in done_at:
                    continue
                if ns in rec.complete:
                    done_at[ns] = now
                elif ns in first_pose and (now - first_pose[ns] > a.seconds + 2.0
                                           or (rec.odom[ns] and time.time_ns() - rec.odom[ns][-1][0] > 3e9)):
                    done_at[ns] = now   # out of time, or the simulator stopped (its duration)
            if len(done_at) == len(vehicles) and now - max(done_at.values()) > 0.5:
                break
            dead = [(t, p.returncode) for t, p, _ in procs if p.poll() is not None]
            if dead:
                aborted = f"exited during the flight: {dead}"
        else:
            if not aborted:
                aborted = "out of time before every vehicle finished"
        samples.append((time.time_ns(), dict(group_cpu(pg), recorder=time.process_time())))
        wall = time.monotonic() - t_start
    finally:
        codes = stop_all(procs)
        rec.close()
    return digest(setup, rec, vehicles, controllers, names, groups, samples, codes, aborted, wall, t_stacks, label)


def digest(setup, rec, vehicles, controllers, names, groups, samples, codes, aborted, wall, t_stacks, label):
    """The row of a flight from what the recorder kept."""
    a = setup.a
    rows = []
    fleet_of = {v: (tag, nm) for (tag, _, _, vn), nm in zip(controllers, names) for v in (vn or [])}
    single = [nm for (_, _, _, vn), nm in zip(controllers, names) if vn is None]
    for ns, j, dy in vehicles:
        poses, cmds = rec.poses(ns), rec.commands(ns)
        if a.trace and a.out:
            setup.traces[f"{label}/{ns.strip('/')}/poses"] = poses
            setup.traces[f"{label}/{ns.strip('/')}/commands"] = cmds
        r = {"vehicle": ns.strip("/"), "start": j, **{k: v for k, v in setup.start(j).items()
                                                     if k in ("offset_m", "heading_offset_deg")}, "dy": dy}
        r.update(score(setup, poses, dy))
        r["completed"] = ns in rec.complete
        if len(poses):
            t0 = poses[0, 0]
            r["first_pose_wall_ns"] = int(poses[0, 4])
            end_ns = t0 + 1e9 * r["t_complete_wall"] if r["t_complete_wall"] is not None else poses[-1, 0]
            flight = cmds[(cmds[:, 0] >= t0) & (cmds[:, 0] <= end_ns)] if len(cmds) else cmds
            r["commands"] = int(len(flight))
            # unguided: the simulator's record, from the first pose to the first that flies a command (a recorder
            # whose subscription matches the controller's publisher late misses its first commands)
            turning = np.flatnonzero(np.abs(poses[:, 5]) > 1e-9)
            r["unguided_s"] = float((poses[turning[0], 0] - t0) / 1e9) if turning.size else None
            # (None where the first command came before this process's first pose: its odometry subscription
            # matched the simulator's publisher after the flight had begun)
            rx = float((cmds[0, 2] - poses[0, 4]) / 1e9) if len(cmds) else None
            r["first_command_rx_s"] = rx if rx is not None and rx >= 0.0 else None
            lat = list((flight[:, 2] - flight[:, 0]) / 1e6) if len(flight) else []
            r["latency_ms"] = {"p50": rank(lat, 50), "p99": rank(lat, 99), "max": max(lat) if lat else None}
            r["complete_wall_ns"] = rec.complete.get(ns)
        vname = ns.strip("/")
        node = fleet_of.get(vname, (None, single[0] if single else None))[1]
        until = rec.complete.get(ns)
        st = status_before(rec.diags, node, None if until is None else until + int(0.2e9))
        prefix = f"{vname}." if vname in fleet_of else ""
        if st:
            last = st[-1][4]
            r["node"] = node
            r["node_latency_ms"] = {q: fv(last, f"{prefix}latency_{q}_ms") for q in ("p50", "p95", "p99", "max")}
            r["node_poses_dropped"] = fv(last, f"{prefix}poses_dropped")
            r["node_solves"] = fv(last, f"{prefix}solves")
            fl = in_flight(st, r.get("first_pose_wall_ns"))   # from the vehicle's flight on to its completion
            if prefix:   # a fleet: the statuses that name this vehicle
                mine = [d for d in fl if d[2] > 0 and f"{vname}:" in d[3]]
            else:
                mine = [d for d in fl if d[2] > 0]
            r["level"] = LEVELS.get(max((d[2] for d in mine), default=0))
            r["level_messages"] = sorted({d[3] for d in mine})[:10]
        sim = [d for d in in_flight(rec.sims.get(ns, []), r.get("first_pose_wall_ns"))
               if until is None or d[0] <= until + int(0.2e9)]
        r["simulator_level"] = LEVELS.get(max((d[1] for d in sim), default=0))
        r["simulator_messages"] = sorted({d[2] for d in sim if d[1] > 0})[:10]
        rows.append(r)
    nodes = []
    for (tag, name, ns, vn), nm in zip(controllers, names):
        mine = [r for r in rows if vn is None or r["vehicle"] in vn]
        ends = [r.get("complete_wall_ns") for r in mine]
        until = max(ends) + int(0.2e9) if ends and all(e is not None for e in ends) else None
        st = status_before(rec.diags, nm, until)
        n = {"node": nm, "vehicles": len(mine), "statuses": len(st)}
        if st:
            v = st[-1][4]
            n.update({"ticks": fv(v, "ticks"), "deadline_misses": fv(v, "deadline_misses"),
                      "deadline_misses_after_1s": fv(v, "deadline_misses_after_1s"),
                      "late_commands": fv(v, "late_commands"), "device": v.get("device"),
                      "backend": v.get("backend"), "first_miss_at": v.get("first_miss_at")})
            n["tick_solve_ms"] = {q: fv(v, f"tick_solve_time_{q}_ms") for q in ("p50", "p95", "p99", "max")}
            n["tick_split_ms"] = {k: {q: fv(v, f"tick_{k}_time_{q}_ms") for q in ("p50", "p99")} for k in SPLIT}
            if vn is None:
                n["solve_ms"] = {q: fv(v, f"solve_time_{q}_ms") for q in ("p50", "p95", "p99")}
                n["deadline_misses"] = fv(v, "deadline_misses")
                n["ticks"] = fv(v, "solves")
            fl = in_flight(st, min(present(r.get("first_pose_wall_ns") for r in mine), default=None))
            n["level"] = LEVELS.get(max((d[2] for d in fl), default=0))   # over the flight of its vehicles
            n["messages"] = sorted({d[3] for d in fl if d[2] > 0})[:20]
        nodes.append(n)
    cpu = {}
    starts = [r["first_pose_wall_ns"] for r in rows if r.get("first_pose_wall_ns")]
    if starts and len(samples) >= 2:
        s0 = next((s for s in samples if s[0] >= min(starts)), samples[-2])
        s1 = samples[-1]
        span = (s1[0] - s0[0]) / 1e9
        if span > 0.5:
            for key, pids in groups.items():
                cpu[f"{key[0]}:{key[1]}"] = sum(s1[1].get(p, 0.0) - s0[1].get(p, 0.0) for p in pids) / span
            cpu["recorder"] = (s1[1]["recorder"] - s0[1]["recorder"]) / span   # this process
            cpu["span_s"] = span
    stacks = [v for k, v in cpu.items() if k.startswith("stack:")]
    ctrls = [v for k, v in cpu.items() if k.startswith("controller:")]
    bad = {k: c for k, c in codes.items() if c != 0}
    return {"label": label, "vehicles": rows, "nodes": nodes, "cpu_cores": cpu,
            "cpu_per_stack_median": median(stacks), "cpu_per_controller_median": median(ctrls),
            "cpu_stacks_total": sum(stacks) if stacks else None, "cpu_controllers_total": sum(ctrls) if ctrls else None,
            "exit_codes": codes, "nonzero_exits": bad, "aborted": aborted, "wall_s": wall, "stacks_up_s": t_stacks,
            "stack": a.stack, "sizes": setup.sizes, "device": a.device}


# --------------------------------------------------------------------------- rows
def fleet_row(setup: Setup, n: int, p: int) -> dict:
    a = setup.a
    vehicles = [(f"/uav{k + 1}", k % a.starts, a.spacing * k) for k in range(n)]
    sizes = [n // p + (i < n % p) for i in range(p)]
    controllers, first = [], 0
    for i, m in enumerate(sizes):
        name = "mppi_controller" if p == 1 else f"mppi_controller_{i}"
        controllers.append((f"fleet{i}", name, "/", [f"uav{k + 1}" for k in range(first, first + m)]))
        first += m
    r = fly(setup, vehicles, controllers, f"v{n}_p{p}")
    r.update({"kind": "fleet", "n_vehicles": n, "n_nodes": p})
    return r


def single_rows(setup: Setup) -> list:
    out = []
    for rep in range(setup.a.single_repeats):
        for j in range(setup.a.starts):
            r = fly(setup, [(f"/single{j}", j, 0.0)], [("single", "mppi_controller", f"/single{j}", None)],
                    f"single{j}_r{rep}")
            r.update({"kind": "single", "start": j, "repeat": rep})
            out.append(r)
    return out


def compare(row: dict, refs: dict) -> None:
    """Each vehicle's ratio to the single reference of its start and whether it is within the goal."""
    for v in row["vehicles"]:
        ref = refs.get(v["start"])
        e = v.get("max_tracking_error")
        v["single_reference"] = ref
        v["ratio_to_single"] = e / ref if e is not None and ref else None
        v["within_10pct"] = bool(v["ratio_to_single"] is not None and v["ratio_to_single"] <= GOAL)


def fmt(x, f="{:.2f}"):
    return "-" if x is None else f.format(x)


def print_fleet(r: dict, singles: bool) -> None:
    vs = r["vehicles"]
    mte = [v.get("max_tracking_error") for v in vs]
    xte = [v.get("xte_max") for v in vs]
    tc = [v.get("t_complete") for v in vs]
    ratios = [v.get("ratio_to_single") for v in vs]
    p50 = median([(v.get("node_latency_ms") or {}).get("p50") for v in vs])
    p99 = max([x for x in ((v.get("node_latency_ms") or {}).get("p99") for v in vs) if x is not None], default=None)
    miss = sum(n.get("deadline_misses") or 0 for n in r["nodes"])
    ticks = sum(n.get("ticks") or 0 for n in r["nodes"])
    solve = max([x for x in ((n.get("tick_solve_ms") or {}).get("p95") for n in r["nodes"]) if x is not None],
                default=None)
    levels = ",".join(sorted({v.get("level") or "-" for v in vs}))
    line = (f"| {r['n_vehicles']} | {r['n_nodes']} | {sum(bool(v['completed']) for v in vs)}/{len(vs)} | "
            f"{fmt(median(tc))} | {fmt(min(present(mte), default=None))} / {fmt(median(mte))} / "
            f"{fmt(max(present(mte), default=None))} | {fmt(max(present(xte), default=None))} | ")
    if singles:
        line += (f"{fmt(max(present(ratios), default=None), '{:.3f}')} | "
                 f"{sum(bool(v.get('within_10pct')) for v in vs)}/{len(vs)} | ")
    rate = min(present(v.get("sim_rate_hz") for v in vs), default=None)
    line += (f"{fmt(p50, '{:.1f}')} / {fmt(p99, '{:.1f}')} | {fmt(solve)} | {miss:.0f}/{ticks:.0f} | {levels} | "
             f"{fmt(rate, '{:.0f}')} | "
             f"{fmt(r['cpu_per_stack_median'])} / {fmt(r['cpu_per_controller_median'])} |")
    print(line, flush=True)
    parts = []   # where a batch's time goes: each part's p50 / p99, the median over the fleet nodes
    for k in SPLIT:
        q = [median([((n.get("tick_split_ms") or {}).get(k) or {}).get(x) for n in r["nodes"]]) for x in ("p50", "p99")]
        if q[0] is not None:
            parts.append(f"{k} {fmt(q[0])} / {fmt(q[1])}")
    if parts:
        print("  a batch, p50 / p99 [ms] (median of the nodes): " + ", ".join(parts), flush=True)


def fleet_header(singles: bool) -> str:
    head = ("| vehicles | nodes | completed | t complete median [s, sim] | max tracking error min / median / max [m] | "
            "max xte [m] | ")
    if singles:
        head += "worst ratio to single | within 10 % | "
    head += ("node latency p50 / p99 [ms] | tick solve p95 worst [ms] | misses/ticks | vehicle levels | "
             "sim steps/s, slowest | CPU cores per stack / per controller |")
    return head + "\n|" + "|".join(["---"] * (head.count("|") - 1)) + "|"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", default="4", help="comma-separated: fleet sizes")
    ap.add_argument("--nodes", default="1", help="comma-separated: fleet controller processes the vehicles are "
                    "split over")
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"))
    ap.add_argument("--backend", default="", help="the controllers' backend (default: the shipped file's)")
    ap.add_argument("--samples", type=int, default=0, help="K (default: config/mppi_controller.yaml's)")
    ap.add_argument("--horizon", type=int, default=0, help="N (default: the shipped file's)")
    ap.add_argument("--control_dt", type=float, default=0.0, help="[s] (default: the shipped file's)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="another controller parameter")
    ap.add_argument("--seconds", type=float, default=20.0, help="[s] the longest flight (the simulators' duration)")
    ap.add_argument("--starts", type=int, default=4, help="distinct start offsets (vehicle k flies start k %% S)")
    ap.add_argument("--offset", type=float, default=3.0, help="[m] the last start's lateral offset (right)")
    ap.add_argument("--heading", type=float, default=30.0, help="[deg] the last start's heading offset")
    ap.add_argument("--spacing", type=float, default=30.0, help="[m] north between neighbouring vehicles' paths")
    ap.add_argument("--scenario", default="trapezoid_pursuit", help="a shipped scenario: its path, start, wind")
    ap.add_argument("--run", default="", help="the scenario's run whose wind the simulators fly (default: its first)")
    ap.add_argument("--singles", action="store_true", help="also fly a single controller alone on each start")
    ap.add_argument("--single-repeats", type=int, default=1, help="single flights per start (reference: median)")
    ap.add_argument("--stack", choices=("process", "nodes"), default="process",
                    help="a vehicle's simulator, target and NDO: one process, or a process each")
    ap.add_argument("--stack-executor", choices=("single", "events"), default="events",
                    help="--stack process: the executor of a vehicle's nodes (rclpy's single-threaded or events)")
    ap.add_argument("--install", default="", help="a colcon install base to run the nodes from (default: the "
                    "source tree)")
    ap.add_argument("--startup-timeout", type=float, default=180.0, help="[s] for the processes to come up")
    ap.add_argument("--out", default="", help="a folder for fleet_flight.json")
    ap.add_argument("--controllers-after", type=float, default=0.0, metavar="S",
                    help="[s] start the vehicles first and the fleet controllers S s later (default 0: the controllers "
                    "first; with more than 32 processes on a host they must come first, NODES.md)")
    ap.add_argument("--trace", action="store_true", help="also write every vehicle's poses and commands, as "
                    "recorded, to traces.npz in --out (keys <row>/<vehicle>/poses: stamp ns, x, y, yaw, received ns, "
                    "yaw rate; <row>/<vehicle>/commands: stamp ns, lateral acceleration, received ns)")
    ap.add_argument("--vehicle-stack", default="", help=argparse.SUPPRESS)
    ap.add_argument("--stack-config", default="", help=argparse.SUPPRESS)
    ap.add_argument("--stack-params", default="", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.vehicle_stack:
        return vehicle_stack(a.vehicle_stack, a.stack_config, a.stack_params, a.stack_executor)
    if a.starts < 1:
        ap.error("--starts: at least 1")
    if a.install:
        sys.path.insert(0, os.path.join(REPO, "test"))
    setup = Setup(a)
    print(f"fleet_flight: logs and params files in {setup.tmp}", flush=True)
    print(f"  scenario {setup.scn.name}, {a.starts} start(s), sizes {setup.sizes}, device {a.device}, "
          f"stack {a.stack}" + (f" ({a.stack_executor} executor)" if a.stack == "process" else "")
          + f", {os.cpu_count()} cores", flush=True)
    t0 = time.monotonic()
    load0 = os.getloadavg()
    singles, refs = [], {}
    if a.singles:
        singles = single_rows(setup)
        for j in range(a.starts):
            refs[j] = median([s["vehicles"][0].get("max_tracking_error") for s in singles if s["start"] == j])
        print("\n| start | offset [m] | heading [deg] | repeat | completed | t complete [s, sim] | max tracking "
              "error [m] | max xte [m] | unguided [s] | node latency p50 / p99 [ms] | solve p95 [ms] | misses/solves | "
              "level | sim steps/s | CPU stack / controller |\n|" + "|".join(["---"] * 15) + "|")
        for s in singles:
            v, n = s["vehicles"][0], s["nodes"][0]
            lat = v.get("node_latency_ms") or {}
            print(f"| {s['start']} | {v['offset_m']:.1f} | {v['heading_offset_deg']:+.0f} | {s['repeat']} | "
                  f"{v['completed']} | {fmt(v.get('t_complete'))} | {fmt(v.get('max_tracking_error'))} | "
                  f"{fmt(v.get('xte_max'))} | {fmt(v.get('unguided_s'))} | {fmt(lat.get('p50'), '{:.1f}')} / "
                  f"{fmt(lat.get('p99'), '{:.1f}')} | {fmt((n.get('solve_ms') or {}).get('p95'))} | "
                  f"{fmt(n.get('deadline_misses'), '{:.0f}')}/{fmt(n.get('ticks'), '{:.0f}')} | {v.get('level')} | "
                  f"{fmt(v.get('sim_rate_hz'), '{:.0f}')} | "
                  f"{fmt(s['cpu_per_stack_median'])} / {fmt(s['cpu_per_controller_median'])} |"
                  + (f" aborted: {s['aborted']}" if s["aborted"] else "")
                  + (f" exits: {s['nonzero_exits']}" if s["nonzero_exits"] else ""), flush=True)
        print("references (median max tracking error per start): "
              + ", ".join(f"{j}: {fmt(refs[j])} m" for j in refs), flush=True)
    rows = []
    pairs = [(int(v), int(k)) for v in a.vehicles.split(",") for k in a.nodes.split(",")]
    for n, p in pairs:
        if p > n:
            print(f"({n} vehicles on {p} nodes: skipped)")
            continue
        r = fleet_row(setup, n, p)
        if a.singles:
            compare(r, refs)
        rows.append(r)
        print(f"\n{n} vehicles on {p} node(s): wall {r['wall_s']:.0f} s (stacks up after {r['stacks_up_s']:.1f} s)"
              + (f"; aborted: {r['aborted']}" if r["aborted"] else "")
              + (f"; non-zero exits: {r['nonzero_exits']}" if r["nonzero_exits"] else ""), flush=True)
        print("| vehicle | start | completed | t complete [s, sim] | max tracking error [m] | max xte [m] | "
              + ("ratio | " if a.singles else "") + "unguided [s] | latency p50 / p99 [ms] (node) | level | "
              "sim steps/s |")
        for v in r["vehicles"]:
            lat = v.get("node_latency_ms") or {}
            print(f"| {v['vehicle']} | {v['start']} | {v['completed']} | {fmt(v.get('t_complete'))} | "
                  f"{fmt(v.get('max_tracking_error'))} | {fmt(v.get('xte_max'))} | "
                  + (f"{fmt(v.get('ratio_to_single'), '{:.3f}')} | " if a.singles else "")
                  + f"{fmt(v.get('unguided_s'))} | {fmt(lat.get('p50'), '{:.1f}')} / {fmt(lat.get('p99'), '{:.1f}')}"
                  f" | {v.get('level')} | {fmt(v.get('sim_rate_hz'), '{:.0f}')} |")
        for nd in r["nodes"]:
            ts = nd.get("tick_solve_ms") or {}
            print(f"  {nd['node']}: {nd['vehicles']} vehicles, {fmt(nd.get('ticks'), '{:.0f}')} ticks, tick solve "
                  f"p50/p95/p99/max {fmt(ts.get('p50'))}/{fmt(ts.get('p95'))}/{fmt(ts.get('p99'))}/"
                  f"{fmt(ts.get('max'))} ms, {fmt(nd.get('deadline_misses'), '{:.0f}')} misses "
                  f"({fmt(nd.get('deadline_misses_after_1s'), '{:.0f}')} after the first second), "
                  f"{fmt(nd.get('late_commands'), '{:.0f}')} late, level {nd.get('level')}"
                  + (f" ({'; '.join(nd['messages'][:3])})" if nd.get("messages") else ""), flush=True)
    load1 = os.getloadavg()
    if rows:
        print(f"\nscenario {setup.scn.name}, sizes {setup.sizes}, device {a.device}, stack {a.stack}; "
              f"load {load0[0]:.1f} before, {load1[0]:.1f} after; total {time.monotonic() - t0:.0f} s\n")
        print(fleet_header(a.singles))
        for r in rows:
            print_fleet(r, a.singles)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "fleet_flight.json"), "w", encoding="utf-8") as fh:
            json.dump({"date": time.strftime("%Y-%m-%d"), "cores": os.cpu_count(), "argv": sys.argv[1:],
                       "scenario": setup.scn.name, "sizes": setup.sizes, "controller": setup.controller,
                       "stack": a.stack, "stack_executor": a.stack_executor,
                       "starts": [setup.start(j) for j in range(a.starts)],
                       "references": refs, "load": [load0[0], load1[0]], "logs": setup.tmp,
                       "singles": singles, "rows": rows}, fh, indent=1, default=str)
        if a.trace:
            np.savez_compressed(os.path.join(a.out, "traces.npz"), **setup.traces)
    failed = any(r["aborted"] or r["nonzero_exits"] for r in rows + singles)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
