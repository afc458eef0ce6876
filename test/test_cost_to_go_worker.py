"""The cost-to-go worker under faults, and the one provider that every size of a real-time controller shares.

A worker killed with SIGKILL is reaped and replaced, and the next path gets its grid; a stopped worker
(SIGSTOP) holding a job is reported (WARN after ``job_warn``, ERROR after ``job_timeout``), killed,
reaped and replaced, and the job's grid arrives from the replacement. ``deadline_policy: adapt`` flies its
reduced sizes on the controller's own provider: one grid, computed in the worker, never in the solve thread.
Small grids (a few thousand cells: milliseconds a grid) and short bounds keep every test to seconds.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest

import mppi_guidance_ros.core.cost_to_go as ctg_module
from mppi_guidance_ros.core.cost_to_go import CostToGoSettings, ValueGrid
from mppi_guidance_ros.core.value_provider import STATUS_LEVEL, ValueProvider
from mppi_guidance_ros.core.value_worker import WorkerLimits

V, A, R_LA = 10.0, 30.0, 5.0
LINE = np.array([[0.0, 0.0], [20.0, 0.0]])
OTHER = np.array([[0.0, 0.0], [0.0, 20.0]])
SMALL = CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0, settle=0.0)   # 29 x 9 x 12 cells for LINE
WIND = (1.0, 0.0)


def zombie_or_alive(pid: int) -> bool:
    """Whether ``pid`` still has a process table entry (running, stopped, or a zombie not reaped)."""
    return os.path.exists(f"/proc/{pid}")


def fly_until_grid(p, waypoints, t: float, timeout: float = 15.0, watch=None):
    """Update ``p`` every 20 ms (caller's clock from ``t``) until the grid of ``waypoints`` is handed out;
    ``watch(p)`` is called after every update. Returns the grid and the clock."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        g = p.update(waypoints, WIND, t)
        if watch is not None:
            watch(p)
        if isinstance(g, ValueGrid) and np.array_equal(g.waypoints, waypoints):
            return g, t
        t += 0.02
        time.sleep(0.02)
    raise AssertionError(f"no grid within {timeout} s: {p.status()}")


def test_a_killed_worker_is_reaped_and_replaced_and_the_next_path_gets_its_grid():
    p = ValueProvider(SMALL, V, A, R_LA, mode="worker")
    pids = []
    try:
        _, t = fly_until_grid(p, LINE, 0.0)
        pid = p.worker.pid
        pids.append(pid)
        os.kill(pid, signal.SIGKILL)          # mid-flight, the worker idle between two grids
        deadline = time.monotonic() + 5.0
        while zombie_or_alive(pid) and time.monotonic() < deadline:
            t += 0.02
            p.update(LINE, WIND, t)           # the control loop goes on: the provider notices and reaps
            time.sleep(0.02)
        assert not zombie_or_alive(pid), "the killed worker was never reaped (a zombie)"
        g, t = fly_until_grid(p, OTHER, t)    # a new path: the replacement computes its grid
        assert p.worker.pid not in (None, pid) and p.status()[0] == "ok", p.status()
        pids.append(p.worker.pid)
        assert g.wind == WIND and p.requests == 2
    finally:
        p.close()
    deadline = time.monotonic() + 5.0
    while any(zombie_or_alive(q) for q in pids) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not any(zombie_or_alive(q) for q in pids)


def test_a_stopped_worker_is_reported_warn_then_error_then_replaced_and_the_path_gets_its_grid():
    limits = WorkerLimits(job_warn=0.5, job_timeout=1.5)
    p = ValueProvider(SMALL, V, A, R_LA, mode="worker", limits=limits)
    pid = None
    try:
        _, t = fly_until_grid(p, LINE, 0.0)
        pid = p.worker.pid
        os.kill(pid, signal.SIGSTOP)
        seen = []   # (seconds since the new path, diagnostic level, message) at every change of level
        t0 = time.monotonic()

        def watch(pr):
            level, msg = pr.status()
            lv = STATUS_LEVEL.get(level, 0)
            if not seen or seen[-1][1] != lv:
                seen.append((time.monotonic() - t0, lv, msg))

        fly_until_grid(p, OTHER, t, timeout=10.0, watch=watch)
        levels = [lv for _, lv, _ in seen]
        assert levels[:3] == [0, 1, 2], seen               # computing (OK), then WARN, then ERROR
        (t_warn, _, warn), (t_err, _, err) = seen[1], seen[2]
        assert limits.job_warn <= t_warn < limits.job_timeout and "0.5 s" in warn, seen
        # (read between the timeout and the poll that acts on it, the worker is "replacing"; after it, "replaced")
        assert limits.job_timeout <= t_err < limits.job_timeout + 2.0, seen
        assert "replacing" in err or "replaced" in err, seen
        assert p.worker.pid not in (None, pid) and p.status()[0] == "ok", p.status()
        deadline = time.monotonic() + 5.0
        while zombie_or_alive(pid) and time.monotonic() < deadline:
            p.update(OTHER, WIND, t)
            time.sleep(0.02)
        assert not zombie_or_alive(pid), "the stopped worker was not killed and reaped"
    finally:
        if pid is not None and zombie_or_alive(pid):
            os.kill(pid, signal.SIGKILL)       # our own child, left stopped by a failing test
        p.close()


def test_a_worker_that_dies_with_every_job_is_given_up_after_its_respawns_as_an_error():
    limits = WorkerLimits(respawns=2, backoff=0.05)
    p = ValueProvider(SMALL, V, A, R_LA, mode="worker", limits=limits)
    try:
        _, t = fly_until_grid(p, LINE, 0.0)
        killed = set()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 15.0:
            g = p.update(OTHER, WIND, t)
            pid = p.worker.pid
            if pid is not None and pid not in killed and p.worker.busy:
                os.kill(pid, signal.SIGKILL)   # every worker dies with the job it holds
                killed.add(pid)
            if g is None:
                break
            t += 0.02
            time.sleep(0.02)
        level, msg = p.status()
        assert g is None and len(killed) == 3 and level == "failed" and STATUS_LEVEL[level] == 2, (level, msg, killed)
        assert "2 replacements" in msg, msg
    finally:
        p.close()


# --------------------------------------------------------------------------- adapt's sizes (a real-time node)
def test_adapts_reduced_sizes_fly_the_controllers_one_provider_and_never_compute_a_grid_in_the_solve_thread(
        monkeypatch):
    from ros_fixtures import ControllerRig, RosHarness, diag_status, diag_values, make_odom, make_point, params

    from mppi_guidance_ros.core.mppi import MPPI
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode

    in_process = []
    grid_fn = ctg_module.value_grid

    def recording(*args, **kw):   # the worker process has its own, unpatched module
        in_process.append(threading.current_thread().name)
        return grid_fn(*args, **kw)

    monkeypatch.setattr(ctg_module, "value_grid", recording)
    command = MPPI.command

    def slowed(self, *args, **kw):   # 40 us a sample: 41 ms at K = 1024 against a 12-ms budget
        t0 = time.perf_counter()
        time.sleep(40e-6 * self.config.samples)
        res = command(self, *args, **kw)
        res.solve_time_s = time.perf_counter() - t0
        return res

    monkeypatch.setattr(MPPI, "command", slowed)
    over = params(samples=1024, horizon=10, warmup_iterations=1, device="cpu", backend="array", mode="realtime",
                  use_sim_time=False, diagnostics_period=0.2, control_dt=0.02, deadline_policy="adapt",
                  min_samples=64, **{"cost.type": "robust", "cost.cost_to_go": 3.0, "cost.cost_to_go_cell": 1.0,
                                     "cost.cost_to_go_heading_cell": 30.0})
    with RosHarness() as h:
        rig = ControllerRig(h, MppiControllerNode, over)
        node = rig.node
        h.spin_until(lambda: node.rt.t_iter_full is not None, timeout=10.0, what="the start-up measurement")
        provider = node.mppi.cost_to_go
        assert provider is not None and provider.mode == "worker"
        k = 0

        def fly(until, seconds):
            nonlocal k
            end, nxt = time.monotonic() + seconds, time.monotonic()
            while time.monotonic() < end and not until():
                if time.monotonic() >= nxt:
                    ns = node.get_clock().now().nanoseconds
                    d = 0.07 * k
                    rig.po.publish(make_odom(ns, d, d, math.pi / 4))
                    rig.pt.publish(make_point(ns, d + 3.5, d + 3.5))
                    k += 1
                    nxt += 0.01
                h.executor.spin_once(timeout_sec=0.002)

        def flying_on_the_grid():
            a = node.rt.active
            return (provider.grid is not None and a is not None and a is not node.mppi
                    and a.value_grid is provider.grid and node.solves > 10)

        fly(flying_on_the_grid, 15.0)
        assert node.rt.instances and node.rt.adapter.level[0] < 1024, node.rt.adapter.level
        assert all(inst.cost_to_go is provider for inst in node.rt.instances.values())
        assert flying_on_the_grid(), (provider.status(), node.solves)   # the reduced size flies the same grid
        fly(lambda: "grid for wind" in diag_values(diag_status(rig.diags, node.get_name())).get("cost_to_go", ""),
            5.0)
        vals = diag_values(diag_status(rig.diags, node.get_name()))
        assert vals.get("cost_to_go", "").startswith("cost-to-go: grid for wind"), vals.get("cost_to_go")
        assert provider.requests == 1 and not in_process, (provider.requests, in_process)


def test_closing_a_stopped_worker_does_not_wait_for_it():
    from mppi_guidance_ros.core.value_worker import GridWorker, SupervisedWorker

    w = SupervisedWorker()
    assert w.wait_ready(30.0)
    proc = w.process
    os.kill(proc.pid, signal.SIGSTOP)     # a SIGTERM alone stays pending in a stopped process
    t0 = time.monotonic()
    w.close()
    assert time.monotonic() - t0 < 2.0 and proc.returncode is not None
    g = GridWorker()
    assert g.wait_ready(30.0)
    os.kill(g.process.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    g.close()
    assert time.monotonic() - t0 < 2.0 and g.process.returncode is not None


def test_in_worker_mode_the_window_after_a_hairpin_is_computed_while_the_first_is_flown():
    """The node's worker: once the first leg's grid (its window ends at the vertex) is in, the second leg's is
    computed while the target is still far from the vertex, held, and handed over 2 R_la before it."""
    hairpin = np.array([[0.0, 0.0], [40.0, 0.0], [0.0, 12.0]])
    p = ValueProvider(SMALL, V, A, R_LA, mode="worker")
    try:
        t, arc, first = 0.0, 0.0, None
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20.0 and p.next is None:
            g = p.update(hairpin, WIND, t, arc)
            if first is None and isinstance(g, ValueGrid):
                first = g
            t += 0.02
            time.sleep(0.02)
        assert first is not None and first.window.turn and p.grid is first, p.status()
        assert p.next is not None and p.next.window.start == pytest.approx(40.0, abs=0.5)
        handover = first.window.handover
        assert p.update(hairpin, WIND, t, handover - 0.5) is first
        assert p.update(hairpin, WIND, t + 0.02, handover + 0.1) is not first
        assert p.grid.window.start == pytest.approx(40.0, abs=0.5) and p.next is None
    finally:
        p.close()
