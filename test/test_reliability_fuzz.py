"""Reliability (docs/RELIABILITY.md), fuzzing (hypothesis): random and extreme messages at every subscription of every
node, and random parameter sets at every node. No exception escapes a callback, the node's
health report still builds, its parameters stay valid and in step with the objects built
from them, and the node still answers good input over real topics afterwards.

Callbacks are called the way the executor calls them (``subscription.callback(msg)``), so
a few hundred examples take seconds; responsiveness is then checked over topics.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ros_fixtures import PAPER_MPPI, RosHarness, make_odom, make_path, make_point, make_vector, params  # noqa: I001

from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.exceptions import ParameterNotDeclaredException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS  # noqa: E402
from mppi_guidance_ros.nodes.conversions import yaw_to_quaternion  # noqa: E402
from mppi_guidance_ros.nodes.params import check_value  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode  # noqa: E402
from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: E402

EXAMPLES = 200  # per node and test: the whole file stays within ~15 s
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FAST_MPPI = params(**PAPER_MPPI, samples=32, horizon=5, control_dt=0.05, warmup_iterations=1, device="cpu",
                   use_wind_estimate=True)

EXTREME = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0, 0.0, 1e9, -1e9]
floats = st.one_of(st.floats(-100.0, 100.0), st.sampled_from(EXTREME), st.floats(allow_nan=True))
frames = st.sampled_from(["map", "map", "", "odom", "base_link", "x" * 300, "ü/ñ", "map "])
# stamps: mostly a plausible 100 Hz sequence, sometimes anything a uint32/int32 pair holds
stamps = st.one_of(st.tuples(st.integers(0, 3), st.integers(0, 99).map(lambda k: k * 10_000_000)),
                   st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1)))


def _header(m, stamp, frame):
    m.header.stamp.sec, m.header.stamp.nanosec = stamp
    m.header.frame_id = frame


@st.composite
def odoms(draw):
    m = Odometry()
    _header(m, draw(stamps), draw(frames))
    m.child_frame_id = draw(frames)
    p = m.pose.pose.position
    p.x, p.y, p.z = draw(floats), draw(floats), draw(floats)
    q = m.pose.pose.orientation
    if draw(st.booleans()):
        q.z, q.w = yaw_to_quaternion(draw(st.floats(-4.0, 4.0)))
    else:
        q.x, q.y, q.z, q.w = (draw(floats) for _ in range(4))
    t = m.twist.twist
    for v in (t.linear, t.angular):
        v.x, v.y, v.z = draw(floats), draw(floats), draw(floats)
    return m


@st.composite
def points(draw):
    m = PointStamped()
    _header(m, draw(stamps), draw(frames))
    m.point.x, m.point.y, m.point.z = draw(floats), draw(floats), draw(floats)
    return m


@st.composite
def vectors(draw):
    m = Vector3Stamped()
    _header(m, draw(stamps), draw(frames))
    m.vector.x, m.vector.y, m.vector.z = draw(floats), draw(floats), draw(floats)
    return m


@st.composite
def accels(draw):
    m = AccelStamped()
    _header(m, draw(stamps), draw(frames))
    m.accel.linear.y = draw(floats)
    m.accel.linear.x = draw(floats)
    return m


@st.composite
def paths(draw):
    pts = draw(st.lists(st.tuples(floats, floats), max_size=6))
    if draw(st.booleans()):  # often a plausible path, to reach the code behind the checks
        pts = draw(st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=0, max_size=5))
    msg = make_path(pts, frame=draw(frames))
    for ps in msg.poses:
        ps.header.frame_id = draw(frames)
    return msg


BY_TYPE = {Odometry: odoms(), PointStamped: points(), Vector3Stamped: vectors(), AccelStamped: accels(),
           PathMsg: paths(), Bool: st.builds(Bool, data=st.booleans())}

NODES = [
    (UavSimulatorNode, params(command_timeout=3600.0)),
    (NdoEstimatorNode, params(stamp_period=0.01)),
    (VirtualTargetNode, []),
    (MppiControllerNode, FAST_MPPI),
    (PursuitGuidanceNode, []),
]
IDS = [c[0].NODE_NAME for c in NODES]


def _ours(node):
    """The node's own subscriptions (not rclpy's parameter-event or clock ones)."""
    return [s for s in node.subscriptions if s.msg_type in BY_TYPE and not s.topic_name.endswith("/clock")]


@pytest.mark.parametrize("cls,extra", NODES, ids=IDS)
def test_random_and_extreme_messages_never_escape_a_callback(cls, extra):
    with RosHarness() as h:
        node = h.add(cls, parameter_overrides=extra)
        subs = _ours(node)
        assert subs
        if cls is MppiControllerNode:  # give it a path so that odometry reaches the solver
            node._on_path(make_path([(0.0, 0.0), (50.0, 50.0)]))

        calls = [0]

        @SETTINGS
        @given(st.lists(st.tuples(st.integers(0, len(subs) - 1), st.data()), min_size=1, max_size=8))
        def feed(seq):
            calls[0] += 1
            for i, data in seq:
                sub = subs[i]
                sub.callback(data.draw(BY_TYPE[sub.msg_type]))
            node.health()  # the diagnostics report builds from whatever state that left
            node._on_watchdog_tick()

        feed()
        assert calls[0] >= EXAMPLES
        _still_answers(h, node)


def _still_answers(h, node):
    """Good input over real topics still gets an answer (stamps after anything it accepted)."""
    complete = h.probe.create_publisher(Bool, "guidance/complete", LATCHED_QOS)
    if isinstance(node, UavSimulatorNode):
        node.finished = False
        cmd = h.probe.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        h.spin_until(lambda: cmd.get_subscription_count(), what="subscription")
        steps = node.sim.steps
        m = AccelStamped()
        m.header.frame_id = node.params["base_frame"]   # (the fuzzing may have left another frame)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(node.step_ns, 1_000_000_000)
        cmd.publish(m)
        h.spin_until(lambda: node.sim.steps == steps + 1, what="a step")
        assert all(math.isfinite(v) for v in node.sim.state)
        return
    po = h.probe.create_publisher(Odometry, "odom", STREAM_QOS)
    h.spin_until(lambda: po.get_subscription_count(), what="subscription")
    if isinstance(node, NdoEstimatorNode):
        out = h.listen(Vector3Stamped, "wind/estimate", STREAM_QOS)
    elif isinstance(node, VirtualTargetNode):
        out = h.listen(PointStamped, "virtual_target", STREAM_QOS)
        pw = h.probe.create_publisher(PathMsg, "waypoints_in", LATCHED_QOS)
        h.spin_until(lambda: pw.get_subscription_count(), what="subscription")
        pw.publish(make_path([(0.0, 0.0), (50.0, 0.0)]))  # a fresh path: the target restarts
        h.spin_until(lambda: not node.complete and node._last_ns is None, what="new path")
    else:
        out = h.listen(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        complete.publish(Bool(data=False))
        h.spin_until(lambda: not node.inputs.complete, what="complete cleared")
        if isinstance(node, MppiControllerNode):
            node._on_path(make_path([(0.0, 0.0), (50.0, 0.0)]))

    # Publish only what the node consumes: the NDO and the target node publish wind/estimate and
    # virtual_target themselves, so a probe publishing there would answer its own liveness check.
    def consumes(topic):
        return any(s.topic_name == f"{h.ns}/{topic}" for s in node.subscriptions)

    pt = h.probe.create_publisher(PointStamped, "virtual_target", STREAM_QOS) if consumes("virtual_target") else None
    pv = h.probe.create_publisher(Vector3Stamped, "wind/estimate", STREAM_QOS) if consumes("wind/estimate") else None
    assert not (isinstance(node, (NdoEstimatorNode, VirtualTargetNode)) and (pt or pv))
    h.spin_until(lambda: all(p.get_subscription_count() for p in (pt, pv) if p is not None), what="graph")
    # Good input is what a live source sends: a stream at 100 Hz stamped with the node clock
    # (whatever stamps the fuzzing left behind, it must be followed within a bounded time).
    n = len(out)
    sent = set()
    t0 = node.get_clock().now().nanoseconds
    for k in range(20):
        ns = t0 + k * 10_000_000
        sent.add(ns)
        po.publish(make_odom(ns, 1.0 + 0.1 * k, 0.1, 0.0))
        if pt is not None:
            pt.publish(make_point(ns, 5.0 + 0.1 * k, 0.0))
        if pv is not None:
            pv.publish(make_vector(ns, 0.0, 0.0))
        h.spin_for(0.01)
    # the node's own answers, stamped with the poses they answer
    h.spin_until(lambda: any(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec in sent for m in out[n:]),
                 what="an answer to good input after the fuzzing")


def _param_values(spec):
    return st.one_of(st.just(spec.default), floats, st.integers(-2**63, 2**63 - 1), st.booleans(),
                     st.text(max_size=12), st.sampled_from(list(spec.choices or ["map", "a/b", ""])),
                     st.lists(floats, max_size=7), st.lists(st.integers(-5, 5), max_size=7), st.none())


@pytest.mark.parametrize("cls,extra", NODES, ids=IDS)
def test_random_parameter_sets_are_applied_whole_or_refused_and_keep_the_node_consistent(cls, extra):
    with RosHarness() as h:
        node = h.add(cls, parameter_overrides=extra)
        specs = node.params.specs
        names = sorted(specs) + ["not_a_parameter"]

        @st.composite
        def param_sets(draw):
            chosen = draw(st.lists(st.sampled_from(names), min_size=1, max_size=4, unique=True))
            return [Parameter(n, value=draw(_param_values(specs[n])) if n in specs else draw(floats))
                    for n in chosen]

        calls = [0]

        @SETTINGS
        @given(param_sets(), st.booleans())
        def change(ps, atomically):
            calls[0] += 1
            before = dict(node.params.values)
            try:
                if atomically:
                    ok = node.set_parameters_atomically(ps).successful
                else:
                    ok = all(r.successful for r in node.set_parameters(ps))
            except ParameterNotDeclaredException:
                ok = None  # rclpy's in-process API raises for an undeclared name (one by one: after
                #            the names before it were set; atomically: before any)
            except (TypeError, ValueError):
                ok = None  # rclpy refuses a value it cannot even type (e.g. a 2**63 int)
            for n, v in node.params.values.items():
                assert check_value(specs[n], v) is None, (n, v)
            if atomically and not ok:
                assert node.params.values == before
            for n, v in node.params.values.items():  # the declared value and ours agree
                try:
                    got = node.get_parameter(n).value
                except Exception:  # noqa: BLE001 - an empty typed array stays uninitialised in rclpy
                    got = []
                got = list(got) if hasattr(got, "tolist") or isinstance(got, (list, tuple)) else got
                assert (got if got is not None else []) == v, n
            node.health()

        change()
        assert calls[0] >= EXAMPLES
        if isinstance(node, UavSimulatorNode):  # the objects follow the values
            v = node.params.values
            assert (node.sim.airspeed, node.sim.a_max) == (v["airspeed"], v["a_max"])
        if isinstance(node, MppiControllerNode):
            assert node.config.lambda_ == node.params["lambda"] and node.config.a_max == node.params["a_max"]
        if isinstance(node, NdoEstimatorNode):
            assert node.ndo.gain == (node.params["gain_x"], node.params["gain_y"])
        _still_answers(h, node)
