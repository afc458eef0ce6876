"""Fleet mode in real time (:mod:`.fleet_realtime`): each vehicle's ``odom``, ``virtual_target`` and ``wind/estimate``
read by the real-time side when it looks for due poses (its poll, the end of a batch, its backstop), not one executor
callback per message.

An :class:`InputDrain` creates those subscriptions on the node's handle (the node's namespace and remappings apply;
they are the node's on the ROS graph) without registering them with the node, so that no executor waits on them or
takes their messages: rclpy's executors walk every entity of a node on every wake-up, and a message taken by one
costs tens of microseconds more to deserialize into Python objects. Each time, :meth:`InputDrain.drain`
takes every message waiting in each of them raw (the serialized CDR bytes), reads the fields the inputs use
(:mod:`.cdr`), and hands each, in the order of arrival (the middleware's receive times; each stream in its own order),
to the vehicle's :class:`~.inputs.GuidanceInputs` handler that a callback would have called: the same checks, stamp
rules, pairing and counters. A message that does not parse is counted as a rejected input of its stream, named in
the log, and skipped. While the node is not active (``lifecycle``) the messages are taken and dropped, as the
node's gated callbacks drop them. Each subscription keeps :meth:`InputDrain.depth` messages: the real-time input depth
(``RealtimeControl.INPUT_DEPTH``, 5), or two control ticks of 100-Hz inputs where that is more (``control_dt`` 0.05 s:
10), so that a drain finds every message since the last one, also when it comes late (a full queue drops its
oldest). Their QoS is checked against the graph's publishers as the node's own subscriptions are
(``qos_incompatible``).

The vehicles' other subscriptions (``path``, its latched and volatile twins, and ``guidance/complete``, which
:class:`~.inputs.GuidanceInputs` and :class:`~.mission_end.MissionEnd` each take) are drained too
(:meth:`InputDrain.subscribe`, what :class:`~.fleet_vehicle.VehicleView` creates instead of an executor
subscription): each wake-up of rclpy's SingleThreadedExecutor walks every subscription of the node, and four a
vehicle made the fleet's 1-ms poll cost about a core from some 30 vehicles on (2-core CPU: ~23 us a subscription a
wake-up, ~0.24 ms with none; ``benchmarks/executor_wake.py``). :meth:`InputDrain.drain_events` takes
their messages (the real-time side's backstop, every 10 ms, in every lifecycle state) and calls the callbacks as
the executor would have, through the node's lifecycle gate (a latched message that comes while inactive is held
for the activation).

``MPPI_FLEET_INPUTS=callbacks`` in the environment restores one executor callback per message, for every
subscription (a comparison).
"""

from __future__ import annotations

import heapq
import math
import os

from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.type_support import check_is_valid_msg_type

from .cdr import CdrError
from .conventions import qos_mismatch
from .realtime import RealtimeControl

INPUTS_ENV = "MPPI_FLEET_INPUTS"   # "callbacks": the executor's per-message callbacks instead of the drain
INPUT_PERIOD = 0.01   # [s] the input period the queues are sized for (the simulator's default sim_dt: 100 Hz)
TICKS_QUEUED = 2      # control ticks of inputs each queue holds (at least: a batch up to that long loses none)


def drain_enabled() -> bool:
    """Whether real-time fleet inputs are drained (the environment does not ask for callbacks)."""
    return os.environ.get(INPUTS_ENV, "").strip().lower() != "callbacks"


class _Stream:
    """One drained subscription: its handle, the parser of its bytes and the handler of a parsed message."""

    __slots__ = ("handle", "msg_type", "parse", "handler", "counters", "key", "name", "qos", "topic")

    def __init__(self, handle, msg_type, parse, handler, counters, key, name, qos, topic):
        self.handle, self.msg_type, self.parse, self.handler = handle, msg_type, parse, handler
        self.counters, self.key, self.name, self.qos, self.topic = counters, key, name, qos, topic


class DrainedSubscription:
    """A subscription of the drain whose messages :meth:`InputDrain.drain_events` hands to ``callback`` (what
    :meth:`InputDrain.subscribe` returns in place of an rclpy ``Subscription``: its topic, type and QoS)."""

    __slots__ = ("handle", "msg_type", "callback", "raw", "topic_name", "qos_profile", "taken")

    def __init__(self, handle, msg_type, callback, raw, qos_profile):
        self.handle, self.msg_type, self.callback, self.raw = handle, msg_type, callback, bool(raw)
        self.topic_name, self.qos_profile, self.taken = handle.get_topic_name(), qos_profile, 0


class InputDrain:
    """The drained input subscriptions of a fleet node (module docstring)."""

    def __init__(self, node):
        self.node = node
        self.depth = self.depth_for(node.config.control_dt)
        self.groups: list[list[_Stream]] = []   # per vehicle: its streams (a drain merges them by arrival)
        self.events: list[DrainedSubscription] = []   # path, guidance/complete: drain_events
        self.taken = 0                           # messages taken
        self.malformed = 0                       # of which did not parse
        self._closed = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._qos_timer = node.create_timer(node.qos_check_period, self.check_qos, clock=self._steady, always=True)

    @staticmethod
    def depth_for(control_dt: float) -> int:
        """The history of each drained subscription (module docstring)."""
        return max(RealtimeControl.INPUT_DEPTH, math.ceil(TICKS_QUEUED * control_dt / INPUT_PERIOD - 1e-9))

    def add(self, view, streams, qos) -> None:
        """One vehicle's streams ``[(msg_type, topic, handler, parse, counter key)]`` on ``view`` (its
        :class:`~.fleet_vehicle.VehicleView`: relative topics get its name in front, its counters count)."""
        group = []
        try:
            for msg_type, topic, handler, parse, key in streams:
                name = view.topic(topic)
                h = _subscription(view, msg_type, name, qos)
                group.append(_Stream(h, msg_type, parse, handler, view.counters, key, topic, qos,
                                     h.get_topic_name()))
        except BaseException:
            for st in group:
                st.handle.destroy_when_not_in_use()
            raise
        self.groups.append(group)

    def subscribe(self, node, msg_type, topic: str, callback, qos_profile, raw: bool = False) -> DrainedSubscription:
        """A subscription of ``topic`` (resolved on ``node``'s handle: its namespace and remappings) whose messages
        :meth:`drain_events` gives ``callback`` (``raw``: the serialized bytes, else the message); the callback goes
        through the node's lifecycle gate as an executor subscription's does."""
        gated = node.gate_subscription(callback, qos_profile, topic)
        sub = DrainedSubscription(_subscription(node, msg_type, topic, qos_profile), msg_type, gated, raw, qos_profile)
        self.events.append(sub)
        return sub

    def drain_events(self) -> int:
        """Every waiting message of the :meth:`subscribe` subscriptions to its callback, each subscription's in the
        order taken; the number taken."""
        if self._closed:
            return 0
        n = 0
        for sub in list(self.events):
            h = sub.handle
            try:
                with h:
                    got = []
                    for _ in range(4 * self.depth):
                        r = h.take_message(sub.msg_type, sub.raw)
                        if r is None:
                            break
                        got.append(r[0])
            except InvalidHandle:
                continue   # destroyed (the node is shutting down)
            sub.taken += len(got)
            n += len(got)
            for msg in got:
                sub.callback(msg)
        return n

    def drain(self) -> int:
        """Take every waiting message of every stream and hand it on (module docstring); the number taken."""
        if self._closed:
            return 0
        limit = 4 * self.depth   # (messages that come while the drain takes them wait for the next one)
        active = self.node.active
        total = 0
        for group in self.groups:
            lists = []
            for k, st in enumerate(group):
                got = self._take(st, k, limit)
                if got:
                    lists.append(got)
            if not lists:
                continue
            n = sum(len(g) for g in lists)
            total += n
            if not active:
                continue   # inactive (lifecycle): dropped, as the gated callbacks drop them
            for _, k, raw in (lists[0] if len(lists) == 1 else heapq.merge(*lists, key=_arrival)):
                st = group[k]
                try:
                    msg = st.parse(raw)
                except CdrError as exc:
                    self.malformed += 1
                    st.counters.bump(st.key, f"{st.name}: unreadable message ({exc}); ignored")
                    continue
                st.handler(msg)
        self.taken += total
        return total

    @staticmethod
    def _take(st: _Stream, k: int, limit: int) -> list:
        """Up to ``limit`` waiting messages of ``st``: ``[(receive time, k, bytes)]`` in the order taken."""
        out = []
        h = st.handle
        try:
            with h:
                for _ in range(limit):
                    r = h.take_message(st.msg_type, True)
                    if r is None:
                        break
                    out.append((r[1].get("received_timestamp") or 0, k, r[0]))
        except InvalidHandle:
            pass   # destroyed (the node is shutting down)
        return out

    def check_qos(self) -> None:
        """Each stream against the graph's publishers of its topic: warn once per publisher that cannot serve it
        (``GuidanceNode._check_qos``'s check, for subscriptions the node does not list)."""
        node = self.node
        if self._closed or not node.context.ok():
            return
        paired = getattr(node, "_qos_paired", ())   # transient-local twins of a volatile subscription (path_input)
        checks = [(st.topic, st.qos) for group in self.groups for st in group]
        checks += [(sub.topic_name, sub.qos_profile) for sub in self.events if id(sub) not in paired]
        for topic, qos in checks:
            try:
                infos = node.get_publishers_info_by_topic(topic)
            except Exception:  # noqa: BLE001 - graph query during shutdown
                return
            for info in infos:
                why = qos_mismatch(qos, info.qos_profile)
                key = (topic, info.node_namespace, info.node_name, why)
                if why and key not in node._qos_warned:
                    node._qos_warned.add(key)
                    node.counters.bump("qos_incompatible")
                    node.get_logger().warning(
                        f"{topic}: publisher {info.node_namespace.rstrip('/')}/{info.node_name} offers {why}; "
                        "this subscription gets nothing from it (QoS incompatible)")

    def close(self) -> None:
        """Destroy the subscriptions (before the node: the middleware's entities go deterministically)."""
        if self._closed:
            return
        self._closed = True
        for group in self.groups:
            for st in group:
                st.handle.destroy_when_not_in_use()
        for sub in self.events:
            sub.handle.destroy_when_not_in_use()
        self.groups, self.events = [], []


def _subscription(node, msg_type, topic: str, qos):
    """A subscription on ``node``'s handle (its namespace and remappings apply) that no executor waits on."""
    check_is_valid_msg_type(msg_type)   # (imports its type support)
    with node.handle:
        return _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())


def _arrival(item) -> int:
    return item[0]
