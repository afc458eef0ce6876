"""Conventions every node shares: frame names (REP 103/105), the tolerance of a transported target point, and the
QoS profiles of each kind of topic."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

MAP_FRAME = "map"            # REP 105: world-fixed ENU frame
BASE_FRAME = "base_link"     # REP 103: body frame, x forward, y left, z up
LOCATE_TOL = 1e-6            # [m] a transported target point lies on its segment to float64 rounding

# Streams of the closed loop: reliable, so lockstep never loses a step; the depth (1 s at 100 Hz)
# lets an observer outside the loop (a recorder, a logger) lag behind without losing messages.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Subscriptions of a recorder: deeper still (it is not in the lockstep handshake).
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Latched state (path, completion): late joiners get the last message.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /clock: rclpy's TimeSource subscribes best-effort depth 1; a reliable publisher matches it.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def qos_mismatch(sub, pub) -> str | None:
    """Why a publisher's QoS cannot serve a subscription's, or ``None``."""
    if sub.reliability == ReliabilityPolicy.RELIABLE and pub.reliability == ReliabilityPolicy.BEST_EFFORT:
        return "best-effort reliability to a reliable subscription"
    if sub.durability == DurabilityPolicy.TRANSIENT_LOCAL and pub.durability == DurabilityPolicy.VOLATILE:
        return "volatile durability to a transient-local subscription"
    return None
