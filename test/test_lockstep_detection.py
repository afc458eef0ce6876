"""Mode auto under sim time (docs/NODES.md, "Real time"): the controller stays in lockstep when a
lockstep simulator moved on without a command (its ``command_timeout`` fallback while a target node
restarts), and switches to real time only for a source that does not wait for the commands.

Seen in test_reliability_restart.py: after the virtual-target node was killed and restarted, the
simulator had reused its last command for a few steps, the restarted node's first targets answered
poses the clock had passed, and the controller took the one late command for a free-running source:
it went real time for the rest of the lockstep run (in most runs of that test).
"""

from __future__ import annotations

import pytest

from ros_fixtures import PAPER_MPPI, ControllerRig, RosHarness, make_odom, make_point, params  # noqa: I001

from rosgraph_msgs.msg import Clock  # noqa: E402

from mppi_guidance_ros.nodes.conventions import CLOCK_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp, stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402

MS = 1_000_000
FAST_MPPI = dict(**PAPER_MPPI, samples=64, horizon=10, control_dt=0.05, warmup_iterations=1, device="cpu", backend="array")


@pytest.fixture
def rig():
    with RosHarness() as h:
        r = ControllerRig(h, MppiControllerNode, params(use_sim_time=True, odom_timeout=60.0, **FAST_MPPI))
        assert r.node.rt.mode == "lockstep"  # auto under sim time
        clock = h.probe.create_publisher(Clock, "/clock", CLOCK_QOS)
        msg = Clock()

        def tick(k):
            set_stamp(msg.clock, k * 10 * MS)
            clock.publish(msg)
            h.spin_until(lambda: r.node.get_clock().now().nanoseconds == k * 10 * MS, what=f"clock at step {k}")

        def pose(k):
            r.po.publish(make_odom(k * 10 * MS, 0.1 * k, 0.0, 0.0))
            h.spin_until(lambda: r.node.inputs.last_input_ns[0] == k * 10 * MS, what=f"pose {k}")

        def target(k):
            r.pt.publish(make_point(k * 10 * MS, 0.1 * k + 5.0, 0.0))

        def answered(k):
            h.spin_until(lambda: any(stamp_ns(c.header.stamp) == k * 10 * MS for c in r.cmds), what=f"command {k}")

        for k in range(3):  # lockstep: clock, pose, target, command
            tick(k)
            pose(k)
            target(k)
            answered(k)
        yield h, r, tick, pose, target, answered


def test_a_lockstep_simulator_that_moved_on_without_a_command_keeps_the_controller_in_lockstep(rig):
    h, r, tick, pose, target, answered = rig
    # the target node is down: the simulator waits command_timeout, reuses its last command, and
    # moves on (steps 3, 4, 5 without a target; it now waits at step 5)
    for k in (3, 4, 5):
        tick(k)
        pose(k)
    # the restarted target node answers the poses it got: 3 and 4 are late (the clock is at 5), 5 is on time
    for k in (3, 4, 5):
        target(k)
    answered(5)
    assert r.node.rt.mode == "lockstep" and r.node.inputs.on_not_lockstep is not None
    # and lockstep goes on as before
    tick(6)
    pose(6)
    target(6)
    answered(6)
    assert r.node.rt.mode == "lockstep"


def test_a_source_that_does_not_wait_for_the_commands_switches_the_controller_to_real_time(rig):
    h, r, tick, pose, target, answered = rig
    # the clock and the poses move on every step whether the command came or not; the targets lag
    tick(3)
    pose(3)
    tick(4)
    pose(4)
    target(3)
    answered(3)  # late, the clock at 4
    assert r.node.rt.mode == "lockstep"  # one late command alone: maybe a lockstep fallback
    tick(5)
    pose(5)
    target(4)
    answered(4)  # late again, and the clock moved on meanwhile: not lockstep
    h.spin_until(lambda: r.node.rt.mode == "realtime", what="the switch to real time")
    assert r.node.inputs.on_not_lockstep is None
