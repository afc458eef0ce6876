"""``virtual_target``: the look-ahead virtual target (core :class:`VirtualTarget`, section 2.2).

The path comes from the ``waypoints`` parameter (flat ``[x0, y0, x1, y1, ...]`` in
``map``) or at run time from ``waypoints_in`` (nav_msgs/Path, replaces the path and
restarts the target on its first waypoint). Publishes ``path`` (nav_msgs/Path,
reliable + transient-local, depth 1), ``virtual_target`` (PointStamped in ``map``,
stamped with the pose it was computed from) and ``guidance/complete`` (Bool,
transient-local).

On every odometry message the target runs the identical core update. When the task is
complete (target on the final waypoint, UAV within the look-ahead distance) the node
publishes ``guidance/complete = true`` and no more targets, until a new path arrives.

Joining a flight under way (``initial_target: auto``, e.g. after a restart): if the first
pose the node ever gets is stamped after 0 and the UAV is farther than the look-ahead distance from the first
waypoint, the target starts at the point of the path nearest to the UAV (then runs the
usual update) instead of waiting on the first waypoint for a UAV that has flown on.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message
from std_msgs.msg import Bool

from ..core.validation import ConfigError
from ..core.limits import lo_hi
from ..core.path import MAX_WAYPOINTS, Path, TargetState, VirtualTarget
from .base import GuidanceNode, main_for
from .conventions import LATCHED_QOS, MAP_FRAME, STREAM_QOS
from .conversions import set_stamp, yaw_to_quaternion
from .diagnostics import DIAG_OK, DIAG_WARN
from .input_checks import MAX_POSITION
from .path_input import PathInput
from .params import ParameterSet, ParamSpec, frame_spec

# The paper's trapezoid (case studies 4.1-4.3).
DEFAULT_WAYPOINTS = [0.0, 0.0, 20.0, 0.0, 30.0, 20.0, 0.0, 20.0]


def target_specs() -> list[ParamSpec]:
    return [
        ParamSpec("waypoints", [], "path waypoints in map, flat [x0, y0, x1, y1, ...]; empty (the default): no "
                  "path, wait for one on waypoints_in "
                  f"(2 to {MAX_WAYPOINTS} waypoints)", "m", *lo_hi("position"), length=None,
                  check=lambda v: (f"has {len(v) // 2} waypoints, more than the limit of {MAX_WAYPOINTS}"
                                   if len(v) > 2 * MAX_WAYPOINTS else None)),
        ParamSpec("look_ahead", 5.0, "look-ahead distance R_la", "m", *lo_hi("look_ahead")),
        frame_spec("map_frame", MAP_FRAME, "frame of the path, odom and the target"),
        ParamSpec("diagnostics_period", 1.0, "period of /diagnostics (stamp time)", "s", 0.01, 3600.0),
        ParamSpec("max_stamp_jump", 10.0, "reject odometry stamped this far ahead of the last accepted one or of "
                  "the node clock", "s", 1e-3, 1e7),
        ParamSpec("initial_target", "auto", "where the target starts on a (new) path: first_waypoint (the "
                  "paper's rule), nearest (the path point nearest the first pose), auto (nearest only when "
                  "joining a flight under way: first pose stamped after 0 and farther than look_ahead from "
                  "the first waypoint)", "", choices=("auto", "first_waypoint", "nearest")),
    ]


def waypoints_from_flat(flat) -> list[list[float]]:
    if len(flat) % 2:
        raise ConfigError(f"waypoints: expected an even number of values, got {len(flat)}")
    return [[float(flat[i]), float(flat[i + 1])] for i in range(0, len(flat), 2)]


def path_message(path: Path, frame: str, stamp) -> PathMsg:
    """nav_msgs/Path of the waypoints; each pose faces along its outgoing segment."""
    msg = PathMsg()
    msg.header.frame_id = frame
    msg.header.stamp = stamp
    for i, (x, y) in enumerate(path.waypoints):
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x = float(x)
        ps.pose.position.y = float(y)
        qz, qw = yaw_to_quaternion(float(path.heading[min(i, path.n_segments - 1)]))
        ps.pose.orientation.z = qz
        ps.pose.orientation.w = qw
        msg.poses.append(ps)
    return msg


# A serialized nav_msgs/Path longer than this is refused unread (MAX_WAYPOINTS poses of
# ~72 bytes, with room for long frame ids).
MAX_PATH_BYTES = 1024 * MAX_WAYPOINTS


def serialized_pose_count(raw: bytes) -> int | None:
    """Number of poses of a CDR-serialized nav_msgs/Path, read from the bytes without
    deserializing (encapsulation header, ``header.stamp``, ``header.frame_id``, then the
    sequence length); ``None`` when the bytes are not plain CDR."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] not in (0, 1, 6, 7):  # CDR / CDR2, big or little endian
        return None
    order = "little" if raw[1] & 1 else "big"
    n_frame = int.from_bytes(raw[12:16], order)
    at = 4 + 8 + 4 + n_frame
    at = 4 + ((at - 4 + 3) & ~3)  # align 4, relative to the payload
    if at + 4 > len(raw):
        return None
    return int.from_bytes(raw[at:at + 4], order)


def path_from_wire(data, frame: str, where: str = "path") -> Path:
    """Core :class:`Path` from a nav_msgs/Path or its serialized bytes (a ``raw=True``
    subscription): size checked first, against :data:`MAX_WAYPOINTS` and
    :data:`MAX_PATH_BYTES`, so an oversized path costs microseconds, not a deserialization
    of a million poses (raises ConfigError naming the problem)."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        raw = bytes(data)
        if len(raw) > MAX_PATH_BYTES:
            raise ConfigError(f"{where}: a {len(raw)}-byte message is beyond the {MAX_PATH_BYTES}-byte limit "
                              f"({serialized_pose_count(raw)} poses; at most {MAX_WAYPOINTS} waypoints)")
        n = serialized_pose_count(raw)
        if n is not None and n > MAX_WAYPOINTS:
            raise ConfigError(f"{where}.poses: {n} poses is more than the limit of {MAX_WAYPOINTS} waypoints "
                              "(thin the path to its corners)")
        try:
            data = deserialize_message(raw, PathMsg)
        except Exception as exc:  # noqa: BLE001 - malformed bytes
            raise ConfigError(f"{where}: cannot deserialize nav_msgs/Path ({type(exc).__name__}: {exc})") from None
    return path_from_message(data, frame, where)


def path_from_message(msg: PathMsg, frame: str, where: str = "path") -> Path:
    """Core :class:`Path` from a nav_msgs/Path (raises ConfigError naming the problem)."""
    if len(msg.poses) > MAX_WAYPOINTS:
        raise ConfigError(f"{where}.poses: {len(msg.poses)} poses is more than the limit of {MAX_WAYPOINTS} "
                          "waypoints (thin the path to its corners)")
    if msg.header.frame_id != frame:
        raise ConfigError(f"{where}: header.frame_id {msg.header.frame_id!r} is not {frame!r}")
    if len(msg.poses) < 2:
        raise ConfigError(f"{where}.poses: need at least 2 waypoints, got {len(msg.poses)}")
    for i, ps in enumerate(msg.poses):
        if ps.header.frame_id not in ("", frame):
            raise ConfigError(f"{where}.poses[{i}]: frame_id {ps.header.frame_id!r} is not {frame!r}")
        for axis in ("x", "y"):
            v = getattr(ps.pose.position, axis)
            if not math.isfinite(v):
                raise ConfigError(f"{where}.poses[{i}].pose.position.{axis}={v!r} is not finite")
            if abs(v) > MAX_POSITION:
                raise ConfigError(f"{where}.poses[{i}].pose.position.{axis}={v!r} is beyond {MAX_POSITION:g} m")
    return Path([[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses], f"{where}.poses")


class VirtualTargetNode(GuidanceNode):
    NODE_NAME = "virtual_target"

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.target: VirtualTarget | None = None
        self.complete = False
        self._last_ns = None
        self._path_pub = None
        self._first_pose_ever = True
        self._resume = False          # a time-base reset: the next pose continues the mission where it was
        self._last_xy = None          # position of the last accepted odometry
        self.params = ParameterSet(self, target_specs(), self._apply)
        self.warn_unknown_parameters()
        self._path_pub = self.create_publisher(PathMsg, "path", LATCHED_QOS)
        self.complete_pub = self.create_publisher(Bool, "guidance/complete", LATCHED_QOS)
        self.pub = self.create_publisher(PointStamped, "virtual_target", STREAM_QOS)
        self.create_subscription(Odometry, "odom", self._on_odom, STREAM_QOS)
        self.path_input = PathInput(self, "waypoints_in", self._on_waypoints,
                                    lambda: None if self.target is None else self.target.path, what="waypoints_in", raw=True)
        self._msg = PointStamped()
        self._publish_path()

    # ---------------------------------------------------------------- path
    def _apply(self, v: dict, changed: set) -> None:
        if "waypoints" in changed and not v["waypoints"]:
            if self.target is not None:
                raise ConfigError("waypoints: cannot clear the path at run time (publish a new one on waypoints_in)")
            return  # no built-in path: wait for waypoints_in
        if "waypoints" in changed:
            path = Path(waypoints_from_flat(v["waypoints"]), "waypoints")
        elif self.target is None:
            return  # no path yet: the new values apply to the path when it comes
        else:
            path = self.target.path
        target = VirtualTarget(path, v["look_ahead"])
        if self.target is not None and "waypoints" not in changed:
            target.state = self.target.state  # look-ahead change: keep the target where it is
        self.target = target
        if "waypoints" in changed and self._path_pub is not None:
            self._restart()

    def _on_waypoints(self, msg) -> None:
        try:
            path = path_from_wire(msg, self.params["map_frame"], "waypoints_in")
        except ConfigError as exc:
            self.counters.bump("path_rejected", f"{exc}; keeping the current path")
            return
        self.target = VirtualTarget(path, self.params["look_ahead"])
        self._restart()

    def on_time_base_reset(self) -> None:
        """New time base: forget the stamps, keep the mission. The target stays where the vehicle's
        progress put it and moves on from there with the next pose (``VirtualTarget.update`` only
        searches forward); a completed mission stays complete. A time-base change never moves the
        mission backwards: flying the path again takes a new path (``waypoints_in``)."""
        self._last_ns = None
        self._resume = True

    def _restart(self) -> None:
        self._last_ns = None
        self._resume = False
        self.complete = False
        self._publish_path()

    def _publish_path(self) -> None:
        if self.target is None:
            return  # no path yet
        self._path_pub.publish(path_message(self.target.path, self.params["map_frame"],
                                            self.get_clock().now().to_msg()))
        self.complete_pub.publish(Bool(data=self.complete))

    def _initial_state(self, ns: int, x: float, y: float) -> None:
        """Place the target for the first pose on this path (see ``initial_target``)."""
        mode = self.params["initial_target"]
        path = self.target.path
        first_ever, self._first_pose_ever = self._first_pose_ever, False
        if mode == "auto":
            fx, fy = path.waypoints[0]
            far = math.hypot(x - fx, y - fy) > self.target.look_ahead
            mode = "nearest" if first_ever and ns > 0 and far else "first_waypoint"
        if mode == "nearest":
            seg, s = path.locate(x, y, hint=0, tol=0.0)
            self.target.state = TargetState(seg, s)
            self.get_logger().info(f"joining at t={ns / 1e9:.3f} s: target starts at the path point nearest the "
                                   f"UAV (segment {seg}, s={s:.3f} m)")

    # ---------------------------------------------------------------- target
    def _on_odom(self, msg: Odometry) -> None:
        if self.target is None:
            if not self.counters.counts.get("waiting_for_path"):
                self.get_logger().info("no path yet (waypoints parameter empty): waiting for waypoints_in")
            self.counters.bump("waiting_for_path")
            return
        got = self.odom_input(msg, self._last_ns)
        if got is None:
            return
        ns, verdict = got
        x, y = msg.pose.pose.position.x, msg.pose.pose.position.y
        if verdict == "repeat":
            if (x, y) != self._last_xy:  # a republished state is the same state
                self.counters.bump("odom_inconsistent", f"odom: two different poses stamped {ns} ns, ({x}, {y}) "
                                   f"and {self._last_xy}: a second publisher of odom (two simulators on one "
                                   "namespace?); ignored")
                return
            if not self.complete:
                self._publish(ns)  # a republished state: same answer, no second update
            return
        self._last_xy = (x, y)
        if self._last_ns is None and not self.complete and not self._resume:
            self._initial_state(ns, x, y)
        self._resume = False
        self._last_ns = ns
        if self.complete:
            return
        self.target.update(x, y)
        if self.target.complete(x, y):
            self.complete = True
            self.complete_pub.publish(Bool(data=True))
            self.get_logger().info(f"guidance complete at t={ns / 1e9:.3f} s")
            return
        self._publish(ns)

    def _publish(self, ns: int) -> None:
        tx, ty = self.target.point
        if not (math.isfinite(tx) and math.isfinite(ty)):  # defence in depth: inputs are checked already
            self.counters.bump("target_nonfinite", f"virtual_target: computed point ({tx}, {ty}) is not finite; "
                               "not published")
            return
        m = self._msg
        set_stamp(m.header.stamp, ns)
        m.header.frame_id = self.params["map_frame"]
        m.point.x = tx
        m.point.y = ty
        self.pub.publish(m)
        self.maybe_diagnostics(ns)

    def health(self):
        if self.target is None:
            return DIAG_WARN, "no path yet: waiting for waypoints_in", {"complete": False}
        st = self.target.state
        values = {"segment": st.seg, "s": st.s, "complete": self.complete}
        if self._last_ns is None and not self.complete:
            return DIAG_WARN, "no odometry yet", values
        return DIAG_OK, "ok", values


main = main_for(VirtualTargetNode)

if __name__ == "__main__":
    main()
