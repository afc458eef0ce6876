"""Fleet mode: one vehicle's time base is its own (docs/NODES.md, "Fleet mode"). When uav2's odometry
source restarts on another base (here: its stamps move from the simulators' 10-ms grid to the wall
clock, which the node adopts at once), uav2 alone is reset; uav1's commands are those of the flight
without the restart, bit for bit, and no pose of uav1 is dropped."""

from __future__ import annotations

import time

import numpy as np

from ros_fixtures import RosHarness, params  # noqa: I001

from test_fleet import BASE, Driver, _names  # noqa: E402  (the fleet tests' lockstep driver)

from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402

K0, STEPS = 12, 42  # uav2's source restarts before step K0


def _fly(restart: bool):
    names = _names(2)
    wall = time.time_ns() // 10_000_000 * 10_000_000  # uav2's new base: the wall clock (the node clock)

    def stamp(i, k):
        return wall + (k + 1) * 10_000_000 if restart and i == 1 and k >= K0 else (k + 1) * 10_000_000

    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **BASE))
        got = Driver(h, names).fly(STEPS, stamp=stamp)
        f = node.fleet
        resets = {v.name: v.view.time_base_resets for v in f.vehicles}
        counts = dict(node.counters.counts)
        return got, resets, counts, node.time_base_resets


def test_one_vehicles_time_base_change_resets_that_vehicle_only():
    ref, ref_resets, _, _ = _fly(False)
    got, resets, counts, node_resets = _fly(True)
    assert ref_resets == {"uav1": 0, "uav2": 0}
    assert resets == {"uav1": 0, "uav2": 1} and node_resets == 0, (resets, node_resets)
    assert counts.get("time_base_reset") == 1
    a, b = np.array(got["uav1"]), np.array(ref["uav1"])
    assert a.shape == b.shape == (STEPS,)
    np.testing.assert_array_equal(a, b)          # uav1 never noticed
    assert np.abs(np.array(got["uav2"][K0:]) - np.array(ref["uav2"][K0:])).max() > 1e-6  # uav2 cold-started
