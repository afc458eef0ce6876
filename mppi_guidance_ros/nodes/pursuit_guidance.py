"""``pursuit_guidance``: pursuit guidance with optimal error dynamics (core
:class:`PursuitGuidance`, paper eq. 9), the baseline.

Subscribes ``odom`` and ``virtual_target``; publishes ``cmd/lateral_accel``
(AccelStamped in ``base_link``, ``accel.linear.y`` = a_yB [m/s^2], stamped with the pose
it answers) for every pose whose target has arrived.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray

from ..core.pursuit import PursuitGuidance
from .common import (BASE_FRAME, DIAGNOSTICS_QOS, DIAG_OK, DIAG_WARN, MAP_FRAME, Counters, GuidanceInputs,
    GuidanceNode, ParamSpec, ParameterSet, diagnostic_array, diagnostic_status, main_for)


def pursuit_specs() -> list[ParamSpec]:
    return [
        ParamSpec("gain", 2.0, "pursuit gain k of eq. 9", "", 1e-3, 1e3),
        ParamSpec("look_ahead", 5.0, "look-ahead distance R_la (t_go = R_la / V)", "m", 1e-3, 1e5),
        ParamSpec("airspeed", 10.0, "airspeed V", "m/s", 0.1, 1000.0),
        ParamSpec("a_max", 30.0, "lateral-acceleration limit", "m/s^2", 0.01, 1000.0),
        ParamSpec("map_frame", MAP_FRAME, "expected frame of odom and virtual_target", "", read_only=True),
        ParamSpec("base_frame", BASE_FRAME, "frame of the command", "", read_only=True),
        ParamSpec("diagnostics_period", 1.0, "period of /diagnostics (stamp time)", "s", 0.01, 3600.0),
    ]


class PursuitGuidanceNode(GuidanceNode):
    NODE_NAME = "pursuit_guidance"

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.counters = Counters(self)
        self.guidance: PursuitGuidance | None = None
        self.params = ParameterSet(self, pursuit_specs(), self._apply)
        p = self.params
        self.inputs = GuidanceInputs(self, self._on_inputs, False, p["map_frame"], p["base_frame"],
                                     lambda: float("inf"))
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._last_diag_ns = None
        self.commands = 0

    def _apply(self, v: dict, changed: set) -> None:
        self.guidance = PursuitGuidance(v["gain"], v["airspeed"], v["look_ahead"], v["a_max"])

    def _on_inputs(self, ns, pose, target, wind):
        a = self.guidance.command(pose[0], pose[1], pose[2], target[0], target[1])
        self.commands += 1
        period = int(self.params["diagnostics_period"] * 1e9)
        if self._last_diag_ns is None or ns - self._last_diag_ns >= period:
            self._last_diag_ns = ns
            if self.diag_pub.get_subscription_count():
                values = {"accel": a, "commands": self.commands}
                values.update(self.inputs.ages())
                values.update({f"count.{k}": c for k, c in sorted(self.counters.counts.items())})
                bad = bool(self.counters.counts)
                self.diag_pub.publish(diagnostic_array(self, ns, [diagnostic_status(
                    self, DIAG_WARN if bad else DIAG_OK, "inputs rejected" if bad else "ok", values)]))
        return a


main = main_for(PursuitGuidanceNode)

if __name__ == "__main__":
    main()
