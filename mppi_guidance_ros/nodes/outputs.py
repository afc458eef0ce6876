"""Setpoints a flight stack can take without glue, derived from the lateral-acceleration command.

With ``publish_setpoints`` a controller publishes, for every command (stamped like it, with
the pose it answers):

``cmd/yaw_rate`` (geometry_msgs/TwistStamped, ``base_link``)
    ``twist.angular.z = a / V`` [rad/s]: the turn rate of a coordinated turn at airspeed V
    (REP 103: positive counter-clockwise seen from above, i.e. a left turn, as ``a``).
``cmd/bank_angle`` (std_msgs/Float64)
    ``phi = atan(a / g)`` [rad], ``g = 9.80665 m/s^2``: the bank of a level coordinated turn
    with that lateral acceleration. Sign of ``a``: positive = banked to the left (left wing
    down). Unstamped (std_msgs has no stamped float); ``cmd/roll_setpoint`` carries the stamp.
``cmd/roll_setpoint`` (geometry_msgs/QuaternionStamped, ``map``)
    The attitude setpoint of that turn: roll ``-phi`` about the body x axis (REP 103 roll:
    positive = right wing down, so a left turn is a negative roll), pitch 0, yaw = the
    pose's heading. PX4/ArduPilot offboard bridges (NED/FRD) convert ENU->NED as for any
    REP 103 attitude; the roll angle itself keeps its sign (both conventions roll about the
    forward axis, right wing down positive).

A ``TwistStamped`` consumer that wants a rate in the map frame reads the same number:
``angular.z`` is about z, which ``map`` and a level ``base_link`` share.
"""

from __future__ import annotations

import math

from .conversions import set_stamp, yaw_to_quaternion

GRAVITY = 9.80665  # [m/s^2] standard gravity


def bank_angle(accel: float, g: float = GRAVITY) -> float:
    """``atan(a / g)`` [rad]: bank of a level coordinated turn with lateral acceleration ``a``."""
    return math.atan(accel / g)


def yaw_rate(accel: float, airspeed: float) -> float:
    """``a / V`` [rad/s]: turn rate of a coordinated turn at airspeed ``V``."""
    return accel / airspeed


def roll_quaternion(roll: float, yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of ZYX Euler angles (yaw, pitch 0, roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return sr * cy, sr * sy, cr * sy, cr * cy


def setpoint_specs():
    from .params import ParamSpec  # noqa: PLC0415

    return [ParamSpec("publish_setpoints", False, "also publish cmd/yaw_rate (TwistStamped, a/V), cmd/bank_angle "
                      "(Float64, atan(a/g)) and cmd/roll_setpoint (QuaternionStamped) for every command", "")]


class SetpointOutputs:
    """The three setpoint topics of a controller node (only published with ``publish_setpoints``).

    ``wrap(on_inputs)`` returns the node's ``on_inputs(ns, pose, target, wind)`` that also
    publishes the setpoints of the returned command; :meth:`publish` is for commands made
    elsewhere (the end-of-mission behaviour).
    """

    def __init__(self, node, airspeed, map_frame: str, base_frame: str):
        from geometry_msgs.msg import QuaternionStamped, TwistStamped  # noqa: PLC0415
        from std_msgs.msg import Float64  # noqa: PLC0415

        from .conventions import STREAM_QOS  # noqa: PLC0415

        self.node = node
        self.airspeed = airspeed  # callable -> [m/s]
        self.rate_pub = node.create_publisher(TwistStamped, "cmd/yaw_rate", STREAM_QOS)
        self.bank_pub = node.create_publisher(Float64, "cmd/bank_angle", STREAM_QOS)
        self.roll_pub = node.create_publisher(QuaternionStamped, "cmd/roll_setpoint", STREAM_QOS)
        self._rate, self._bank, self._roll = TwistStamped(), Float64(), QuaternionStamped()
        self._rate.header.frame_id = base_frame
        self._roll.header.frame_id = map_frame
        self.published = 0

    @property
    def enabled(self) -> bool:
        return bool(self.node.params["publish_setpoints"])

    def publish(self, ns: int, accel: float, yaw: float) -> None:
        if not self.enabled or not math.isfinite(accel):
            return
        phi = bank_angle(accel)
        r = self._rate
        set_stamp(r.header.stamp, ns)
        r.twist.angular.z = yaw_rate(accel, self.airspeed())
        self.rate_pub.publish(r)
        self._bank.data = phi
        self.bank_pub.publish(self._bank)
        q = self._roll
        q.header.stamp = r.header.stamp
        q.quaternion.x, q.quaternion.y, q.quaternion.z, q.quaternion.w = roll_quaternion(-phi, yaw)
        self.roll_pub.publish(q)
        self.published += 1

    def wrap(self, on_inputs):
        def on_inputs_with_setpoints(ns, pose, target, wind):
            accel = on_inputs(ns, pose, target, wind)
            if accel is not None and self.enabled:
                self.publish(ns, accel, pose[2])
            return accel

        return on_inputs_with_setpoints


def plan_message(ns: int, frame: str, traj):
    """nav_msgs/Path of a plan ``traj`` ``(n, 3)`` (x, y, yaw) predicted from the pose of stamp ``ns``: the
    ``optimal_path`` a controller publishes."""
    from geometry_msgs.msg import PoseStamped  # noqa: PLC0415
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

    msg = PathMsg()
    set_stamp(msg.header.stamp, ns)
    msg.header.frame_id = frame
    for x, y, psi in traj:
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation.z, ps.pose.orientation.w = yaw_to_quaternion(float(psi))
        msg.poses.append(ps)
    return msg
