"""What the classical guidance-law nodes share (pursuit, L1, NPFG): staleness polling, the wind bound,
diagnostics, and the end-of-mission behaviour and setpoint outputs of ``mppi_controller``."""

from __future__ import annotations

from .base import GuidanceNode


class BaselineGuidanceNode(GuidanceNode):
    """A node that answers each pose of its :class:`GuidanceInputs` (``self.inputs``) with one
    command of a guidance law; subclasses call :meth:`commanded` with each command."""

    commands = 0
    _last_accel = None
    mission_end = None
    path = None

    def commanded(self, accel: float) -> float:
        self.commands += 1
        self._last_accel = accel
        return accel

    def on_deactivating(self) -> None:
        """Deactivate: one zero command (wings level) before the outputs stop."""
        self.inputs.command_zero()

    def _max_wind(self) -> float:
        """Wind estimates faster than ``max_wind`` (0: twice the airspeed) are rejected."""
        m = self.params["max_wind"]
        return m if m > 0 else 2.0 * self.params["airspeed"]

    def wire_inputs(self, on_inputs, use_wind: bool, max_wind, loiter_command, last_waypoint):
        """``self.inputs`` (:class:`GuidanceInputs`) answering with ``on_inputs``, plus what
        ``pursuit_guidance`` and ``mppi_controller`` have: the setpoint outputs
        (``publish_setpoints``, nodes/outputs.py) and the end of mission (``on_complete``,
        nodes/mission_end.py) with ``loiter_command(ns, pose, target_state, target_point, wind,
        loiter_path)`` -- the node's own law on the loiter polygon. The laws here fly onto the
        target's circle itself (as pursuit guidance does), so the circle is ``loiter_radius``."""
        from .inputs import GuidanceInputs  # noqa: PLC0415
        from .mission_end import MissionEnd  # noqa: PLC0415
        from .outputs import SetpointOutputs  # noqa: PLC0415

        p = self.params
        self.setpoints = SetpointOutputs(self, lambda: self.params["airspeed"], p["map_frame"], p["base_frame"])
        self.inputs = GuidanceInputs(self, self.setpoints.wrap(on_inputs), use_wind, p["map_frame"],
                                     p["base_frame"], max_wind)
        self.mission_end = MissionEnd(self, self.inputs, loiter_command, last_waypoint, setpoints=self.setpoints,
                                      chord_correction=False)
        return self.inputs

    def subscribe_path(self) -> None:
        """``path`` (transient-local; its size checked before it is read): :meth:`_on_path`."""
        from .path_input import PathInput  # noqa: PLC0415

        self.path = None
        self.path_input = PathInput(self, "path", self._on_path, lambda: self.path, raw=True)

    def _on_path(self, msg) -> None:
        """The path, for the end of mission (the loiter circle is around its last waypoint); a
        malformed one is refused with the reason and the current one kept."""
        from ..core.validation import ConfigError  # noqa: PLC0415
        from .virtual_target import path_from_wire  # noqa: PLC0415

        try:
            self.path = path_from_wire(msg, self.params["map_frame"], "path")
        except ConfigError as exc:
            self.counters.bump("path_rejected", f"{exc}; keeping the current path")

    def _last_waypoint(self):
        return None if self.path is None else self.path.waypoints[-1]

    def watchdog(self) -> None:
        self.inputs.watchdog()

    def health(self):
        level, message, values = self.inputs.health()
        values = {"commands": self.commands, **values}
        if self._last_accel is not None:
            values["accel"] = self._last_accel
        if self.mission_end is not None:
            values.update(self.mission_end.health_values())
        return level, message, values
