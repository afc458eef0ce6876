"""End of mission: what a controller commands after ``guidance/complete``.

``on_complete`` (parameter of both controllers):

``loiter`` (default, the safe choice for a fixed wing)
    Fly the same guidance on a circle of ``loiter_radius`` around the last waypoint
    (counter-clockwise, ``loiter_direction: ccw``, or clockwise): the target runs on a closed
    polygon of :data:`LOITER_POINTS` vertices (``loiter_path``) on a circle around it (for MPPI of
    radius ``sqrt(loiter_radius^2 + look_ahead^2)``, :func:`target_circle_radius`; for pursuit
    guidance ``loiter_radius``: so that each flies ``loiter_radius``), started at the point
    straight ahead of the vehicle, with its own core :class:`VirtualTarget` (the same
    look-ahead rule); MPPI solves on it (its path swapped for the circle), pursuit guidance
    chases its target. The target wraps around the polygon for ever.
``zero``
    Command zero lateral acceleration (wings level, straight on) for every pose.
``stop``
    Publish nothing (the behaviour before this option: the other stack keeps, or times
    out, its last setpoint).

Every command is stamped with the pose it answers and published on the controller's
``cmd/lateral_accel`` (and setpoints, when enabled). :class:`MissionEnd` subscribes
``guidance/complete`` itself; the odometry subscription it needs exists only while the
mission is complete (so a flight in progress pays nothing). A new path (``guidance/complete``
false) ends it.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..core.path import Path, TargetState, VirtualTarget

ON_COMPLETE = ("loiter", "zero", "stop")
LOITER_POINTS = 24   # polygon vertices per lap (chord sag R (1 - cos(pi/24)) = 0.86 % of R)
LOITER_LAPS = 2      # laps in the path MPPI sees (the horizon may reach past the wrap)


def mission_end_specs():
    from .params import ParamSpec  # noqa: PLC0415

    return [
        ParamSpec("on_complete", "loiter", "after guidance/complete: loiter (circle the last waypoint at "
                  "loiter_radius with the same guidance), zero (zero lateral acceleration) or stop (publish "
                  "nothing)", "", choices=ON_COMPLETE),
        ParamSpec("loiter_radius", 20.0, "radius of the loiter circle around the last waypoint", "m", 1.0, 1e5),
        ParamSpec("loiter_direction", "ccw", "loiter turn direction: ccw (left turns) or cw", "",
                  choices=("ccw", "cw")),
    ]


def target_circle_radius(radius: float, look_ahead: float) -> float:
    """``sqrt(R^2 + R_la^2)``: the target circle for a controller that flies with the target straight
    ahead (MPPI): keeping a target ``R_la`` ahead on a circle of radius ``rho`` with the chord to it
    tangent to its own path, a vehicle flies the concentric circle ``sqrt(rho^2 - R_la^2)``; this
    target circle makes that the requested ``loiter_radius``. Pursuit guidance (eq. 9) instead
    converges onto the target's circle itself (measured: 14.91 m on a 15 m circle), so it uses
    ``R`` (``MissionEnd(chord_correction=False)``)."""
    return math.hypot(radius, look_ahead)


def loiter_path(center, radius: float, start_angle: float, direction: str = "ccw", points: int = LOITER_POINTS,
                laps: int = LOITER_LAPS) -> Path:
    """A polygon of ``points`` vertices per lap on the circle around ``center``, ``laps`` laps,
    starting at ``start_angle`` [rad, CCW from east]."""
    sign = 1.0 if direction == "ccw" else -1.0
    k = np.arange(points * laps + 1)
    a = start_angle + sign * 2.0 * math.pi * k / points
    cx, cy = float(center[0]), float(center[1])
    return Path(np.column_stack([cx + radius * np.cos(a), cy + radius * np.sin(a)]), "loiter")


class MissionEnd:
    """The end-of-mission behaviour of one controller node (see the module docstring).

    ``last_waypoint()`` -> ``(x, y)`` or ``None``; ``command(ns, pose, target_state,
    target_point, wind, path)`` -> accel (the controller's own guidance on the loiter path);
    ``on_leave()`` is called when the mission is no longer complete (MPPI restores its path).
    """

    def __init__(self, node, inputs, command: Callable, last_waypoint: Callable, on_leave: Callable | None = None,
                 setpoints=None, chord_correction: bool = True):
        from std_msgs.msg import Bool  # noqa: PLC0415

        from .conventions import LATCHED_QOS  # noqa: PLC0415

        self.node, self.inputs = node, inputs
        self.command, self.last_waypoint, self.on_leave = command, last_waypoint, on_leave
        self.setpoints = setpoints
        self.chord_correction = chord_correction
        self.active = False
        self.target: VirtualTarget | None = None
        self.center = None
        self.commands = 0
        self.poses = 0                # valid poses seen while the mission is complete
        self._odom_sub = None
        self._last_ns = None
        self._msg = None
        node.create_subscription(Bool, "guidance/complete", self._on_complete, LATCHED_QOS)

    @property
    def mode(self) -> str:
        return self.node.params["on_complete"]

    # -- state ---------------------------------------------------------------
    def _on_complete(self, msg) -> None:
        if bool(msg.data) and not self.active:
            self._enter()
        elif not msg.data and self.active:
            self._leave()

    def _enter(self) -> None:
        from geometry_msgs.msg import AccelStamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415

        from .conventions import STREAM_QOS  # noqa: PLC0415

        self.active = True
        self.target, self._last_ns = None, None
        self._msg = AccelStamped()
        self._msg.header.frame_id = self.inputs._cmd.header.frame_id
        mode = self.mode
        what = {"loiter": f"loitering at {self.node.params['loiter_radius']:g} m around the last waypoint",
                "zero": "commanding zero lateral acceleration", "stop": "publishing no commands"}[mode]
        self.node.get_logger().info(f"guidance complete: {what} (on_complete: {mode})")
        if self._odom_sub is None:
            self._odom_sub = self.node.create_subscription(Odometry, "odom", self._on_odom, STREAM_QOS)
        # The pose that completed the mission got no target (and no command) yet: answer it now, so a
        # lockstep simulator flying on does not wait out its command_timeout.
        for ns, slot in reversed(self.inputs.sync.pending()):
            if slot[0] is not None and (self.inputs.last_ns is None or ns > self.inputs.last_ns):
                if mode != "stop":
                    self._answer(ns, slot[0])
                break

    def _leave(self) -> None:
        self.active = False
        self.target = None
        if self._odom_sub is not None:
            self.node.destroy_subscription(self._odom_sub)
            self._odom_sub = None
        self.node.get_logger().info("new mission: end-of-mission behaviour off")
        if self.on_leave is not None:
            self.on_leave()

    # -- commands ------------------------------------------------------------
    def _on_odom(self, msg) -> None:
        if not self.active:
            return
        got = self.node.odom_input(msg, self._last_ns)
        if got is None:
            return
        ns, verdict = got
        self.poses += 1
        if self.mode == "stop":
            return
        if verdict == "repeat" or (self._last_ns is not None and ns <= self._last_ns):
            if ns == self._last_ns:
                self.inputs.pub.publish(self._msg)  # a republished state: the same command again
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        from .conversions import quaternion_to_yaw  # noqa: PLC0415

        self._answer(ns, (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)))

    def _answer(self, ns: int, pose) -> None:
        self._last_ns = ns
        mode = self.mode
        if mode == "zero":
            accel = 0.0
        else:
            accel = self._loiter(ns, pose)
            if accel is None:
                return
            from .inputs import PENDING  # noqa: PLC0415

            if accel is PENDING:
                return  # a real-time worker solves it: :meth:`publish` follows
        self.publish(ns, accel, pose[2])

    def publish(self, ns: int, accel: float, yaw: float) -> None:
        """The command answering the pose ``ns`` after the mission (and its setpoints)."""
        if not self.active:
            return
        if not math.isfinite(accel):
            accel = 0.0
        m = self._msg
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        m.accel.linear.y = float(accel)
        self.inputs.pub.publish(m)
        self.commands += 1
        if self.setpoints is not None:
            self.setpoints.publish(ns, accel, yaw)

    def _loiter(self, ns: int, pose):
        if self.target is None:
            c = self.last_waypoint()
            if c is None:
                return 0.0  # no path known: wings level
            la = self.node.params["look_ahead"]
            d = self.node.params["loiter_direction"]
            r = self.node.params["loiter_radius"]
            path = loiter_path(c, target_circle_radius(r, la) if self.chord_correction else r, pose[2], d)
            self.center = (float(c[0]), float(c[1]))
            self.target = VirtualTarget(path, la)
        vt = self.target
        st = vt.update(pose[0], pose[1])
        if st.seg >= LOITER_POINTS:  # one lap on: the same point one lap back (the polygon repeats)
            vt.state = st = TargetState(st.seg - LOITER_POINTS, st.s)
        wind = getattr(self.inputs, "_last_wind", None) or (0.0, 0.0)
        return self.command(ns, pose, st, vt.point, wind, vt.path)

    def health_values(self) -> dict:
        if not self.active:
            return {}
        v = {"on_complete": self.mode, "end_commands": self.commands}
        if self.center is not None:
            v["loiter_center"] = f"({self.center[0]:.3f}, {self.center[1]:.3f})"
        return v
