"""Helpers for the ROS tests: an isolated rclpy context spun from the test thread, a probe
node that records what it hears, and colcon / subprocess utilities.

Every helper keeps discovery on this host and uses one random domain per test session
(also set by test/conftest.py; repeated here so the modules run on their own).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
import warnings

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randrange(0, 102)))
warnings.filterwarnings("ignore", category=DeprecationWarning, module="lark")

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.dirname(os.path.dirname(sys.executable))
PACKAGE = "mppi_guidance_ros"
EXECUTABLES = ("uav_simulator", "ndo_estimator", "virtual_target", "mppi_controller", "pursuit_guidance")


# mppi_controller flies the shipped controller (cost.type robust) by default; node tests about messages, time and
# parameters fly the paper's pursuit study instead (eq. 12 at lambda 1000, R 0.01, no cost-to-go grid worker)
PAPER_MPPI = {"cost.type": "pursuit", "lambda": 1000.0, "control_weight": 0.01, "saturated_samples": False,
              "saturated_prefixes": 0, "rewarm_wind": 0.0, "plan_margin": 0.0}


def params(**kw) -> list[Parameter]:
    """``parameter_overrides`` from keyword arguments (``__`` in a name becomes ``.``)."""
    return [Parameter(k.replace("__", "."), value=v) for k, v in kw.items()]


class RosHarness:
    """A fresh ``rclpy.Context`` with a SingleThreadedExecutor spun from the test thread.

    ``h.add(NodeClass, **kwargs)`` creates a node in the context (namespace ``h.ns``),
    ``h.probe`` is a plain node for test publishers/subscriptions, ``h.spin_until(pred)``
    spins until the predicate holds (or fails the test after ``timeout``).
    """

    _n = 0

    def __init__(self, ns: str | None = None):
        RosHarness._n += 1
        self.ns = ns or f"/t{os.getpid()}_{RosHarness._n}"
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []
        self.probe = self.add(Node, node_name="probe")

    def add(self, cls, **kwargs):
        kwargs.setdefault("context", self.context)
        kwargs.setdefault("namespace", self.ns)
        node = cls(**kwargs)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node):
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def spin_until(self, pred, timeout: float = 5.0, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.005)

    def listen(self, msg_type, topic: str, qos=10) -> list:
        """Subscribe the probe to ``topic``; returns the list the messages land in."""
        got = []
        self.probe.create_subscription(msg_type, topic, got.append, qos)
        return got

    def close(self) -> None:
        self.executor.shutdown()
        for n in self.nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- processes
def ros_env(extra_prefixes=()) -> dict:
    """Environment for a ROS subprocess: this venv first on PATH and in AMENT_PREFIX_PATH."""
    env = dict(os.environ)
    prefixes = list(extra_prefixes) + [VENV] + [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
                                                 if p and p != VENV]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    env["PATH"] = os.path.join(VENV, "bin") + os.pathsep + env.get("PATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    env.pop("PYTHONPATH", None)  # the installed package must be found through the install tree
    return env


def start(cmd, env, log_path):
    """Start a process in its own session (so it can be stopped by process group)."""
    log = open(log_path, "wb")
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True), log


def stop(proc, sig=signal.SIGINT, timeout: float = 10.0) -> int:
    """Signal the process group, wait, escalate to SIGKILL; returns the exit code."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            kill_with_stacks(proc)
    return proc.returncode


def kill_with_stacks(proc) -> int:
    """SIGKILL a process that did not stop, after SIGUSR1 (``run_node``'s faulthandler prints every
    thread's Python stack into its log: where it was stuck); returns the exit code."""
    if proc.poll() is None:
        try:
            os.kill(proc.pid, signal.SIGUSR1)
            time.sleep(1.0)
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(5)
    return proc.returncode


_BUILDS: dict = {}  # symlink flag -> install base built in this test run


def colcon_build(tmp, symlink: bool = False, reuse: bool = True) -> str:
    """``colcon build`` this package (the venv's colcon) into ``tmp``; returns the install base.

    With ``reuse`` a build of the same layout made earlier in this test run (by any test
    module) is returned instead of building again."""
    if reuse and symlink in _BUILDS and os.path.isdir(_BUILDS[symlink]):
        return _BUILDS[symlink]
    install = _colcon_build(tmp, symlink)
    _BUILDS[symlink] = install
    return install


def _colcon_build(tmp, symlink: bool) -> str:
    build, install = os.path.join(tmp, "build"), os.path.join(tmp, "install")
    cmd = [os.path.join(VENV, "bin", "colcon"), "--log-base", os.path.join(tmp, "log"), "build",
           "--build-base", build, "--install-base", install, "--base-paths", REPO]
    if symlink:
        cmd.append("--symlink-install")
    env = ros_env()
    res = subprocess.run(cmd, env=env, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=600)
    if res.returncode != 0:
        raise AssertionError(f"colcon build failed ({res.returncode}):\n{res.stdout.decode(errors='replace')[-4000:]}")
    return install


def sourced_env(install: str) -> dict:
    """The environment after ``source <install>/setup.bash`` with the venv in AMENT_PREFIX_PATH
    (what a user's terminal has before ``ros2 run``)."""
    base = ros_env()
    out = subprocess.run(["bash", "-c", f'source "{install}/setup.bash" && env -0'], env=base,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)
    if out.returncode != 0:
        raise AssertionError(f"sourcing {install}/setup.bash failed: {out.stderr.decode(errors='replace')}")
    env = dict(item.split("=", 1) for item in out.stdout.decode().split("\0") if "=" in item)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    return env


def ros2_run_path(install: str, executable: str, package: str = PACKAGE) -> str:
    """Resolve an executable the way ``ros2 run`` does: the package's prefix from the ament
    index (first prefix in AMENT_PREFIX_PATH that has the package's marker) + lib/<package>/."""
    prefixes = sourced_env(install)["AMENT_PREFIX_PATH"].split(os.pathsep)
    for prefix in prefixes:
        marker = os.path.join(prefix, "share", "ament_index", "resource_index", "packages", package)
        if os.path.isfile(marker):
            path = os.path.join(prefix, "lib", package, executable)
            if not (os.path.isfile(path) and os.access(path, os.X_OK)):
                raise AssertionError(f"{package} is indexed at {prefix} but {path} is not an executable file")
            return path
    raise AssertionError(f"package {package!r} not found in the ament index ({prefixes})")


# --------------------------------------------------------------------------- messages (reliability tests)
def wait_for_the_guidance_graph(h, ns: str, check_alive) -> None:
    """Before starting the simulator of a multi-process flight: wait until the controller and the
    NDO publish (so a recorder outside the lockstep handshake sees them) and odom has its 4
    subscribers; ``check_alive()`` raises when a started process died."""
    seen = {}

    def ready():
        check_alive()
        g = h.probe
        seen.update({"cmd/lateral_accel publishers": g.count_publishers(f"{ns}/cmd/lateral_accel"),
                     "wind/estimate publishers": g.count_publishers(f"{ns}/wind/estimate"),
                     "odom subscribers": g.count_subscribers(f"{ns}/odom")})
        return (seen["cmd/lateral_accel publishers"] >= 1 and seen["wind/estimate publishers"] >= 1
                and seen["odom subscribers"] >= 4)

    # Three Python processes importing NumPy, Numba and rclpy on a loaded 2-core runner can
    # take well over 30 s to appear in the graph; the wait ends as soon as they do.
    try:
        h.spin_until(ready, timeout=120.0, what="the graph of the three processes")
    except AssertionError as exc:
        raise AssertionError(f"{exc}: last seen {seen} (needed 1, 1 and 4)") from None


def make_odom(ns: int, x: float, y: float, yaw: float, frame: str = "map"):
    """A valid ``nav_msgs/Odometry`` in ``map`` stamped ``ns`` (unit yaw quaternion)."""
    from nav_msgs.msg import Odometry  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conversions import set_stamp, yaw_to_quaternion  # noqa: PLC0415

    m = Odometry()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = frame
    m.child_frame_id = "base_link"
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = yaw_to_quaternion(yaw)
    m.twist.twist.linear.x = 10.0
    return m


def make_point(ns: int, x: float, y: float, frame: str = "map"):
    from geometry_msgs.msg import PointStamped  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conversions import set_stamp  # noqa: PLC0415

    m = PointStamped()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = frame
    m.point.x, m.point.y = x, y
    return m


def make_vector(ns: int, x: float, y: float, frame: str = "map"):
    from geometry_msgs.msg import Vector3Stamped  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conversions import set_stamp  # noqa: PLC0415

    m = Vector3Stamped()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = frame
    m.vector.x, m.vector.y = x, y
    return m


def make_accel(ns: int, a: float, frame: str = "base_link"):
    from geometry_msgs.msg import AccelStamped  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conversions import set_stamp  # noqa: PLC0415

    m = AccelStamped()
    set_stamp(m.header.stamp, ns)
    m.header.frame_id = frame
    m.accel.linear.y = a
    return m


def make_path(points, frame: str = "map"):
    """A ``nav_msgs/Path`` through ``points`` (any points: also invalid ones, for the tests)."""
    from geometry_msgs.msg import PoseStamped  # noqa: PLC0415
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

    msg = PathMsg()
    msg.header.frame_id = frame
    for x, y in points:
        ps = PoseStamped()
        ps.header.frame_id = frame
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation.w = 1.0
        msg.poses.append(ps)
    return msg


def diag_status(arrays: list, node_name: str):
    """The newest ``DiagnosticStatus`` of ``node_name`` in the received ``DiagnosticArray`` list, or ``None``."""
    for arr in reversed(arrays):
        for st in arr.status:
            if st.name.endswith("/" + node_name) or st.name == node_name:
                return st
    return None


def diag_values(status) -> dict:
    """Key -> value of a status ({} for ``None``: nothing received yet)."""
    return {} if status is None else {kv.key: kv.value for kv in status.values}


def diag_message(status) -> str:
    return "" if status is None else status.message


def diag_level(status) -> int:
    """0 OK, 1 WARN, 2 ERROR, 3 STALE; -1 for ``None`` (nothing received yet)."""
    if status is None:
        return -1
    lv = status.level
    return lv[0] if isinstance(lv, (bytes, bytearray)) else int(lv)


class ControllerRig:
    """A controller node (``cls``: pursuit or MPPI) with publishers for its inputs, its command
    and /diagnostics recorded; for MPPI a path (the line to (50, 50)) is delivered first."""

    def __init__(self, h, cls, overrides):
        from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
        from geometry_msgs.msg import AccelStamped, PointStamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415
        from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

        from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: PLC0415

        self.node = node = h.add(cls, parameter_overrides=overrides)
        self.cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        self.diags = h.listen(DiagnosticArray, "/diagnostics")
        self.po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        self.pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
        self.pp = h.probe.create_publisher(PathMsg, "path", LATCHED_QOS)
        h.spin_until(lambda: self.po.get_subscription_count() and self.pt.get_subscription_count()
                     and node.diag_pub.get_subscription_count(), what="graph")
        if hasattr(node, "mppi"):
            self.pp.publish(make_path([(0.0, 0.0), (50.0, 50.0)]))
            h.spin_until(lambda: node.mppi is not None, what="path")
