"""``ndo_estimator``: the wind disturbance observer (core :class:`DisturbanceObserver`, eq. 14).

Subscribes ``odom``; publishes ``wind/estimate`` (Vector3Stamped in ``map``, stamped with
the pose it was computed from). The observer updates on every odometry message; the
first message initialises it with a zero estimate (as the core engine does). A repeated
stamp republishes the last estimate without updating; a stamp going backwards, a
non-finite pose or a bad quaternion is rejected and counted, keeping the last good state.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry

from ..core.observer import DisturbanceObserver
from .common import (DIAGNOSTICS_QOS, DIAG_OK, DIAG_WARN, MAP_FRAME, STREAM_QOS, Counters, GuidanceNode,
    ParamSpec, ParameterSet, diagnostic_array, diagnostic_status, main_for, quaternion_error, quaternion_to_yaw,
    stamp_ns)


def ndo_specs() -> list[ParamSpec]:
    return [
        ParamSpec("gain_x", 20.0, "observer gain l_x (convergence rate, east)", "1/s", 1e-3, 1e4),
        ParamSpec("gain_y", 20.0, "observer gain l_y (convergence rate, north)", "1/s", 1e-3, 1e4),
        ParamSpec("airspeed", 10.0, "airspeed V of the vehicle", "m/s", 0.1, 1000.0),
        ParamSpec("stamp_period", 0.0, "if > 0, observation times are snapped to whole multiples of this "
                  "(set it to the simulator's sim_dt for a time base bit-identical to steps * sim_dt)", "s",
                  0.0, 10.0),
        ParamSpec("map_frame", MAP_FRAME, "expected frame of odom and of the estimate", ""),
        ParamSpec("diagnostics_period", 1.0, "period of /diagnostics (stamp time)", "s", 0.01, 3600.0),
    ]


class NdoEstimatorNode(GuidanceNode):
    NODE_NAME = "ndo_estimator"

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.counters = Counters(self)
        self.ndo: DisturbanceObserver | None = None
        self._last_ns = None
        self.params = ParameterSet(self, ndo_specs(), self._apply)
        self.pub = self.create_publisher(Vector3Stamped, "wind/estimate", STREAM_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.create_subscription(Odometry, "odom", self._on_odom, STREAM_QOS)
        self._msg = Vector3Stamped()
        self._last_diag_ns = None

    def _apply(self, v: dict, changed: set) -> None:
        new = DisturbanceObserver(v["airspeed"], v["gain_x"], v["gain_y"])
        if self.ndo is not None and self.ndo.initialised:
            # Keep the current estimate and last measurement across a gain change.
            x, y, psi, t = self.ndo._last
            new.reset(x, y, psi, t, estimate=self.ndo.estimate())
        self.ndo = new

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        x, y = p.x, p.y
        q = msg.pose.pose.orientation
        err = None
        if not (math.isfinite(x) and math.isfinite(y)):
            err = f"odom: pose.position=({x}, {y}) is not finite"
        elif msg.header.frame_id != self.params["map_frame"]:
            err = f"odom: frame_id {msg.header.frame_id!r} is not {self.params['map_frame']!r}"
        else:
            err = quaternion_error(q)
        if err:
            self.counters.bump("odom_rejected", err + "; ignored")
            return
        ns = stamp_ns(msg.header.stamp)
        if self._last_ns is not None:
            if ns == self._last_ns:
                self._publish(ns, msg.header.frame_id)  # a republished state: same answer
                return
            if ns < self._last_ns:
                self.counters.bump("odom_stamp_backwards",
                                   f"odom: stamp {ns} ns is older than the last one {self._last_ns} ns; ignored")
                return
        self.ndo.update(x, y, quaternion_to_yaw(q.x, q.y, q.z, q.w), self._time(ns))
        self._last_ns = ns
        self._publish(ns, msg.header.frame_id)

    def _time(self, ns: int) -> float:
        period = self.params["stamp_period"]
        if period > 0:
            pns = int(round(period * 1e9))
            return ((ns + pns // 2) // pns) * period
        return ns / 1e9

    def _publish(self, ns: int, frame: str) -> None:
        wx, wy = self.ndo.estimate()
        m = self._msg
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        m.header.frame_id = frame
        m.vector.x = float(wx)
        m.vector.y = float(wy)
        self.pub.publish(m)
        period = int(self.params["diagnostics_period"] * 1e9)
        if self._last_diag_ns is None or ns - self._last_diag_ns >= period:
            self._last_diag_ns = ns
            if self.diag_pub.get_subscription_count():
                bad = bool(self.counters.counts)
                values = {"estimate_x": float(wx), "estimate_y": float(wy)}
                values.update({f"count.{k}": c for k, c in sorted(self.counters.counts.items())})
                st = diagnostic_status(self, DIAG_WARN if bad else DIAG_OK,
                                       "inputs rejected" if bad else "ok", values)
                self.diag_pub.publish(diagnostic_array(self, ns, [st]))

    def estimate(self) -> tuple[float, float]:
        return self.ndo.estimate()


main = main_for(NdoEstimatorNode)

if __name__ == "__main__":
    main()
