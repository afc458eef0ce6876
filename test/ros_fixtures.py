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
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode


def colcon_build(tmp, symlink: bool = False) -> str:
    """``colcon build`` this package (the venv's colcon) into ``tmp``; returns the install base."""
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
