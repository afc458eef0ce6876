"""Real-time fleet inputs read at the control tick (nodes/fleet_inputs.py): every message of a burst reaches the
vehicle's handlers, in order, the batch solves the newest inputs, a malformed message is counted and skipped, the
executor never runs those subscriptions, and lockstep (or ``MPPI_FLEET_INPUTS=callbacks``) keeps the callbacks."""

from __future__ import annotations

import time

import pytest
from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import serialize_message

from ros_fixtures import RosHarness, make_odom, make_path, make_point, make_vector, params

from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS
from mppi_guidance_ros.nodes.fleet_inputs import INPUTS_ENV, InputDrain
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode

NAMES = ["uav1", "uav2", "uav3"]
R_LA = 5.0
BASE = dict(samples=32, horizon=8, control_dt=0.05, warmup_iterations=2, device="cpu", backend="array", seed=3,
            vehicles=NAMES, mode="realtime", use_sim_time=False, on_complete="zero", use_wind_estimate=True,
            odom_timeout=60.0, latency_compensation=False, rewarm_wind=0.0, plan_margin=0.0,
            **{"cost.type": "complex", "cost.cost_to_go": 0.0})
S = 1_000_000_000


class Fleet:
    """A real-time fleet node, the vehicles' publishers and their commands (stamp -> accel)."""

    def __init__(self, h, **over):
        self.h = h
        self.node = h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, **over}))
        self.fleet = self.node.fleet
        pr = h.probe
        self.pubs, self.cmds = {}, {n: [] for n in NAMES}
        for i, n in enumerate(NAMES):
            self.pubs[n] = (pr.create_publisher(Odometry, f"{n}/odom", STREAM_QOS),
                            pr.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS),
                            pr.create_publisher(Vector3Stamped, f"{n}/wind/estimate", STREAM_QOS))
            pr.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS).publish(make_path([(0.0, 10.0 * i),
                                                                                      (500.0, 10.0 * i)]))
            pr.create_subscription(AccelStamped, f"{n}/cmd/lateral_accel",
                                   lambda m, n=n: self.cmds[n].append(m.header.stamp.sec * S + m.header.stamp.nanosec),
                                   STREAM_QOS)
        h.spin_until(lambda: all(v.path is not None for v in self.fleet.vehicles)
                     and all(p.get_subscription_count() for n in NAMES for p in self.pubs[n]), what="paths, graph")

    def burst(self, stamps, x0=0.0, skip=()):
        """Every vehicle's odom, target and wind of each stamp, published without spinning (the messages wait for
        the next tick); ``skip``: (vehicle, stream index) not published."""
        for k, ns in enumerate(stamps):
            for i, n in enumerate(NAMES):
                x = x0 + k
                msgs = (make_odom(ns, x, 10.0 * i, 0.0), make_point(ns, x + R_LA, 10.0 * i), make_vector(ns, 0.5, -0.2))
                for j, (p, m) in enumerate(zip(self.pubs[n], msgs)):
                    if (n, j) not in skip:
                        p.publish(m)
        time.sleep(0.5)   # delivered into the subscriptions' queues (they hold them: 10 a stream)


def test_a_tick_drains_every_message_of_a_burst_and_solves_the_newest_inputs():
    with RosHarness() as h:
        f = Fleet(h)
        fleet, node = f.fleet, f.node
        assert fleet.drain is not None and len(fleet.drain.groups) == 3
        # each queue holds two ticks of 100-Hz inputs (control_dt 0.05 s), at least the real-time depth
        assert fleet.drain.depth == 10 and {st.qos.depth for g in fleet.drain.groups for st in g} == {10}
        assert [InputDrain.depth_for(dt) for dt in (0.01, 0.02, 0.05, 0.1)] == [5, 5, 10, 20]
        # the executor never sees the drained subscriptions, the vehicles' paths and guidance/complete included
        assert not list(node.subscriptions), [s.topic_name for s in node.subscriptions]
        solved, inner = [], fleet._solve_groups

        def record(items, publish=True):
            solved.append([(i, e[0], tuple(e[1])) for i, e in items])
            return inner(items, publish)

        fleet._solve_groups = record
        got = {n: [] for n in NAMES}   # (stream, stamp) as the handlers see them, in order

        def seen(handler, n, stream):
            def on_msg(m):
                got[n].append((stream, m.header.stamp.sec * S + m.header.stamp.nanosec))
                handler(m)
            return on_msg

        for v, group in zip(fleet.vehicles, fleet.drain.groups):   # one group per vehicle, in order
            for st in group:
                st.handler = seen(st.handler, v.name, st.name)
        now = node.get_clock().now().nanoseconds
        for rnd in range(3):   # bursts of a queue's depth, stamps 50 ms apart (each one due), faster than the ticks
            base = now - 2 * S + rnd * 500_000_000
            stamps = [base + k * 50_000_000 for k in range(10)]
            taken0, dropped0 = fleet.drain.taken, [v.inputs.poses_dropped for v in fleet.vehicles]
            n_solved = len(solved)
            f.burst(stamps, x0=100.0 * rnd)
            h.spin_until(lambda: len(solved) > n_solved and all(stamps[-1] in f.cmds[n] for n in NAMES),
                         what="the burst's commands")
            assert fleet.drain.taken - taken0 == 10 * 3 * 3           # every message taken
            for v in fleet.vehicles:
                seen = got[v.name][-30:]
                for j in ("odom", "virtual_target", "wind/estimate"):
                    assert [ns for name, ns in seen if name == j] == stamps, (v.name, j)   # each stream in order
                assert v.inputs.last_input_ns == [stamps[-1]] * 3
                assert v.inputs.poses_dropped - dropped0[v.index] == 9   # the older complete poses: replaced
            batch = solved[n_solved]
            assert sorted((i, ns) for i, ns, _ in batch) == [(i, stamps[-1]) for i in range(3)]   # the newest
            for i, _, st in batch:
                assert st[0] == pytest.approx(100.0 * rnd + 9) and st[1] == pytest.approx(10.0 * i)
            for n in NAMES:
                assert not set(stamps[:-1]) & set(f.cmds[n])              # no command for the replaced poses
        assert fleet.drain.malformed == 0
        assert not any(k.endswith("_rejected") for k in node.counters.counts), node.counters.counts


def test_a_malformed_raw_message_is_counted_and_the_next_messages_are_used():
    with RosHarness() as h:
        f = Fleet(h)
        fleet, node = f.fleet, f.node
        v2 = fleet.vehicles[1]
        now = node.get_clock().now().nanoseconds
        good = serialize_message(make_odom(now - S, 0.0, 10.0, 0.0))
        f.pubs["uav2"][0].publish(good[:40])                 # truncated odometry
        f.pubs["uav2"][0].publish(b"\x00\x02" + good[2:])    # not plain CDR
        f.pubs["uav2"][1].publish(b"\x00\x01\x00\x00\x01")   # a few bytes of a target
        f.pubs["uav2"][0].publish(serialize_message(make_odom(now - S, 0.0, 10.0, 0.0, frame="odom")))   # wrong frame
        f.burst([now - S // 2])
        h.spin_until(lambda: all(now - S // 2 in f.cmds[n] for n in NAMES), what="the commands after the bad ones")
        assert fleet.drain.malformed == 3
        c = v2.view.counters.counts
        assert (c.get("odom_rejected"), c.get("target_rejected")) == (3, 1), c   # 2 unreadable + the frame; 1
        assert node.counters.counts.get("odom_rejected") == 3
        for v in (fleet.vehicles[0], fleet.vehicles[2]):
            assert not any(k.endswith("_rejected") for k in v.view.counters.counts)
        assert v2.inputs.last_input_ns == [now - S // 2] * 3


def test_paths_and_completion_are_drained_subscriptions_on_the_graph_read_at_the_backstop():
    from rclpy.qos import DurabilityPolicy  # noqa: PLC0415
    from std_msgs.msg import Bool  # noqa: PLC0415

    with RosHarness() as h:
        f = Fleet(h)
        fleet, node, pr = f.fleet, f.node, h.probe
        assert not list(node.subscriptions)
        for n in NAMES:   # on the graph as the node's: the path's latched and volatile twins, complete twice
            subs = [i for i in node.get_subscriptions_info_by_topic(f"{h.ns}/{n}/path") if i.node_name == node.get_name()]
            assert sorted(i.qos_profile.durability for i in subs) == sorted(
                [DurabilityPolicy.TRANSIENT_LOCAL, DurabilityPolicy.VOLATILE]), subs
            done = [i for i in node.get_subscriptions_info_by_topic(f"{h.ns}/{n}/guidance/complete")
                    if i.node_name == node.get_name()]
            assert len(done) == 2
        v = fleet.vehicles[1]
        assert v.path_input.accepted_count == 1   # the latched path taken once (its twin dropped)
        first = v.path
        pr.create_publisher(PathMsg, f"{NAMES[1]}/path", STREAM_QOS).publish(make_path([(0.0, 50.0), (300.0, 50.0)]))
        h.spin_until(lambda: v.path is not first, what="the new path")
        assert v.path.waypoints[-1][1] == 50.0 and fleet.vehicles[0].path.waypoints[-1][1] == 0.0
        done = pr.create_publisher(Bool, f"{NAMES[2]}/guidance/complete", LATCHED_QOS)
        h.spin_until(lambda: done.get_subscription_count() >= 2, what="graph")
        done.publish(Bool(data=True))
        w = fleet.vehicles[2]
        h.spin_until(lambda: w.inputs.complete, what="guidance/complete")
        assert not fleet.vehicles[0].inputs.complete and sum(s.taken for s in fleet.drain.events) >= 2 * len(NAMES)


def _publish_paths(h):
    """Every vehicle's path (latched; the fleet subscribes to a vehicle's inputs once its path has come)."""
    for i, n in enumerate(NAMES):
        h.probe.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS).publish(make_path([(0.0, 10.0 * i),
                                                                                     (500.0, 10.0 * i)]))


def test_inputs_that_come_while_inactive_are_dropped_not_used_at_activation():
    with RosHarness() as h:
        f_node = h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, "lifecycle": True}))
        fleet = f_node.fleet
        pr = h.probe
        pubs = [pr.create_publisher(Odometry, f"{n}/odom", STREAM_QOS) for n in NAMES]
        _publish_paths(h)
        h.spin_for(0.5)   # unconfigured: the paths are held for the activation, no input is subscribed to yet
        assert not any(p.get_subscription_count() for p in pubs)
        f_node.trigger_configure()
        f_node.trigger_activate()
        h.spin_until(lambda: all(p.get_subscription_count() for p in pubs), what="graph")
        f_node.trigger_deactivate()
        now = f_node.get_clock().now().nanoseconds
        for p in pubs:
            p.publish(make_odom(now, 0.0, 0.0, 0.0))
        time.sleep(0.2)
        h.spin_for(0.3)   # ticks while inactive: taken and dropped
        assert fleet.drain.taken == 3
        assert all(v.inputs.last_rx_ns[0] is None for v in fleet.vehicles)
        f_node.trigger_activate()
        h.spin_for(0.3)
        assert all(v.inputs.last_rx_ns[0] is None for v in fleet.vehicles)   # nothing old handed over
        for p in pubs:
            p.publish(make_odom(now + S // 10, 0.0, 0.0, 0.0))
        h.spin_until(lambda: all(v.inputs.last_rx_ns[0] is not None for v in fleet.vehicles), what="odometry")


@pytest.mark.parametrize("over, env", [({"mode": "lockstep"}, None), ({}, "callbacks")])
def test_lockstep_and_the_callbacks_setting_subscribe_through_the_executor(monkeypatch, over, env):
    if env:
        monkeypatch.setenv(INPUTS_ENV, env)
    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, **over}))
        assert node.fleet.drain is None
        _publish_paths(h)
        h.spin_until(lambda: all(v.inputs.subscribed for v in node.fleet.vehicles), what="the paths")
        topics = {s.topic_name for s in node.subscriptions}
        for n in NAMES:
            assert {f"{h.ns}/{n}/odom", f"{h.ns}/{n}/virtual_target", f"{h.ns}/{n}/wind/estimate"} <= topics


def test_a_publisher_that_cannot_serve_a_tick_read_input_is_warned_once():
    from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: PLC0415

    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(**BASE))
        pr = h.probe
        _publish_paths(h)
        h.spin_until(lambda: all(v.inputs.subscribed for v in node.fleet.vehicles), what="the paths")
        pr.create_publisher(Odometry, "uav2/odom", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        h.spin_until(lambda: node.counters.counts.get("qos_incompatible") == 1, timeout=10.0, what="QoS warning")
        h.spin_for(node.qos_check_period + 0.5)
        assert node.counters.counts["qos_incompatible"] == 1   # once per publisher
        assert node.fleet.vehicles[1].inputs.last_rx_ns[0] is None
