""":class:`McapRecorder` is an rclpy node that subscribes to topics *raw* (the serialized CDR
bytes, no deserialization) and writes each message into an :class:`~.writer.McapFile` with its topic,
its schema (the ``ros2msg`` text of the type with every dependency, as rosbag2 writes it) and the receive
time on the node clock (sim time under ``use_sim_time``: a lockstep run's log times are its own time, from 0) or,
with ``log_clock="system"``, on the system clock (a real-time run: tools then show the date it was flown). Topics come from an explicit list
(``topics``: name -> message class, subscribed at once, so a lockstep run loses nothing) and,
with ``discover``, from the graph: every topic under the ``scope`` prefixes that appears later
(its QoS follows the publishers': a transient-local publisher gets a transient-local
subscription, so a latched path is recorded even when it was published before the
recorder started). ``strip_prefix`` drops a namespace from the recorded names (the
in-process engine's unique namespaces become ``/odom``, ``/path``, ...).
"""

from __future__ import annotations

from .errors import RecordingError
from .message_types import message_class, type_name
from .writer import McapFile


def _node_base():
    from rclpy.node import Node  # noqa: PLC0415

    return Node


IGNORED_TOPICS = ("/rosout", "/parameter_events")
# Not recorded by default: the wind arrows are drawn from wind/* and odom (both recorded), and
# subscribing to them would make the nodes build and publish two markers per step.
EXCLUDED_SUFFIXES = ("_marker",)


class McapRecorder(_node_base()):
    """Records topics raw into an :class:`McapFile` (see the module docstring).

    ``topics``: ``{absolute name: message class}`` subscribed at once (reliable, volatile,
    deep; ``latched`` names get transient-local). ``scope``: name prefixes discovered on the
    graph every ``discover_period`` s (steady clock) with ``discover``. ``strip_prefix``: a
    namespace removed from the recorded names. Names ending in ``exclude_suffixes`` (the wind
    marker arrows) are not recorded (pass ``()`` to record them too).
    """

    def __init__(self, path: str, topics: dict | None = None, latched=(), scope=(), strip_prefix: str = "",
                 discover: bool = True, discover_period: float = 0.5, node_name: str = "mcap_recorder",
                 exclude_suffixes=EXCLUDED_SUFFIXES, log_clock: str = "node", **kwargs):
        super().__init__(node_name, **kwargs)
        if log_clock not in ("node", "system"):
            raise RecordingError(f"log_clock: {log_clock!r} is not node or system")
        self.log_clock = log_clock
        self.exclude_suffixes = tuple(exclude_suffixes)
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415

        self.file = McapFile(path)
        self.strip_prefix = strip_prefix.rstrip("/")
        self.scope = tuple(scope)
        self._subs = {}
        for name, cls in (topics or {}).items():
            self._subscribe(name, cls, transient_local=name in latched)
        if discover and self.scope:
            self.create_timer(discover_period, self.discover, clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def counts(self) -> dict:
        """Messages written per recorded topic name."""
        return dict(self.file.counts)

    def recorded_name(self, topic: str) -> str:
        p = self.strip_prefix
        if p and topic.startswith(p + "/"):
            return topic[len(p):]
        return topic

    def _subscribe(self, topic: str, cls, transient_local: bool = False, reliable: bool = True) -> None:
        from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: PLC0415
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415

        if topic in self._subs:
            return
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if transient_local else 2000,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                         else DurabilityPolicy.VOLATILE)
        name = self.recorded_name(topic)
        cid = self.file.channel(name, type_name(cls), transient_local, reliable)
        f = self.file
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415

        clock = self.get_clock() if self.log_clock == "node" else Clock(clock_type=ClockType.SYSTEM_TIME)

        def cb(data, name=name, cid=cid):
            f.write(name, cid, data, clock.now().nanoseconds)

        self._subs[topic] = self.create_subscription(
            cls, topic, cb, qos, raw=True, event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def subscribe_publishers(self, nodes) -> None:
        """Subscribe to every topic the given (in-process) nodes publish, with their types and
        durability: exact, and before any of them publishes (no discovery delay)."""
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: PLC0415

        for node in nodes:
            if node is self:
                continue
            for pub in list(node.publishers):
                if (pub.topic_name in IGNORED_TOPICS or pub.topic_name in self._subs
                        or pub.topic_name.endswith(self.exclude_suffixes)):
                    continue
                q = pub.qos_profile
                self._subscribe(pub.topic_name, pub.msg_type, q.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                                q.reliability != ReliabilityPolicy.BEST_EFFORT)

    def discover(self) -> None:
        """Subscribe to every new topic under ``scope`` (one type; QoS as its publishers offer)."""
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: PLC0415

        try:
            found = self.get_topic_names_and_types()
        except Exception:  # noqa: BLE001 - graph query during shutdown
            return
        for topic, types in found:
            if (topic in self._subs or topic in IGNORED_TOPICS or len(types) != 1
                    or topic.endswith(self.exclude_suffixes)):
                continue
            if not any(topic == s or topic.startswith(s.rstrip("/") + "/") for s in self.scope):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            tl = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            rel = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            try:
                cls = message_class(types[0])
            except RecordingError as exc:
                self.get_logger().warning(f"{topic}: not recorded: {exc}")
                self._subs[topic] = None
                continue
            self._subscribe(topic, cls, transient_local=tl, reliable=rel)

    def close(self) -> None:
        self.file.close()

    def destroy_node(self):
        try:
            self.close()
        finally:
            super().destroy_node()
