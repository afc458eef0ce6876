"""Path input that takes both kinds of publisher: transient-local (latched) and volatile.

A transient-local subscription gets the last path of a latched publisher even when it
joined late, but cannot match a volatile publisher (the rclpy/rclcpp default); a volatile
subscription matches both but gets no history. :func:`subscribe_path` creates both on the
same topic and passes each message on once (a latched publisher's message arrives on both: the
second copy of one publication -- the same source timestamp and publication sequence number, however
late it is taken, e.g. behind a first CUDA launch that held the executor for a second -- is dropped,
and where the middleware gives no source timestamp, a copy equal byte for byte or field for field within
:data:`DUPLICATE_WINDOW` seconds; the same path published again is a new message, e.g. a mission restart), and
tells the node's QoS check that the transient-local one is paired (no "volatile publisher"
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


def _publication(info) -> tuple | None:
    """``(source timestamp, publication sequence number)`` of a message's MessageInfo: one publication, whichever
    subscription takes it; ``None`` where the middleware gives no source timestamp."""
    try:
        ts = int(info["source_timestamp"])
    except (TypeError, KeyError, ValueError):
        return None
    if ts <= 0:
        return None
    return ts, info.get("publication_sequence_number")


class PathInput:
    """The two subscriptions of one path topic (see the module docstring)."""

    def __init__(self, node, topic: str, callback: Callable, accepted: Callable[[], object] | None = None,
                 raw: bool = False, msg_type=None, what: str = "path"):
        if msg_type is None:
            from nav_msgs.msg import Path as msg_type  # noqa: PLC0415, N813
        self.node, self.callback, self.accepted, self.what = node, callback, accepted, what
        self._last = None
        self._last_t = 0.0
        self._seen = []              # (source timestamp, publication sequence number) of the last publications taken
        self.duplicates = 0
        self.accepted_count = 0      # paths the node took
        self._logged_t = None        # steady time of the last "new path accepted" line
        self._unlogged = 0           # paths accepted since it, not logged
        self.latched = node.create_subscription(msg_type, topic, self._on_msg, LATCHED_QOS, raw=raw)
        self.volatile = node.create_subscription(msg_type, topic, self._on_msg, PATH_VOLATILE_QOS, raw=raw)
        paired = getattr(node, "_qos_paired", None)
        if paired is None:
            paired = node._qos_paired = set()
        paired.add(id(self.latched))

    def _on_msg(self, msg, info) -> None:
        now = time.monotonic()
        ident = _publication(info)
        if ident is not None:
            twin = ident in self._seen
        else:
            twin = self._last is not None and now - self._last_t < DUPLICATE_WINDOW and msg == self._last
        if twin:
            self.duplicates += 1  # the same message through the other subscription
            return
        if ident is not None:
            self._seen = (self._seen + [ident])[-8:]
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

