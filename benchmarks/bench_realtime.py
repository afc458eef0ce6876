"""Real time, as a user runs it: every node its own process from a colcon install, the shipped
params files, the simulator in ``mode:=realtime`` with ``use_sim_time:=false`` (stamps from the
node clock), the paper's trapezoid flown once per configuration; and the same configuration in
lockstep (the simulator's step handshake, sim time) for the reference cost.

    .venv/bin/python benchmarks/bench_realtime.py [--install DIR] [--json OUT.json]

Configurations: ``shipped`` (config/mppi_controller.yaml as shipped), ``fast`` (the fast preset:
samples 1024, horizon 20, control_dt 0.05, lambda x 0.2), ``adapt`` (shipped, deadline_policy
adapt). Per run: MPPI solves per second (the controller's ``solves`` in its /diagnostics over the
flight; held commands between control ticks not counted), pose-to-command latency (receipt of the command here minus its pose's stamp: one hop
more than the controller's own figure; all processes share this machine's clock), the
controller's solve time and deadline misses (its /diagnostics), when its /diagnostics first
left OK after the first miss, completion time, cross-track error and the scenario's cost sum
(the core Recorder on the recorded poses and applied commands, as the engines score).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(REPO, "test"))  # the suite's colcon / process helpers

from ros_fixtures import PACKAGE, colcon_build, ros2_run_path, sourced_env, start, stop  # noqa: E402

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
import yaml  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import AccelStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from mppi_guidance_ros.core import load_scenario  # noqa: E402
from mppi_guidance_ros.core.path import VirtualTarget  # noqa: E402
from mppi_guidance_ros.core.runner import Recorder  # noqa: E402
from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, RECORD_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import quaternion_to_yaw, stamp_ns  # noqa: E402

NODES = ("virtual_target", "ndo_estimator", "mppi_controller", "uav_simulator")
FAST = {"samples": 1024, "horizon": 20, "control_dt": 0.05, "lambda": None}   # lambda: shipped x 0.2
CONFIGS = {
    "shipped": {},
    "fast": FAST,
    "adapt": {"deadline_policy": "adapt"},
    # variants, for comparisons in the same run (--configs)
    "shipped_nocomp": {"latency_compensation": False},
    "adapt_nocomp": {"deadline_policy": "adapt", "latency_compensation": False},
    "shipped_noctg": {"cost.cost_to_go": 0.0},   # the shipped file without the cost-to-go term
    "shipped_nopolicy": {"cost.cost_to_go_stall_policy": 0.0},   # ... without the grid's stall policy
    "fast_nopolicy": {**FAST, "cost.cost_to_go_stall_policy": 0.0},
    "fast_nomargin": {**FAST, "plan_margin": 0.0},   # ... without the plan's margin past a_max
    "shipped_nomargin": {"plan_margin": 0.0},
    "adapt_nomargin": {"deadline_policy": "adapt", "plan_margin": 0.0},
    "fast_sub1": {**FAST, "cost.cost_to_go_peak_substeps": 1},   # ... the rollouts' peak at their samples alone
    "shipped_sub1": {"cost.cost_to_go_peak_substeps": 1},
    "fast_r2": {**FAST, "control_weight": 0.01},   # ... with R = 0.01, the pursuit studies' (the shipped file: 1e-4)
    "shipped_r2": {"control_weight": 0.01},
    # a vehicle with roll dynamics (--vehicle realistic): the rollouts fly its roll model, the plan smoothed
    "fast_vehicle": {**FAST, "roll_time_constant": 0.5, "roll_rate_max_deg": 60.0, "savgol_window": 9},
    "shipped_vehicle": {"roll_time_constant": 0.5, "roll_rate_max_deg": 60.0, "savgol_window": 9},
}


SIM_EXTRA = {}   # simulator parameters from the command line (--wind, --duration)
TARGET_EXTRA = {}  # virtual_target parameters (benchmarks/rogue_stamps.py: the path)
ROGUE = None     # callable(probe, seconds since the first pose): extra odometry from another source


def shipped(node: str) -> dict:
    with open(os.path.join(REPO, "config", f"{node}.yaml")) as f:
        return next(iter(yaml.safe_load(f).values()))["ros__parameters"]


class Probe(Node):
    """Records one run: poses, commands (with receipt time), the controller's diagnostics."""

    def __init__(self, ns: str, context):
        super().__init__("bench_probe", namespace=ns, context=context,
                         parameter_overrides=[Parameter("use_sim_time", value=False)])
        self.poses, self.cmds, self.diags, self.winds = [], [], [], []
        self.complete_wall = None
        self.resets = {}                 # node name -> its count.time_base_reset (from /diagnostics)
        self.rogue_pub = self.create_publisher(Odometry, "odom", RECORD_QOS) if ROGUE is not None else None
        self.create_subscription(Odometry, "odom", self._odom, RECORD_QOS)
        self.create_subscription(AccelStamped, "cmd/lateral_accel", self._cmd, RECORD_QOS)
        self.create_subscription(DiagnosticArray, f"{ns}/diagnostics", self._diag, 100)
        self.create_subscription(Bool, "guidance/complete", self._complete, LATCHED_QOS)
        self.create_subscription(Vector3Stamped, "wind/estimate", self._wind, RECORD_QOS)

    def _wind(self, m):
        self.winds.append((stamp_ns(m.header.stamp), m.vector.x, m.vector.y, time.time_ns()))

    def _odom(self, m):
        if m.child_frame_id == "rogue":
            return  # the rogue source's (benchmarks/rogue_stamps.py)
        if self.poses and stamp_ns(m.header.stamp) <= self.poses[-1][0]:
            return  # a republished state (lockstep, waiting for the first command)
        q = m.pose.pose.orientation
        self.poses.append((stamp_ns(m.header.stamp), m.pose.pose.position.x, m.pose.pose.position.y,
                           quaternion_to_yaw(q.x, q.y, q.z, q.w), m.twist.twist.angular.z, time.time_ns()))

    def _cmd(self, m):
        self.cmds.append((stamp_ns(m.header.stamp), m.accel.linear.y, time.time_ns()))

    def _diag(self, arr):
        for st in arr.status:
            for kv in st.values:
                if kv.key == "count.time_base_reset":
                    self.resets[st.name.rsplit("/", 1)[-1]] = int(kv.value)
            if st.name.endswith("mppi_controller"):
                self.diags.append((time.time_ns(), st.level[0] if isinstance(st.level, bytes) else int(st.level),
                                   st.message, {kv.key: kv.value for kv in st.values}))

    def _complete(self, m):
        if m.data and self.complete_wall is None:
            self.complete_wall = time.time_ns()


TRACE_DIR = None  # --trace: where each run's poses, commands and diagnostics go (.npz)


def save_trace(tag: str, probe) -> None:
    """poses (stamp ns, x, y, yaw, yaw rate, receipt ns), commands (stamp ns, accel, receipt ns),
    diagnostics (receipt ns, level), wind estimates (stamp ns, x, y, receipt ns), and the controller's
    diagnostic texts (``<tag>_diagnostics.json``: receipt ns, level, message, key-values)."""
    os.makedirs(TRACE_DIR, exist_ok=True)
    np.savez(os.path.join(TRACE_DIR, f"{tag}.npz"), poses=np.array(probe.poses, dtype=float).reshape(-1, 6),
             cmds=np.array(probe.cmds, dtype=float).reshape(-1, 3),
             diags=np.array([d[:2] for d in probe.diags], dtype=float).reshape(-1, 2),
             winds=np.array(probe.winds, dtype=float).reshape(-1, 4))
    with open(os.path.join(TRACE_DIR, f"{tag}_diagnostics.json"), "w", encoding="utf-8") as fh:
        json.dump([list(d) for d in probe.diags], fh)


def percentiles(xs) -> dict:
    if not xs:
        return {}
    s = sorted(xs)
    n = len(s)

    def r(q):
        return s[min(n - 1, max(0, int(math.ceil(q / 100 * n)) - 1))]

    return {"p50": r(50), "p95": r(95), "p99": r(99), "max": s[-1]}


def score(scn, poses, airspeed: float) -> dict:
    """The engines' scoring on the recorded poses: row k = pose k, the command applied from k to
    k+1 (yaw rate of pose k+1 x V), the target after pose k; the run ends at completion."""
    vt = VirtualTarget(scn.path, scn.look_ahead)
    rec = Recorder(scn.score, scn.path)
    k_end, completed = len(poses) - 1, False
    for k in range(len(poses)):
        _, x, y, yaw, _, _ = poses[k]
        ts = vt.update(x, y)
        if vt.complete(x, y):
            k_end, completed = k, True
            break
        if k + 1 == len(poses):
            break
        accel = max(-scn.a_max, min(scn.a_max, poses[k + 1][4] * airspeed))
        rec.record(k * scn.sim_dt, (x, y, yaw), accel, ts, (0.0, 0.0), (0.0, 0.0))
    res = rec.result("bench", "mppi", completed, k_end * scn.sim_dt if completed else None, 0.0)
    return {"completed": completed, "t_complete": res.time_to_complete, "k_end": k_end, "cost_sum": res.cost_sum,
            "xte_max": res.max_cross_track_error, "xte_mean": res.mean_cross_track_error}


def fly(install: str, env: dict, scn, name: str, over: dict, mode: str, tmp: str, timeout: float,
        run: int = 0) -> dict:
    ns = f"/rtb_{os.getpid()}_{name}_{mode}{run}"
    rt = mode == "realtime"
    x0, y0, yaw0 = scn.initial_state
    sim = {"mode": mode, "use_sim_time": not rt, "publish_clock": not rt, "start_subscribers": 4,
           "start_timeout": 60.0, "stop_on_complete": True, "command_timeout": 2.0,
           "initial.x": float(x0), "initial.y": float(y0), "initial.yaw": float(yaw0), **SIM_EXTRA}
    ctrl = {"use_sim_time": not rt, **over}
    params = {"uav_simulator": sim, "mppi_controller": ctrl, "virtual_target": {"use_sim_time": not rt, **TARGET_EXTRA},
              "ndo_estimator": {"use_sim_time": not rt}}
    pfile = os.path.join(tmp, f"{name}_{mode}.yaml")
    with open(pfile, "w") as f:
        yaml.safe_dump({f"/**/{n}": {"ros__parameters": p} for n, p in params.items()}, f)
    share = os.path.join(install, PACKAGE, "share", PACKAGE, "config")
    procs, logs = {}, []
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    probe = None
    ex = SingleThreadedExecutor(context=ctx)
    try:
        probe = Probe(ns, ctx)
        ex.add_node(probe)
        t_start = time.monotonic()
        for exe in NODES:
            cmd = [ros2_run_path(install, exe), "--ros-args", "--params-file", os.path.join(share, f"{exe}.yaml"),
                   "--params-file", pfile, "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock",
                   "-r", f"/diagnostics:={ns}/diagnostics"]
            p, log = start(cmd, env, os.path.join(tmp, f"{name}_{mode}{run}_{exe}.log"))
            procs[exe], _ = p, logs.append(log)
        deadline = time.monotonic() + timeout
        last_n, last_change = 0, time.monotonic()
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01 if ROGUE is not None else 0.05)
            if ROGUE is not None and probe.poses:
                ROGUE(probe, (time.time_ns() - probe.poses[0][5]) / 1e9)
            for exe, p in procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{exe} exited ({p.returncode}); log {tmp}/{name}_{mode}{run}_{exe}.log")
            if probe.complete_wall is not None and time.time_ns() - probe.complete_wall > 0.3e9:
                break
            if len(probe.poses) != last_n:
                last_n, last_change = len(probe.poses), time.monotonic()
            elif last_n and time.monotonic() - last_change > 5.0:
                break  # the simulator stopped (duration) or stalled
        wall = time.monotonic() - t_start
    finally:
        for p in procs.values():
            stop(p)
        for log in logs:
            log.close()
        ex.shutdown()
        if probe is not None:
            probe.destroy_node()
        rclpy.try_shutdown(context=ctx)
    airspeed = float(shipped("uav_simulator")["airspeed"])
    out = {"config": name, "mode": mode, "run": run, "wall_s": wall, "poses": len(probe.poses),
           "time_base_resets": dict(probe.resets)}
    out.update(score(scn, probe.poses, airspeed))
    if TRACE_DIR:
        save_trace(f"{name}_{mode}{run}", probe)
    if not rt or not probe.poses:
        return out
    end_ns = probe.poses[min(out["k_end"], len(probe.poses) - 1)][0]
    cmds = [c for c in probe.cmds if c[0] <= end_ns and c[0] >= probe.poses[0][0]]
    lat = [(rx - s) / 1e9 for s, _, rx in cmds]
    new = [c for i, c in enumerate(cmds) if i == 0 or c[1] != cmds[i - 1][1]]
    span = (cmds[-1][2] - cmds[0][2]) / 1e9 if len(cmds) > 1 else float("nan")
    out.update({"commands": len(cmds), "new_commands": len(new), "latency_s": percentiles(lat)})
    # solves per second: the controller's own count between its first and last status of the flight
    flight = [d for d in probe.diags if "solves" in d[3] and probe.poses[0][5] <= d[0] <= probe.poses[-1][5]]
    if len(flight) >= 2 and flight[-1][0] > flight[0][0]:
        out["rate_hz"] = (int(flight[-1][3]["solves"]) - int(flight[0][3]["solves"])) / (
            (flight[-1][0] - flight[0][0]) / 1e9)
    diags = [d for d in probe.diags if probe.complete_wall is None or d[0] <= probe.complete_wall + 0.2e9]
    if diags:
        v = diags[-1][3]
        out.update({"solve_ms": {k: float(v[f"solve_time_{k}_ms"]) for k in ("p50", "p95")
                                 if f"solve_time_{k}_ms" in v},
                    "deadline_misses": int(v.get("deadline_misses", 0)), "poses_dropped": int(v.get("poses_dropped", 0)),
                    "samples_active": int(v["samples_active"]) if "samples_active" in v else None,
                    "levels": sorted({d[1] for d in diags}), "last_message": diags[-1][2]})
        first_miss = next((float(d[3]["first_miss_at"]) for d in diags if "first_miss_at" in d[3]), None)
        if first_miss is not None:
            # 0 when the status in effect at the first miss was already WARN/ERROR (the start-up verdict),
            # else the time to the first non-OK status after it
            before = [d for d in diags if d[0] / 1e9 <= first_miss]
            if before and before[-1][1] >= 1:
                out["warn_after_first_miss_s"] = 0.0
            else:
                first_bad = next((d[0] for d in diags if d[1] >= 1 and d[0] / 1e9 > first_miss), None)
                if first_bad is not None:
                    out["warn_after_first_miss_s"] = first_bad / 1e9 - first_miss
    sources = sorted({d[3]["command_source"] for d in diags if "command_source" in d[3]})
    if sources:   # something else than MPPI's plan commanded at times (the cost-to-go's stall policy)
        out["command_sources"] = sources
    ctg = [d[3]["cost_to_go"] for d in diags if "cost_to_go" in d[3]]
    if ctg:
        out["cost_to_go_last"] = ctg[-1]
    notes = [d[3]["real_time_note"] for d in diags if "real_time_note" in d[3]]
    if notes:
        out["note"] = notes[-1]
    return out


def flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def fly_lockstep(scn, name: str, over: dict, timeout: float) -> dict:
    """The same nodes and parameters in lockstep, in this process (one executor: the
    multi-process lockstep pays five processes' wake-ups per step, ~8 ms on 2 cores; the
    trajectory is the same, test/test_colcon.py)."""
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: PLC0415

    ns = f"/rtb_{os.getpid()}_{name}_lockstep"
    x0, y0, yaw0 = scn.initial_state
    extra = {"uav_simulator": {"mode": "lockstep", "publish_clock": True, "start_subscribers": 4,
                               "stop_on_complete": True, "command_timeout": 30.0,
                               "initial.x": float(x0), "initial.y": float(y0), "initial.yaw": float(yaw0),
                               **SIM_EXTRA},
             "mppi_controller": dict(over, mode="lockstep")}
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    nodes = []
    remap = ["--ros-args", "-r", f"/clock:={ns}/clock", "-r", f"/diagnostics:={ns}/diagnostics"]
    try:
        probe = Probe(ns, ctx)
        nodes.append(probe)
        for cls, node in ((VirtualTargetNode, "virtual_target"), (NdoEstimatorNode, "ndo_estimator"),
                          (MppiControllerNode, "mppi_controller"), (UavSimulatorNode, "uav_simulator")):
            p = flat(shipped(node))
            p.update(extra.get(node, {}))
            p["use_sim_time"] = True
            nodes.append(cls(parameter_overrides=[Parameter(k, value=v) for k, v in p.items()], context=ctx,
                             namespace=ns, cli_args=remap, use_global_arguments=False))
        for n in nodes:
            ex.add_node(n)
        t0 = time.monotonic()
        last_n, last_change = 0, t0
        while time.monotonic() - t0 < timeout:
            ex.spin_once(timeout_sec=0.05)
            if probe.complete_wall is not None:
                break
            if len(probe.poses) != last_n:
                last_n, last_change = len(probe.poses), time.monotonic()
            elif last_n and time.monotonic() - last_change > 10.0:
                break
        wall = time.monotonic() - t0
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
    out = {"config": name, "mode": "lockstep", "wall_s": wall, "poses": len(probe.poses)}
    out.update(score(scn, probe.poses, float(shipped("uav_simulator")["airspeed"])))
    if TRACE_DIR:
        save_trace(f"{name}_lockstep", probe)
    return out


def lockstep_twin(name: str) -> str:
    """The configuration whose lockstep run is this one's (adapt and latency compensation act in real time only)."""
    over = {k: v for k, v in CONFIGS[name].items() if k not in ("deadline_policy", "latency_compensation")}
    return next(n for n in CONFIGS if CONFIGS[n] == over)


def controller_overrides(name: str) -> dict:
    over = dict(CONFIGS[name])
    if "lambda" in over:
        over["lambda"] = float(shipped("mppi_controller")["lambda"]) * 0.2
    return over


def table(rows, ref) -> str:
    head = ("| config | mode | completes at [s] | cost sum | vs lockstep | max / mean xte [m] | solves/s | "
            "latency p50 / p95 / p99 / max [ms] | solve p50 / p95 [ms] | misses | K in use | diagnostics |")
    out = [head, "|" + "|".join(["---"] * 12) + "|"]
    for r in rows:
        lk = ref.get(r["config"])
        rel = "" if r["mode"] == "lockstep" or not lk else f"{100 * (r['cost_sum'] / lk['cost_sum'] - 1):+.1f} %"
        done = f"{r['t_complete']:.2f}" if r.get("completed") else "no"
        lat = r.get("latency_s") or {}
        ls = " / ".join(f"{1e3 * lat[k]:.1f}" for k in ("p50", "p95", "p99", "max")) if lat else ""
        sv = r.get("solve_ms") or {}
        ss = " / ".join(f"{sv[k]:.1f}" for k in ("p50", "p95") if k in sv)
        lv = ",".join({0: "OK", 1: "WARN", 2: "ERROR"}.get(x, str(x)) for x in r.get("levels", []))
        if "warn_after_first_miss_s" in r:
            lv += f" (non-OK {r['warn_after_first_miss_s']:.2f} s after the 1st miss)"
        rate = f"{r['rate_hz']:.1f}" if r.get("rate_hz") else ""
        out.append(f"| {r['config']} | {r['mode']} | {done} | {r['cost_sum']:.0f} | {rel} | "
                   f"{r['xte_max']:.2f} / {r['xte_mean']:.2f} | {rate} | {ls} | {ss} | "
                   f"{r.get('deadline_misses', '')} | {r.get('samples_active') or ''} | {lv} |")
    return "\n".join(out)


def median(xs):
    xs = sorted(x for x in xs if x is not None)
    return None if not xs else (xs[len(xs) // 2] if len(xs) % 2 else 0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2]))


def goals(rows, ref) -> str:
    """The real-time goals per configuration, on the medians over the realtime flights."""
    out = ["| config | flights | completed | cost vs lockstep, median (range) | solves/s median (goal) | "
           "p99 latency median [ms] (goal) | non-OK after the 1st miss, worst [s] |", "|" + "|".join(["---"] * 7) + "|"]
    for name in dict.fromkeys(r["config"] for r in rows):
        rt = [r for r in rows if r["config"] == name and r["mode"] == "realtime"]
        lk = ref.get(name)
        if not rt or not lk:
            continue
        rel = [100 * (r["cost_sum"] / lk["cost_sum"] - 1) for r in rt]
        over = controller_overrides(name)
        dt = float(over.get("control_dt", shipped("mppi_controller")["control_dt"]))
        rate = median([r.get("rate_hz") for r in rt])
        p99 = median([1e3 * r["latency_s"]["p99"] for r in rt if r.get("latency_s")])
        warn = [r["warn_after_first_miss_s"] for r in rt if "warn_after_first_miss_s" in r]
        out.append(f"| {name} | {len(rt)} | {sum(bool(r['completed']) for r in rt)} | {median(rel):+.1f} % "
                   f"({min(rel):+.1f} .. {max(rel):+.1f}) | {rate:.1f} (>= {0.95 / dt:.0f}) | "
                   f"{p99:.1f} (<= {2e3 * dt:.0f}) | {max(warn):.2f} |" if rate is not None and p99 is not None and warn
                   else f"| {name} | {len(rt)} | {sum(bool(r['completed']) for r in rt)} | {median(rel):+.1f} % | | | |")
    return "\n".join(out)


def install_base(install: str | None) -> str:
    """``install``, or a symlinked colcon install of this tree, built once and kept between runs."""
    if install is not None:
        return install
    ws = os.path.join(tempfile.gettempdir(), "mppi_bench_realtime_ws")
    install = os.path.join(ws, "install")
    if not os.path.isfile(os.path.join(install, "setup.bash")):
        os.makedirs(ws, exist_ok=True)
        install = colcon_build(ws, symlink=True)
    return install


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--install", help="an existing colcon install base (default: build one, symlinked)")
    ap.add_argument("--configs", default="shipped,fast,adapt", help=f"comma-separated, of {', '.join(CONFIGS)}")
    ap.add_argument("--scenario", default="trapezoid_pursuit")
    ap.add_argument("--timeout", type=float, default=60.0, help="wall seconds per run")
    ap.add_argument("--json")
    ap.add_argument("--trace", help="a folder for each run's poses, commands and diagnostics (.npz)")
    ap.add_argument("--repeat", type=int, default=1, help="realtime flights per configuration (medians)")
    ap.add_argument("--wind", help="a constant wind X,Y [m/s] for the simulator (default: the shipped file's, none)")
    ap.add_argument("--duration", type=float, default=30.0, help="the simulator's duration [s of sim time]")
    ap.add_argument("--vehicle", choices=("ideal", "realistic"), default="ideal",
                    help="the simulator's roll dynamics (core/vehicle.py; realistic: 0.5 s, 60 deg/s)")
    a = ap.parse_args(argv)
    global TRACE_DIR
    TRACE_DIR = a.trace
    SIM_EXTRA["duration"] = a.duration
    if a.wind:
        try:
            wx, wy = (float(v) for v in a.wind.split(","))
        except ValueError:
            ap.error(f"--wind: expected X,Y in m/s, got {a.wind!r}")
        SIM_EXTRA.update({"wind.model": "constant", "wind.x": wx, "wind.y": wy})
    if a.vehicle == "realistic":
        SIM_EXTRA.update({"vehicle.roll_time_constant": 0.5, "vehicle.roll_rate_max_deg": 60.0})
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    t0 = time.monotonic()
    tmp = tempfile.mkdtemp(prefix="bench_realtime_")
    install = install_base(a.install)
    env = sourced_env(install)
    scn = load_scenario(a.scenario)
    assert scn.path is not None
    load0 = os.getloadavg()
    rows, ref = [], {}
    for name in a.configs.split(","):
        over = controller_overrides(name)
        for mode in ("lockstep", "realtime"):
            same = lockstep_twin(name)
            if mode == "lockstep" and same in ref:
                r = dict(ref[same], config=name)  # adapt and the compensation are off in lockstep: that run
            elif mode == "lockstep":
                r = fly_lockstep(scn, name, over, 4 * a.timeout)
            else:
                runs = [fly(install, env, scn, name, over, mode, tmp, a.timeout, i) for i in range(a.repeat)]
                rows.extend(runs[:-1])
                r = runs[-1]
            rows.append(r)
            if mode == "lockstep":
                ref[name] = r
            print(f"  {name:8s} {mode:8s} wall {r['wall_s']:.1f} s, completed {r['completed']}", flush=True)
    load1 = os.getloadavg()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"\n{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}; scenario {a.scenario}; "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after; total {time.monotonic() - t0:.0f} s\n")
    print(table(rows, ref))
    print("\n" + goals(rows, ref))
    for r in rows:
        if r.get("note"):
            print(f"\n{r['config']} ({r['mode']}): {r['note']}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"cpu": cpu, "cores": os.cpu_count(), "load": [load0[0], load1[0]], "scenario": a.scenario,
                       "simulator": SIM_EXTRA, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
