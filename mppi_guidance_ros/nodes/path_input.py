"""Path input that takes both kinds of publisher: transient-local (latched) and volatile.

A transient-local subscription gets the last path of a latched publisher even when it
joined late, but cannot match a volatile publisher (the rclpy/rclcpp default); a volatile
subscription matches both but gets no history. :func:`subscribe_path` creates both on the
same topic and passes each message on once. A latched publisher's message arrives on both: where every
publisher of the topic is transient-local (the graph says so), the volatile copy is dropped however late it is
taken (behind a first CUDA launch that held the executor for over a second, it used to count as a new path);
with volatile publishers too, a copy equal byte for byte or field for field to the last message within
:data:`DUPLICATE_WINDOW` seconds is dropped. The same path published again is a new message, e.g. a mission
restart. (The twins are not told by their MessageInfo: rclpy's events executor cannot call a subscription
callback that takes it.) It also tells the node's QoS check that the transient-local one is paired (no "volatile publisher"
warning for it). After the callback, when ``accepted()`` returned a new object (the node took
the path), one INFO line names it: at most one line per ``PATH_LOG_INTERVAL``, the next one
saying how many more were accepted meanwhile.
"""

from __future__ import annotations

import time
from typing import Callable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .conventions import LATCHED_QOS

# The volatile twin of LATCHED_QOS (reliable, depth 1): matches volatile and transient-local publishers.
PATH_VOLATILE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)


PATH_LOG_INTERVAL = 1.0  # [s, steady] at most one "new path accepted" line this often (a path flood)
DUPLICATE_WINDOW = 1.0  # [s, steady] a copy of the last message this soon after it is its twin from the other subscription


def describe_path(path) -> str:
    """``5 waypoints, 72.4 m, (0, 0) -> (0, 20)`` for the log."""
    wp = path.waypoints
    return (f"{len(wp)} waypoints, {path.total_length:.1f} m, ({wp[0][0]:.6g}, {wp[0][1]:.6g}) -> "
            f"({wp[-1][0]:.6g}, {wp[-1][1]:.6g})")


class PathInput:
    """The two subscriptions of one path topic (see the module docstring)."""

    def __init__(self, node, topic: str, callback: Callable, accepted: Callable[[], object] | None = None,
                 raw: bool = False, msg_type=None, what: str = "path"):
        if msg_type is None:
            from nav_msgs.msg import Path as msg_type  # noqa: PLC0415, N813
        self.node, self.callback, self.accepted, self.what = node, callback, accepted, what
        self._last = None
        self._last_t = 0.0
        self.duplicates = 0
        self.accepted_count = 0      # paths the node took
        self._logged_t = None        # steady time of the last "new path accepted" line
        self._unlogged = 0           # paths accepted since it, not logged
        self.latched = node.create_subscription(msg_type, topic, self._on_latched, LATCHED_QOS, raw=raw)
        self.volatile = node.create_subscription(msg_type, topic, self._on_volatile, PATH_VOLATILE_QOS, raw=raw)
        paired = getattr(node, "_qos_paired", None)
        if paired is None:
            paired = node._qos_paired = set()
        paired.add(id(self.latched))

    def _on_latched(self, msg) -> None:
        """The transient-local subscription's message: every publication of a latched publisher."""
        self._on_msg(msg, twins_by_content=not self._latched_publishers_only())

    def _on_volatile(self, msg) -> None:
        """The volatile subscription's message: the latched one takes it where every publisher of the topic is
        transient-local."""
        if self._latched_publishers_only():
            self.duplicates += 1
            return
        self._on_msg(msg)

    def _latched_publishers_only(self) -> bool:
        try:
            infos = self.node.get_publishers_info_by_topic(self.volatile.topic_name)
        except Exception:  # noqa: BLE001 - a graph query during shutdown: the content rule decides
            return False
        return bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)

    def _on_msg(self, msg, twins_by_content: bool = True) -> None:
        now = time.monotonic()
        if twins_by_content and self._last is not None and now - self._last_t < DUPLICATE_WINDOW \
                and msg == self._last:
            self.duplicates += 1  # the same message through the other subscription
            return
        self._last = bytes(msg) if isinstance(msg, (bytes, bytearray, memoryview)) else msg
        self._last_t = now
        before = self.accepted() if self.accepted is not None else None
        self.callback(msg)
        if self.accepted is None:
            return
        after = self.accepted()
        if after is not None and after is not before:
            self.accepted_count += 1
            if self._logged_t is not None and now - self._logged_t < PATH_LOG_INTERVAL:
                self._unlogged += 1  # a path flood: one line per PATH_LOG_INTERVAL, counting the rest
                return
            more = f" ({self._unlogged} more accepted since the last line)" if self._unlogged else ""
            self._logged_t, self._unlogged = now, 0
            self.node.get_logger().info(f"{self.what}: new path accepted: {describe_path(after)}{more}")

