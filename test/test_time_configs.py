"""Odometry loss in every time configuration (docs/RELIABILITY.md, "Staleness"): ``use_sim_time`` false
or true, ``/clock`` absent, running or stopping. Losing the odometry gives zero commands and ERROR on
/diagnostics within ``odom_timeout`` + 0.1 s, whatever the node clock does: its age is judged on the
node clock while that moves, else on the steady clock. ``use_sim_time`` true with no ``/clock`` while
stamped odometry arrives is reported (WARN, then ERROR), naming the fix.
"""

from __future__ import annotations

import contextlib
import os
import time

import pytest

from ros_fixtures import (PAPER_MPPI, ControllerRig, RosHarness, diag_level, diag_message, diag_status, make_odom,  # noqa: I001
                          make_point, params)

from rosgraph_msgs.msg import Clock  # noqa: E402

from mppi_guidance_ros.nodes.conventions import CLOCK_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp, stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: E402

MS = 1_000_000
TIMEOUT = 0.3  # [s] odom_timeout
FAST_MPPI = dict(**PAPER_MPPI, samples=32, horizon=5, control_dt=0.05, warmup_iterations=1, device="cpu", backend="array",
                 mode="realtime")

# (use_sim_time, what /clock does): absent, running on through the loss, or stopping with the odometry
CONFIGS = {"wall": (False, None), "wall_clock_ignored": (False, "running"), "sim_clock": (True, "running"),
           "sim_no_clock": (True, None), "sim_clock_stops": (True, "stops")}


class Flight:
    """A controller fed 100 Hz odometry and targets (stamped on the wall clock, or on a sim clock
    that the probe publishes on /clock), its commands and /diagnostics recorded."""

    def __init__(self, h, cls, extra, sim: bool, clock: str | None):
        self.h, self.clock_mode, self.sim = h, clock, sim
        self.rig = ControllerRig(h, cls, params(use_sim_time=sim, odom_timeout=TIMEOUT, diagnostics_period=0.2,
                                                **extra))
        self.clock_pub = h.probe.create_publisher(Clock, "/clock", CLOCK_QOS)
        self.sim_ns = 1000 * 1_000_000_000 + 5 * MS  # a sim clock far from the wall clock
        self.k = 0

    def stamp(self) -> int:
        return self.sim_ns if self.sim and self.clock_mode is not None else time.time_ns()

    def tick_clock(self) -> None:
        c = Clock()
        set_stamp(c.clock, self.sim_ns)
        self.clock_pub.publish(c)

    def step(self, odom: bool = True) -> None:
        if self.clock_mode is not None:
            self.sim_ns += 10 * MS
            self.tick_clock()
        if odom:
            ns = self.stamp()
            self.rig.po.publish(make_odom(ns, 0.2 * self.k, 0.0, 0.0))
            self.rig.pt.publish(make_point(ns, 0.2 * self.k + 10.0, 5.0))
            self.last_ns = ns
            self.k += 1
        self.h.spin_for(0.01)

    def fly(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.step()


@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize("cls,extra", [(PursuitGuidanceNode, {}), (MppiControllerNode, FAST_MPPI)],
                         ids=["pursuit", "mppi"])
def test_losing_odometry_commands_zero_and_errors_within_the_timeout(config, cls, extra):
    sim, clock = CONFIGS[config]
    with RosHarness() as h:
        f = Flight(h, cls, extra, sim, clock)
        rig = f.rig
        f.fly(0.6)
        assert rig.cmds and any(c.accel.linear.y != 0.0 for c in rig.cmds), "no command while the odometry came"
        assert not rig.node.inputs.odom_stale
        n_before = len(rig.cmds)
        lost, lost_sim = time.monotonic(), f.sim_ns
        # the odometry stops; /clock runs on (running), stops with it (stops) or never was (None). Time is
        # measured on the clock that ages the odometry: sim time while /clock runs on, else wall time.
        zero_at = error_at = None
        t = 0.0
        while t < TIMEOUT + 0.6 and time.monotonic() - lost < 10.0:
            f.step(odom=False) if clock == "running" else h.spin_for(0.01)
            t = (f.sim_ns - lost_sim) / 1e9 if sim and clock == "running" else time.monotonic() - lost
            if zero_at is None and any(c.accel.linear.y == 0.0 for c in rig.cmds[n_before:]):
                zero_at = t
            if error_at is None and diag_level(diag_status(rig.diags, rig.node.get_name())) == 2:
                error_at = t
        assert zero_at is not None and zero_at <= TIMEOUT + 0.1, (config, zero_at)
        assert error_at is not None and error_at <= TIMEOUT + 0.1, (config, error_at)
        assert "odometry stale" in diag_message(diag_status(rig.diags, rig.node.get_name()))
        zeros = [c for c in rig.cmds[n_before:] if c.accel.linear.y == 0.0]
        assert all(stamp_ns(c.header.stamp) > 0 for c in zeros), "a zero command stamped 0"
        # every command after the loss is zero, and fresh odometry brings guidance back
        assert all(c.accel.linear.y == 0.0 for c in rig.cmds[n_before + (len(rig.cmds) - n_before - len(zeros)):])
        f.fly(0.3)
        assert not rig.node.inputs.odom_stale and rig.cmds[-1].accel.linear.y != 0.0


def test_sim_time_without_a_clock_while_odometry_arrives_warns_then_errors_naming_the_fix():
    with RosHarness() as h:
        f = Flight(h, PursuitGuidanceNode, {}, sim=True, clock=None)
        rig = f.rig
        name = rig.node.get_name()
        levels = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < PursuitGuidanceNode.clock_idle_error_s + 0.8:
            f.step()
            st = diag_status(rig.diags, name)
            levels.append((time.monotonic() - t0, diag_level(st), diag_message(st)))
        warn = [t for t, lv, m in levels if lv == 1 and "use_sim_time" in m]
        error = [t for t, lv, m in levels if lv == 2 and "use_sim_time" in m]
        assert warn and warn[0] < PursuitGuidanceNode.clock_idle_warn_s + 1.0, levels[-1]
        assert error and error[0] < PursuitGuidanceNode.clock_idle_error_s + 0.5, levels[-1]
        assert "use_sim_time:=false" in levels[-1][2] and "/clock" in levels[-1][2]
        assert not rig.node.inputs.odom_stale  # the odometry itself is fresh: commands go on
        assert rig.cmds[-1].accel.linear.y != 0.0


def test_a_clock_that_stops_while_wall_stamped_odometry_goes_on_is_reported_and_still_flown():
    with RosHarness() as h:
        f = Flight(h, PursuitGuidanceNode, {}, sim=True, clock="running")
        f.fly(0.3)
        f.clock_mode = None  # the /clock source dies; the autopilot's odometry goes on, wall-stamped
        t0 = time.monotonic()
        while time.monotonic() - t0 < PursuitGuidanceNode.clock_idle_warn_s + 0.8:
            f.step()
        st = diag_status(f.rig.diags, f.rig.node.get_name())
        assert diag_level(st) >= 1 and "has stood at" in diag_message(st), diag_message(st)
        assert not f.rig.node.inputs.odom_stale


@contextlib.contextmanager
def _node_from_files(cls, files, namespace, *extra):
    """A node of ``cls`` given the shipped params ``files`` (config/, in order) and ``extra`` ROS arguments."""
    import rclpy  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

    cfg = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config")
    args = ["--ros-args"] + [a for f in files for a in ("--params-file", os.path.join(cfg, f))] + list(extra)
    ctx = rclpy.Context()
    rclpy.init(args=args, context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = cls(context=ctx, namespace=namespace)
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("files,sim", [(("pursuit_guidance.yaml",), True),
                                       (("pursuit_guidance.yaml", "vehicle.yaml"), False)], ids=["simulation", "vehicle"])
def test_the_shipped_params_sets_simulation_and_vehicle(files, sim):
    """config/<node>.yaml is the simulation set (sim time); config/vehicle.yaml after it flies on the wall clock."""
    with _node_from_files(PursuitGuidanceNode, files, "/uav7") as node:
        assert node.get_parameter("use_sim_time").value is sim
        assert node.params["gain"] == 2.0  # the node's own file still applies


def test_the_vehicle_set_flies_the_controller_that_models_the_roll_loop_and_the_simulator_that_has_it():
    """config/vehicle.yaml after the nodes' own files: the controller's rollouts model the realistic vehicle's
    roll loop and smooth the plan (on the CPU jit), the simulator flies that vehicle."""
    from mppi_guidance_ros.core.path import Path  # noqa: PLC0415
    from mppi_guidance_ros.core.vehicle import REALISTIC  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: PLC0415

    with _node_from_files(MppiControllerNode, ("mppi_controller.yaml", "vehicle.yaml"), "/uav8",
                          "-p", "device:=cpu") as node:
        assert node.get_parameter("use_sim_time").value is False
        assert node.config.rollout_vehicle == REALISTIC and node.config.savgol_window == 15
        assert node.config.noise_correlation == 0.9
        m = node._new_mppi(Path([[0.0, 0.0], [50.0, 0.0]]))   # what a path builds
        try:
            assert m.smoother is not None and m.backend in ("jit", "array")
        finally:
            m.close()
    with _node_from_files(UavSimulatorNode, ("uav_simulator.yaml", "vehicle.yaml"), "/uav8") as node:
        assert node.get_parameter("use_sim_time").value is False
        assert node.sim.roll == REALISTIC


def test_the_vehicle_set_takes_every_wall_clock_odometry_stamp_in_the_observer():
    """On the wall clock the observer must not snap observation times to the simulator's 0.01 s: of two poses 4 ms
    apart (a 250 Hz or jittered autopilot) the simulation set refuses the second (one step twice), the vehicle set
    takes both."""
    from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: PLC0415

    t0 = 1_798_000_000_000_000_000
    for files, refused in ((("ndo_estimator.yaml",), 1), (("ndo_estimator.yaml", "vehicle.yaml"), 0)):
        with _node_from_files(NdoEstimatorNode, files, "/uav9") as node:
            for k, dt in enumerate((0, 4_000_000, 11_000_000)):
                node._on_odom(make_odom(t0 + dt, 0.1 * k, 0.0, 0.0))
            assert node.counters.counts.get("odom_stamp_backwards", 0) == refused, files
            assert node.params["stamp_period"] == (0.01 if refused else 0.0)
