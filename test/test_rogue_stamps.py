"""Rogue stamps (docs/NODES.md, "Stamps and time bases"): a second source on ``odom`` cannot move
the time base of a live stream that tracks the node clock, and a time-base change never moves the
mission backwards.

The NDO, the target manager and pursuit guidance fly a 50 m square in lockstep: the test is the
simulator (``/clock``, then the odometry of the core's truth simulator, then it waits for the
command of that stamp). Beside the good stream a rogue publisher sends

* one message stamped 5 s in the future every 3 s (it led the node clock: it is rejected, where it
  used to be accepted and turn every good stamp after it into an "old" one, then a reset), and
* a burst of five messages stamped now - 2 s, 1 ms apart, at (0, 0) (consistent among themselves:
  they used to be adopted as a new time base, the target restarting the mission from the first
  waypoint and the vehicle flying back to the start).

With the rogue, the flight is the undisturbed one step for step (lockstep: bit-identical), it
completes, and no node resets its time base.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ros_fixtures import RosHarness, make_odom, params  # noqa: I001

from geometry_msgs.msg import AccelStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from mppi_guidance_ros.core.simulator import Simulator  # noqa: E402
from mppi_guidance_ros.core.wind import ConstantWind  # noqa: E402
from mppi_guidance_ros.nodes.conventions import CLOCK_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import set_stamp, stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: E402

MS = 1_000_000
S = 1_000_000_000
DT = 0.05           # [s] simulator step
T0 = 100 * S        # sim time of the first step
SQUARE = [0.0, 0.0, 50.0, 0.0, 50.0, 50.0, 0.0, 50.0, 0.0, 0.0]
V = 10.0


def odom_at(ns, state, wind):
    m = make_odom(ns, float(state[0]), float(state[1]), float(state[2]))
    m.twist.twist.linear.x = V + wind[0] * math.cos(state[2]) + wind[1] * math.sin(state[2])
    m.twist.twist.linear.y = -wind[0] * math.sin(state[2]) + wind[1] * math.cos(state[2])
    return m


def fly(rogue=None, max_steps=900):
    """Fly the square in lockstep; ``rogue(k, ns, publish)`` may publish extra odometry before step ``k``'s
    good pose. Returns (states, nodes' time-base resets, completed, farthest target segment reached)."""
    with RosHarness() as h:
        nodes = [h.add(NdoEstimatorNode), h.add(VirtualTargetNode, parameter_overrides=params(waypoints=SQUARE)),
                 h.add(PursuitGuidanceNode)]
        for n in nodes:
            n.set_parameters([Parameter("use_sim_time", value=True)])
        ndo, target, ctrl = nodes
        cmds = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        clock = h.probe.create_publisher(Clock, "/clock", CLOCK_QOS)
        po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        rogue_node = h.add(type(h.probe), node_name="rogue")
        pr = rogue_node.create_publisher(Odometry, "odom", STREAM_QOS)
        h.spin_until(lambda: po.get_subscription_count() >= 3 and pr.get_subscription_count() >= 3, what="graph")
        wind = (3.0, -2.0)
        sim = Simulator(V, DT, (0.0, -5.0, 0.0), ConstantWind(*wind), a_max=30.0)
        states, seg_max, accel = [], 0, 0.0
        c = Clock()
        for k in range(max_steps):
            ns = T0 + k * int(DT * S)
            set_stamp(c.clock, ns)
            clock.publish(c)
            h.spin_until(lambda: all(n.get_clock().now().nanoseconds == ns for n in nodes), what="sim time")
            if rogue is not None:
                rogue(k, ns, lambda m: pr.publish(m))
            states.append(sim.state.copy())
            po.publish(odom_at(ns, sim.state, wind))
            h.spin_until(lambda: target.complete or any(stamp_ns(m.header.stamp) == ns for m in cmds[-3:]),
                         what=f"the command of step {k}")
            seg_max = max(seg_max, target.target.state.seg)
            if target.complete:
                break
            accel = next(m.accel.linear.y for m in reversed(cmds) if stamp_ns(m.header.stamp) == ns)
            sim.step(accel)
        return np.array(states), [n.time_base_resets for n in nodes], target.complete, seg_max


@pytest.fixture(scope="module")
def undisturbed():
    states, resets, complete, _ = fly()
    assert complete and resets == [0, 0, 0]
    return states


def future_every_3s(k, ns, publish):
    if k > 0 and k % int(3.0 / DT) == 0:
        publish(make_odom(ns + 5 * S, 25.0, 25.0, 1.0))


def burst_at_6s(k, ns, publish):
    if k == int(6.0 / DT):
        for j in range(5):
            publish(make_odom(ns - 2 * S + j * MS, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("rogue", [future_every_3s, burst_at_6s], ids=["future_every_3s", "burst_2s_old"])
def test_a_rogue_source_on_odom_changes_nothing_in_a_lockstep_flight(undisturbed, rogue):
    states, resets, complete, seg_max = fly(rogue)
    assert resets == [0, 0, 0], resets
    assert complete and seg_max == 3
    assert states.shape == undisturbed.shape and np.array_equal(states, undisturbed)


def test_a_time_base_reset_keeps_the_mission_where_the_vehicle_is():
    """A reset (here: the node clock jumps back, as for a replayed bag) never restarts the mission: the
    target goes on from the progress made, not from the first waypoint."""
    with RosHarness() as h:
        target = h.add(VirtualTargetNode, parameter_overrides=params(waypoints=SQUARE, use_sim_time=True))
        clock = h.probe.create_publisher(Clock, "/clock", CLOCK_QOS)
        po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
        h.spin_until(lambda: po.get_subscription_count() >= 1, what="graph")
        c = Clock()

        def step(ns, x, y):
            set_stamp(c.clock, ns)
            clock.publish(c)
            h.spin_until(lambda: target.get_clock().now().nanoseconds == ns, what="sim time")
            po.publish(make_odom(ns, x, y, math.pi / 2))
            h.spin_until(lambda: target._last_ns == ns, what=f"pose {ns}")

        for k, y in enumerate(np.linspace(0.0, 30.0, 31)):  # along the second leg, x = 50
            step(T0 + k * 50 * MS, 50.0, float(y))
        seg, s = target.target.state.seg, target.target.state.s
        assert seg == 1
        # the clock jumps back (a new time base) and the first pose on it is near the first waypoint (a
        # rogue pose adopted with it, as a burst at (0, 0) used to be): the mission does not go back
        step(T0 - 10 * S, 1.0, 1.0)
        assert target.time_base_resets == 1
        assert (target.target.state.seg, target.target.state.s) >= (seg, s), target.target.state
        assert not target.complete
        # a completed mission stays complete across a time-base change
        pts = [(50.0, y) for y in range(2, 51, 2)] + [(x, 50.0) for x in range(48, -1, -2)] + \
            [(0.0, y) for y in range(48, -1, -2)]
        for k, (x, y) in enumerate(pts):  # on along the path to the end
            if target.complete:
                break
            step(T0 - 10 * S + (k + 1) * 50 * MS, float(x), float(y))
        assert target.complete
        step(T0 - 20 * S, 0.0, 0.0)
        assert target.time_base_resets == 2 and target.complete
