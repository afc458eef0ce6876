"""The CPU fleet's per-vehicle MPPI (``backend: jit``): each vehicle its own full MPPI on the fused CPU kernel.

Vehicle ``i`` flies the commands of a single jit controller with seed ``seed + i``, every setting included (the
cost-to-go term with its own grid worker process, started with its MPPI; the re-warm; the plan's margin). One
vehicle's kernel already uses every core, so the vehicles of a tick are solved one after the other.
"""

from __future__ import annotations

import numpy as np

from ..core.path import TargetState


class JitVehicles:
    """Every vehicle's MPPI (built when its first path arrives) and its last result (its optimal path)."""

    def __init__(self, fleet, n: int):
        self.fleet = fleet
        self._m = [None] * n
        self.results = {}       # vehicle index -> its last MPPIResult

    def mppi(self, i: int):
        """Vehicle ``i``'s MPPI (built on first use: seed + i, the fleet's settings)."""
        m = self._m[i]
        if m is None:
            from ..core.mppi import MPPI  # noqa: PLC0415

            n, v = self.fleet.node, self.fleet.vehicles[i]
            m = MPPI(n.config, n.cost, v.path, n.params["airspeed"], n.params["look_ahead"], device="cpu",
                     seed=v.seed, backend="jit", cost_to_go_mode="worker")
            self._m[i] = m
        return m

    def update_config(self, config, cost, airspeed: float, look_ahead: float) -> None:
        """New tunables for every vehicle built so far (as the single controller's ``_apply``)."""
        for m in self._m:
            if m is not None:
                m.update_config(config, cost)
                m.airspeed, m.look_ahead = airspeed, look_ahead

    def reset(self, i: int) -> None:
        if self._m[i] is not None:
            self._m[i].reset()

    def group(self, path) -> "JitGroup":
        return JitGroup(self, path)

    def close(self) -> None:
        """Stop the vehicles' cost-to-go workers."""
        for m in self._m:
            if m is not None:
                m.close()


class JitGroup:
    """The solver of one path: the vehicles' own MPPI, one after the other, with the batched solvers'
    ``command`` interface."""

    def __init__(self, vehicles: JitVehicles, path):
        self.vehicles, self.path = vehicles, path

    def command(self, idx, state, seg, ss, wind, first=False):
        accel, ess = np.empty(len(idx)), np.empty(len(idx))
        now = self.vehicles.fleet.node.get_clock().now().nanoseconds * 1e-9   # the cost-to-go's clock, as the node's
        for k, i in enumerate(idx):
            m = self.vehicles.mppi(int(i))
            if m.path is not self.path:
                m.set_path(self.path)
            res = m.command(state[k], TargetState(int(seg[k]), float(ss[k])), (float(wind[k, 0]), float(wind[k, 1])),
                            now=now)
            self.vehicles.results[int(i)] = res
            accel[k], ess[k] = res.accel, res.ess
        return accel, ess
