"""``npfg_guidance``: nonlinear path-following guidance with bearing feasibility (core :class:`NPFG`;
Stastny and Siegwart, IROS 2019), a wind-aware baseline built for winds up to and beyond the
airspeed.

Subscribes ``odom``, ``path`` (transient-local: the track is measured from the segment that
carries the virtual target; when the target waits and the vehicle is past it, the leg ends at
the target), ``virtual_target`` and, with ``use_wind_estimate``,
``wind/estimate``; publishes ``cmd/lateral_accel`` (AccelStamped in ``base_link``,
``accel.linear.y`` = a_yB [m/s^2], stamped with the pose it answers) for every pose whose target
(and estimate) of the same stamp have arrived, and ``/diagnostics`` with the bearing feasibility,
the signed track error, the track-error bound and the (advisory) airspeed reference. Poses that
come before the first path wait for it (``waiting_for_path``). Stale odometry (``odom_timeout``)
-> zero command and diagnostics ERROR; a stale estimate -> the last one, then no wind. After
``guidance/complete`` the ``on_complete`` behaviour of the other controllers (nodes/mission_end.py:
``loiter`` -- the same NPFG law following the loiter polygon of ``loiter_radius`` around the last
waypoint, with its own virtual target -- ``zero`` or ``stop``); with ``publish_setpoints`` also
``cmd/yaw_rate``, ``cmd/bank_angle`` and ``cmd/roll_setpoint`` (nodes/outputs.py).
"""

from __future__ import annotations

from nav_msgs.msg import Path as PathMsg

from ..core.validation import ConfigError
from ..core.limits import lo_hi
from ..core.npfg import NPFG, NPFGConfig
from ..core.path import TargetTracker
from .base import main_for
from .baseline_node import BaselineGuidanceNode
from .conventions import BASE_FRAME, LATCHED_QOS, LOCATE_TOL, MAP_FRAME
from .diagnostics import DIAG_WARN
from .mission_end import mission_end_specs
from .outputs import setpoint_specs
from .params import ParameterSet, ParamSpec, frame_spec, timeout_specs
from .virtual_target import path_from_wire


def npfg_specs() -> list[ParamSpec]:
    d = NPFGConfig()
    return [
        ParamSpec("period", d.period, "period T of the lateral law (k_p = 4 pi zeta / T)", "s", 0.01, 1000.0),
        ParamSpec("damping", d.damping, "damping zeta", "", 0.01, 10.0),
        ParamSpec("approach_time", d.approach_time, "time T_b of the track-error bound e_b = T_b * ground speed "
                  "(0: damping * period, which makes T and zeta the period and damping of the track error)", "s",
                  0.0, 1000.0),
        ParamSpec("ground_speed_floor", d.ground_speed_floor, "ground speed below which e_b stops shrinking "
                  "linearly (e_b = T_b (v_g^2 + floor^2) / (2 floor))", "m/s", 0.01, 1000.0),
        ParamSpec("feasibility_buffer", d.feasibility_buffer, "bearing-feasibility buffer d_lambda (wind ratio; "
                  "lower barrier 1 + (lambda_co - 2) d_lambda)", "", 1e-3, 0.999),
        ParamSpec("min_ground_speed", d.min_ground_speed, "minimum forward ground speed (advisory airspeed "
                  "reference)", "m/s", 0.0, 1000.0),
        ParamSpec("track_keeping_speed", d.track_keeping_speed, "forward ground speed demanded at the track-error "
                  "bound (advisory airspeed reference)", "m/s", 0.0, 1000.0),
        ParamSpec("airspeed_max", d.airspeed_max, "cap of the airspeed reference (0: the airspeed)", "m/s",
                  *lo_hi("max_wind")),
        ParamSpec("look_ahead", 5.0, "look-ahead distance R_la of the virtual target (when the vehicle is farther "
                  "the target waits, and a leg flown past it ends there)", "m", *lo_hi("look_ahead")),
        ParamSpec("airspeed", 10.0, "airspeed V", "m/s", *lo_hi("airspeed")),
        ParamSpec("a_max", 30.0, "lateral-acceleration limit", "m/s^2", *lo_hi("a_max")),
        ParamSpec("use_wind_estimate", False, "subscribe wind/estimate (else no wind)", "", read_only=True),
        ParamSpec("max_wind", 0.0, "reject wind estimates faster than this (0: twice the airspeed)", "m/s",
                  *lo_hi("max_wind")),
        frame_spec("map_frame", MAP_FRAME, "expected frame of odom, path, virtual_target and wind", read_only=True),
        frame_spec("base_frame", BASE_FRAME, "frame of the command", read_only=True),
        ParamSpec("diagnostics_period", 1.0, "period of /diagnostics (stamp time)", "s", 0.01, 3600.0),
    ] + mission_end_specs() + setpoint_specs() + timeout_specs(use_wind=True)


_CFG_KEYS = ("period", "damping", "approach_time", "ground_speed_floor", "feasibility_buffer", "min_ground_speed",
             "track_keeping_speed", "airspeed_max")


class NpfgGuidanceNode(BaselineGuidanceNode):
    NODE_NAME = "npfg_guidance"

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.config: NPFGConfig | None = None
        self.guidance: NPFG | None = None
        self.path = None
        self.tracker = None           # the target's (segment, s), recovered from its points
        self._pending = None
        self.params = ParameterSet(self, npfg_specs(), self._apply)
        self.warn_unknown_parameters()
        self._loiter = None           # (loiter path, its NPFG)
        self.wire_inputs(self._on_inputs, self.params["use_wind_estimate"], self._max_wind, self._loiter_command,
                         self._last_waypoint)
        self.create_subscription(PathMsg, "path", self._on_path, LATCHED_QOS, raw=True)  # size checked unread
        self._last = None

    def _apply(self, v: dict, changed: set) -> None:
        self.config = NPFGConfig.from_dict({k: v[k] for k in _CFG_KEYS}, "npfg")
        if getattr(self, "tracker", None) is not None:
            self.tracker.look_ahead = v["look_ahead"]
        if self.path is not None:
            self.guidance = NPFG(self.path, v["airspeed"], v["a_max"], self.config, v["look_ahead"])
        self._loiter = None

    def _on_path(self, msg) -> None:
        try:
            path = path_from_wire(msg, self.params["map_frame"], "path")
        except ConfigError as exc:
            self.counters.bump("path_rejected", f"{exc}; keeping the current path")
            return
        self.path = path
        self.tracker = TargetTracker(path, self.params["look_ahead"], LOCATE_TOL)
        self.guidance = NPFG(path, self.params["airspeed"], self.params["a_max"], self.config,
                             self.params["look_ahead"])
        if self._pending is not None:
            ns, got = self._pending
            self._pending = None
            self.inputs.process(ns, got)

    def _on_inputs(self, ns, pose, target, wind):
        if self.guidance is None:
            self._pending = (ns, [pose, target, wind])
            self.counters.bump("waiting_for_path")
            return None
        # (segment, s) by the section 2.2 rule from the last state, checked against the point
        # (a point alone is ambiguous where the path overlaps or crosses itself)
        ts, how = self.tracker.follow(pose[0], pose[1], target[0], target[1])
        if how == "relocated":
            self.counters.bump("target_relocated", f"virtual_target: ({target[0]}, {target[1]}) is not ahead of the "
                               f"tracked target on the path; relocated to segment {ts.seg}, s={ts.s:.3f} m")
        out = self.guidance.update(pose[0], pose[1], pose[2], ts.seg, wind, ts.s)
        self._last = out
        return self.commanded(out.accel)

    def _loiter_command(self, ns, pose, target, point, wind, path):
        """End of mission (nodes/mission_end.py): NPFG on the loiter polygon, the target's segment
        its active leg."""
        if self._loiter is None or self._loiter[0] is not path:
            p = self.params
            self._loiter = (path, NPFG(path, p["airspeed"], p["a_max"], self.config, p["look_ahead"]))
        return self._loiter[1].update(pose[0], pose[1], pose[2], target.seg, wind, target.s).accel

    def health(self):
        level, message, values = super().health()
        if self.path is None:
            level, message = max(level, DIAG_WARN), (message + "; " if message != "ok" else "") + "no path yet"
        if self._last is not None:
            o = self._last
            values.update(accel=o.accel, bearing_feasibility=o.feasibility, track_error=o.track_error,
                          track_error_bound=o.track_error_bound, airspeed_ref=o.airspeed_ref)
        return level, message, values


main = main_for(NpfgGuidanceNode)

if __name__ == "__main__":
    main()
