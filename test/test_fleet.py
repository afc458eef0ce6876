"""Fleet mode of mppi_controller (nodes/fleet.py): one node, several namespaced vehicles, one batched
solve per control tick, flown in lockstep against the same vehicles under separate single-vehicle
controllers (the same seeds, CPU: backend array) through the same driver."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ros_fixtures import PAPER_MPPI, RosHarness, make_odom, make_path, make_point, make_vector, params

from mppi_guidance_ros.core.dynamics import step
from mppi_guidance_ros.core.path import Path, VirtualTarget
from mppi_guidance_ros.nodes.conventions import LATCHED_QOS, STREAM_QOS
from mppi_guidance_ros.nodes.fleet_params import VEHICLE_NAME, vehicles_error
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode

V, R_LA, DT = 10.0, 5.0, 0.01
PATHS = ([(0.0, 0.0), (30.0, 0.0), (30.0, 20.0)], [(0.0, 5.0), (20.0, 25.0), (40.0, 25.0)])
BASE = dict(samples=96, horizon=15, control_dt=0.03, warmup_iterations=5, device="cpu", backend="array",
            mode="lockstep", on_complete="zero", use_wind_estimate=True, seed=7, odom_timeout=60.0,
            rewarm_wind=0.0, plan_margin=0.0, **{"cost.type": "complex"})   # odom_timeout: a stalled (loaded) process must not cold-start one side


def _start(i):
    """Vehicle i's initial pose (x, y, psi), wind (wx, wy) and path: they differ per vehicle."""
    return (1.0 * i, 0.5 * (-1) ** i, 0.1 * i), (0.5 * math.cos(i), -0.4 * math.sin(i)), PATHS[i % 2]


class Driver:
    """The vehicles' simulators and virtual targets in one loop: every step it publishes each flying
    vehicle's odom, virtual_target and wind/estimate stamped t_k, waits for every command stamped
    t_k, and integrates eqs. 1-3 with it. ``late[i]``: the step at which vehicle i starts; ``mute``:
    (vehicle, from step) that stops publishing."""

    def __init__(self, h, names):
        self.h, self.names = h, names
        from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415
        from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

        pr = h.probe
        self.cmds = {n: {} for n in names}
        self.pubs = {}
        for i, n in enumerate(names):
            self.pubs[n] = (pr.create_publisher(Odometry, f"{n}/odom", STREAM_QOS),
                            pr.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS),
                            pr.create_publisher(Vector3Stamped, f"{n}/wind/estimate", STREAM_QOS))
            pp = pr.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS)
            pp.publish(make_path(_start(i)[2]))
            self.pubs[n] += (pp,)
            pr.create_subscription(AccelStamped, f"{n}/cmd/lateral_accel",
                                   lambda m, n=n: self.cmds[n].__setitem__(
                                       m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.accel.linear.y),
                                   STREAM_QOS)

        self.st = [list(_start(i)[0]) for i in range(len(names))]
        self.vts = [VirtualTarget(Path(_start(i)[2]), R_LA) for i in range(len(names))]
        self.k = 0

    def fly(self, steps, late=None, mute=None, on_step=None, timeout=20.0, stamp=None):
        """``steps`` more steps; the commands per vehicle. ``on_step(k)`` after step k's commands;
        ``stamp(i, k)``: vehicle i's stamp at step k (default: one clock for all, (k + 1) x 10 ms)."""
        stamp = stamp or (lambda i, k: (k + 1) * 10_000_000)
        h, names, st, vts = self.h, self.names, self.st, self.vts
        late = late or [0] * len(names)
        h.spin_until(lambda: all(p.get_subscription_count() > 0 for n in names for p in self.pubs[n][:3]),
                     timeout, "the controllers' subscriptions")
        out = {n: [] for n in names}
        for k in range(self.k, self.k + steps):
            flying = [i for i in range(len(names)) if k >= late[i] and not (mute and i == mute[0] and k >= mute[1])]
            for i in flying:
                ns = stamp(i, k)
                n, (x, y, psi), w = names[i], st[i], _start(i)[1]
                vts[i].update(x, y)
                o, t, wp, _ = self.pubs[n]
                o.publish(make_odom(ns, x, y, psi))
                t.publish(make_point(ns, *vts[i].point))
                wp.publish(make_vector(ns, *w))
            h.spin_until(lambda: all(stamp(i, k) in self.cmds[names[i]] for i in flying), timeout,
                         f"the commands of step {k}")
            for i in flying:
                a = self.cmds[names[i]][stamp(i, k)]
                out[names[i]].append(a)
                w = _start(i)[1]
                st[i] = [float(v) for v in step(st[i][0], st[i][1], st[i][2], a, w[0], w[1], V, DT)]
            if on_step is not None:
                on_step(k)
        self.k += steps
        return out


def _names(n):
    return [f"uav{i + 1}" for i in range(n)]


@pytest.mark.parametrize("n, backend", [(2, "array"), (8, "array"), (3, "jit")])
def test_fleet_commands_equal_single_vehicle_controllers_with_the_same_seeds(n, backend, monkeypatch):
    """array: the batched NumPy solver against single array-backend controllers, the vehicles on two paths in one
    call; jit (the CPU default when numba imports): each vehicle's own CPU-kernel MPPI against single jit
    controllers."""
    if backend == "jit":
        pytest.importorskip("numba")
    base = {**BASE, "backend": backend}
    names, steps = _names(n), 40
    late = [0] * n
    # The last vehicle starts later: with 2 on the others' grid (in their tick, cold: a call of its own),
    # with 8 between their ticks.
    late[-1] = 3 if n == 2 else 4
    calls = []
    if backend == "array":   # the batched solver's calls: one a tick over both paths (the cold start's apart)
        from mppi_guidance_ros.core.campaign.engine import CpuBatchedMPPI  # noqa: PLC0415

        plain = CpuBatchedMPPI.command
        monkeypatch.setattr(CpuBatchedMPPI, "command", lambda s, idx, *a, **k: calls.append(len(idx)) or
                            plain(s, idx, *a, **k))
    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **base))
        assert fleet.backend == ("per-vehicle jit" if backend == "jit" else "batched array")
        per_step = []
        got = Driver(h, names).fly(steps, late, on_step=lambda k: per_step.append(fleet.fleet.ticks))
        f = fleet.fleet
        solves = [v.solves for v in f.vehicles]
        ticks, partial = f.ticks, f.partial_ticks
        if backend == "array":
            assert len(f.solvers) == 1 and len(next(iter(f.solvers.values())).path) == n   # a PathBatch, a row each
    monkeypatch.undo()
    if backend == "array":   # one call a tick (the late vehicle, cold, joins once its odometry came: its own tick)
        assert len(calls) == ticks and sum(calls) == sum(solves)
    with RosHarness() as h:
        singles = [h.add(MppiControllerNode, namespace=f"{h.ns}/{nm}",
                         parameter_overrides=params(**{**base, "seed": BASE["seed"] + i}))
                   for i, nm in enumerate(names)]
        ref = Driver(h, names).fly(steps, late)
        ref_solves = [s.solves for s in singles]
    for nm in names:
        a, b = np.array(got[nm]), np.array(ref[nm])
        assert a.shape == b.shape == ((steps - late[names.index(nm)]),)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=nm)
        assert np.abs(b).max() > 0.1   # the commands steer (not a trivial zero sequence)
    assert solves == ref_solves
    # One batched solve per control tick once every vehicle flies (before, a vehicle whose odometry has not
    # come yet is not waited for): on the grid every 3 steps from 0, and the late vehicle's from step 3 or 4;
    # nobody waited out fleet_max_wait.
    due = {k for i in range(n) for k in range(late[i], steps, 3)}
    new = np.diff(per_step)[late[-1]:]                     # calls made in steps late+1, late+2, ...
    assert list(new) == [1 if k in due else 0 for k in range(late[-1] + 1, steps)]
    assert partial == 0 and ticks >= len(due)
    assert sum(solves) > ticks



def _shipped_fleet(h, names, backend):
    """A lockstep fleet on the CPU with the node's defaults (robust: the cost-to-go term, rewarm_wind, plan_margin,
    the saturated prefixes) at small sizes."""
    kw = dict(samples=96, horizon=15, control_dt=0.03, device="cpu", backend=backend, mode="lockstep",
              on_complete="zero", use_wind_estimate=True, seed=7, odom_timeout=60.0, vehicles=names,
              fleet_max_wait=10.0, **{"cost.cost_to_go_cell": 1.0})
    node = h.add(MppiControllerNode, parameter_overrides=params(**kw))
    assert node.cost.name == "robust" and node.cost.cost_to_go == 3.0
    assert (node.config.rewarm_wind, node.config.plan_margin, node.config.saturated_prefixes) == (0.5, 0.2, 3)
    return node


def test_the_per_vehicle_jit_fleet_flies_the_shipped_controller_with_a_grid_worker_per_vehicle():
    """The node's defaults (robust: the cost-to-go term, rewarm_wind, plan_margin, the saturated prefixes) in fleet
    mode on the CPU kernel: each vehicle's own MPPI flies them, its grid computed by its own worker."""
    pytest.importorskip("numba")
    names = _names(2)
    with RosHarness() as h:
        node = _shipped_fleet(h, names, "jit")
        f = node.fleet
        assert node.backend == "per-vehicle jit"
        d = Driver(h, names)
        got = d.fly(30)
        ms = [f.jit_vehicles.mppi(i) for i in range(len(names))]
        assert all(m.cost_to_go is not None and m.cost_to_go.mode == "worker" for m in ms)
        assert ms[0].cost_to_go.worker is not ms[1].cost_to_go.worker
        # the grids arrive from the workers while the vehicles fly on (lockstep waits for the commands only)
        for _ in range(2000):
            if all(m.cost_to_go.grid is not None for m in ms):
                break
            d.fly(1)
        assert all(m.cost_to_go.grid is not None for m in ms), [m.cost_to_go.status() for m in ms]
        assert all(np.abs(got[n]).max() > 0.1 for n in names)


def test_the_batched_cpu_fleet_flies_the_shipped_controller_with_a_grid_per_vehicle():
    """The node's defaults (robust: the cost-to-go term, rewarm_wind, plan_margin, the saturated prefixes) in fleet
    mode on the batched CPU solve (backend array): every vehicle has its own grid, for its own wind estimate
    (core/mppi_steps.py FlightSteps, the single controller's rules)."""
    names = _names(2)
    with RosHarness() as h:
        node = _shipped_fleet(h, names, "array")
        d = Driver(h, names)
        got = d.fly(150)   # 1.5 s of stamps: the grids are handed out cost_to_go.delay (1 s) after the request
        steps = node.fleet._steps
        grids = [p.grid for p in steps.providers]
        assert all(g is not None for g in grids), [p.status() for p in steps.providers if p is not None]
        assert grids[0].wind != grids[1].wind and list(steps.steps) == [50, 50]
        assert all(np.abs(got[n]).max() > 0.1 for n in names)


def test_tunables_changed_in_flight_apply_to_every_vehicle_as_to_single_controllers():
    from rclpy.parameter import Parameter  # noqa: PLC0415

    names, steps = _names(3), 24
    change = [Parameter("lambda", value=50.0), Parameter("a_max", value=1.5)]

    def at(nodes):
        return lambda k: k == 10 and [n.set_parameters(change) for n in nodes]

    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **BASE))
        got = Driver(h, names).fly(steps, on_step=at([fleet]))
        assert fleet.config.lambda_ == 50.0
    with RosHarness() as h:
        singles = [h.add(MppiControllerNode, namespace=f"{h.ns}/{nm}",
                         parameter_overrides=params(**{**BASE, "seed": BASE["seed"] + i}))
                   for i, nm in enumerate(names)]
        ref = Driver(h, names).fly(steps, on_step=at(singles))
    for nm in names:
        np.testing.assert_allclose(got[nm], ref[nm], rtol=1e-9, atol=1e-9, err_msg=nm)
        assert max(abs(a) for a in got[nm][12:]) <= 1.5   # the new a_max, from the next tick (step 12) on
    assert max(abs(a) for nm in names for a in got[nm][:11]) > 1.5

def test_each_vehicle_publishes_its_plan_from_its_own_pose_on_its_optimal_path_topic():
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

    names = _names(2)
    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **BASE))
        got = {n: [] for n in names}
        for n in names:
            h.probe.create_subscription(PathMsg, f"{n}/mppi_controller/optimal_path", got[n].append, 10)
        h.spin_until(lambda: all(v.opt_pub.get_subscription_count() for v in fleet.fleet.vehicles), what="graph")
        Driver(h, names).fly(12)   # (a solve every 3 steps: control_dt 0.03 s, a pose every 10 ms)
        h.spin_until(lambda: all(len(got[n]) >= 2 for n in names), what="the optimal paths")
    for i, n in enumerate(names):
        m = got[n][-1]
        assert len(m.poses) == BASE["horizon"] + 1 and m.header.frame_id == "map"
        first = m.poses[0].pose.position
        x0, y0 = _start(i)[0][:2]
        assert math.hypot(first.x - x0, first.y - y0) < 2.0, (n, first, (x0, y0))   # from its own pose


def test_a_silent_vehicle_is_not_waited_for_longer_than_fleet_max_wait():
    names = _names(3)
    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=0.02, **BASE))
        got = Driver(h, names).fly(12, mute=(2, 5))   # uav3 stops publishing at step 5 (its odom not stale yet)
        f = fleet.fleet
        assert len(got["uav1"]) == len(got["uav2"]) == 12 and len(got["uav3"]) == 5
        assert f.partial_ticks >= 1                    # the others were solved without uav3
        assert [v.solves for v in f.vehicles] == [4, 4, 2]


def test_a_completed_vehicle_gets_zero_and_the_others_fly_on():
    from std_msgs.msg import Bool  # noqa: PLC0415

    names = _names(2)
    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **BASE))
        d = Driver(h, names)
        d.fly(4)
        done = h.probe.create_publisher(Bool, "uav2/guidance/complete", LATCHED_QOS)
        done.publish(Bool(data=True))
        h.spin_until(lambda: fleet.fleet.vehicles[1].inputs.complete and d.pubs["uav2"][0].get_subscription_count() == 2,
                     10.0, "uav2 complete (its end-of-mission odom subscription matched)")
        got = d.fly(9)
        assert got["uav2"] == [0.0] * 9
        assert np.abs(got["uav1"]).max() > 0.0 and fleet.fleet.vehicles[0].solves >= 4


@pytest.mark.parametrize("change, match", [
    ({"vehicles": ["uav1", "uav1"]}, r"vehicles\[1\]: 'uav1' appears twice"),
    ({"vehicles": ["uav1", "2uav"]}, r"vehicles\[1\]: '2uav' is not a vehicle name"),
    ({"vehicles": ["a/b"]}, r"vehicles\[0\]: 'a/b' is not a vehicle name"),
    ({"vehicles": ["uav__1"]}, r"'uav__1' is not a vehicle name"),
    ({"mode": "realtime", "deadline_policy": "adapt"}, r"does not shrink its work to a deadline"),
    ({"on_complete": "loiter"}, r"on_complete 'loiter'"),
    ({"publish_candidates": True}, r"publish_candidates"),
    ({"seed": 2**31 - 1}, r"seed: 2147483647 \+ 1"),
])
def test_unsupported_fleet_settings_are_refused_at_start_with_the_reason(change, match):
    kw = {**BASE, "vehicles": ["uav1", "uav2"], **change}
    with RosHarness() as h:
        with pytest.raises(Exception, match=match):
            h.add(MppiControllerNode, parameter_overrides=params(**kw))


def test_kernel_backend_on_the_cpu_is_refused_in_fleet_mode():
    with RosHarness() as h:
        with pytest.raises(Exception, match=r"backend: 'kernel' needs device cuda"):
            h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, "backend": "kernel", "vehicles": ["a"]}))


def test_vehicle_names_and_the_single_vehicle_default():
    assert vehicles_error([]) is None and vehicles_error(["uav1", "b_2"]) is None
    assert "expected a list of strings" in vehicles_error([1, 2])
    for bad in ("", "_a", "a_", "a-b", "a b", "~a"):
        assert not VEHICLE_NAME.fullmatch(bad), bad
    with RosHarness() as h:
        c = h.add(MppiControllerNode, parameter_overrides=params(samples=64, horizon=10, device="cpu"))
        assert c.fleet is None and c.inputs is not None and list(c.get_parameter("vehicles").value) == []


def _cuda_ok():
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

    return cuda_status()[0]


@pytest.mark.skipif(not _cuda_ok(), reason="needs a usable CUDA device (cupy.cuda.is_available())")
def test_gpu_fleet_commands_equal_single_vehicle_kernel_controllers(monkeypatch):
    monkeypatch.setenv("MPPI_CUDA_GROUP", "1")   # the batched kernel's layout: one thread per sample
    monkeypatch.setenv("MPPI_CUDA_BLOCK", "128")
    names, steps = _names(4), 30
    # (BASE's odom_timeout: on an H100 the first launch blocked the executor ~1.4 s while the driver waited)
    gpu = {**BASE, **PAPER_MPPI, "device": "cuda", "backend": "auto"}
    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **gpu))
        assert fleet.fleet.device == "cuda"
        got = Driver(h, names).fly(steps)
    with RosHarness() as h:
        for i, nm in enumerate(names):
            h.add(MppiControllerNode, namespace=f"{h.ns}/{nm}",
                  parameter_overrides=params(**{**gpu, "backend": "kernel", "seed": BASE["seed"] + i}))
        ref = Driver(h, names).fly(steps)
    for nm in names:   # float32 kernel, the same per-sample code and Philox stream: equal to rounding
        np.testing.assert_allclose(got[nm], ref[nm], rtol=1e-5, atol=1e-5, err_msg=nm)


@pytest.mark.parametrize("managed", [False, True])
def test_a_fleet_node_prepares_its_device_as_it_is_made_or_configured(monkeypatch, managed):
    """The fleet's device is prepared once: as an unmanaged node is made, at a managed node's configure (the CUDA
    build itself: the GPU test below). Before, a fleet node returned before the step was registered, and a CUDA
    fleet compiled its kernel at its first batch, with the vehicles flying."""
    from mppi_guidance_ros.nodes import fleet as fleet_mod  # noqa: PLC0415

    calls = []
    monkeypatch.setattr(fleet_mod.FleetControl, "prepare_device", lambda self: calls.append(self))
    names = _names(2)
    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, lifecycle=managed, **BASE))
        assert node.managed == managed
        if managed:
            assert calls == [] and node.lifecycle_state == "unconfigured"
            from lifecycle_msgs.msg import Transition  # noqa: PLC0415
            from test_lifecycle import Manager  # noqa: PLC0415

            assert Manager(h, node).transition(Transition.TRANSITION_CONFIGURE)
        assert calls == [node.fleet]


def test_a_kernel_that_fails_to_build_at_start_moves_the_fleet_to_the_cpu_with_the_reason(monkeypatch):
    """A CUDA fleet builds its kernel as it starts; where that raises (a device or compiler error) the fleet flies on
    the CPU, as after a failed solve, and says why (the build stood in for by one that raises: no GPU here)."""
    from mppi_guidance_ros.core.campaign import batched_cuda  # noqa: PLC0415

    def broken(*a, **k):
        raise RuntimeError("nvrtc: no compiler")

    monkeypatch.setattr(batched_cuda, "prepare", broken)
    names = _names(2)
    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, fleet_max_wait=10.0, **BASE))
        f = node.fleet
        f.device = "cuda"   # (as resolved on a GPU machine)
        f.prepare_device()
        assert f.device == "cpu" and node.backend == "batched array" and "nvrtc: no compiler" in f.fallback_reason
        level, msg, _ = f.health()
        assert level >= 1 and "running on the CPU after a CUDA error" in msg
        got = Driver(h, names).fly(6)   # and it flies
        assert all(len(got[n]) >= 2 for n in names)


@pytest.mark.skipif(not _cuda_ok(), reason="needs a usable CUDA device (cupy.cuda.is_available())")
def test_a_cuda_fleet_builds_its_kernel_and_grid_sweep_before_any_path_comes(monkeypatch):
    """CuPy compiles a RawModule at its first use: a real-time fleet builds its batched kernel (the cost's terms)
    and, with the cost-to-go grids on its GPU thread, their sweep as it starts, not at the first path or grid with
    the vehicles flying."""
    from mppi_guidance_ros.core.campaign import batched_cuda  # noqa: PLC0415
    from mppi_guidance_ros.core import value_batch  # noqa: PLC0415

    monkeypatch.setattr(batched_cuda, "_MODULE", {})
    monkeypatch.setattr(value_batch, "_MODULE", {})
    names = _names(3)
    gpu = {**BASE, "device": "cuda", "backend": "auto", "mode": "realtime", "use_sim_time": False,
           "cost.type": "robust", "cost.cost_to_go": 0.04}
    with RosHarness() as h:
        fleet = h.add(MppiControllerNode, parameter_overrides=params(vehicles=names, **gpu))
        assert fleet.fleet.device == "cuda" and fleet.fleet.cost_to_go_mode == "device"
        assert all(v.path is None for v in fleet.fleet.vehicles)
        assert len(batched_cuda._MODULE) == 1 and "m" in value_batch._MODULE
        module = next(iter(batched_cuda._MODULE.values()))
        module.get_function("mppi_batched<0>")   # (built: no compile now)
        value_batch._MODULE["m"].get_function("vi_sweep")


# --------------------------------------------------------------------------- real time
@pytest.mark.parametrize("backend", ["array", "jit"])
def test_fleet_in_real_time_batches_the_newest_poses_on_a_worker_and_compensates_latency(backend):
    """Three vehicles at 100 Hz on the wall clock, 30-ms batched solves against control_dt 0.02 s:
    one worker solves the newest due pose of every vehicle together (the executor keeps answering),
    older due poses are dropped, each solve starts from the pose predicted by that vehicle's median
    latency, a deadline miss shows as WARN, and a vehicle that goes silent does not hold the others."""
    import threading  # noqa: PLC0415
    import time  # noqa: PLC0415

    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from geometry_msgs.msg import AccelStamped, PointStamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415
    from ros_fixtures import diag_level, diag_status, diag_values  # noqa: PLC0415

    if backend == "jit":
        pytest.importorskip("numba")
    names = ["uav1", "uav2", "uav3"]
    kw = {**BASE, "backend": backend, "vehicles": names, "mode": "realtime", "use_sim_time": False, "use_wind_estimate": False,
          "control_dt": 0.02, "odom_timeout": 0.3, "diagnostics_period": 0.2}
    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(**kw))
        fleet = node.fleet
        assert fleet.realtime and fleet.rt.worker is not None
        pr = h.probe
        cmds = {n: [] for n in names}
        pubs = {}
        for i, n in enumerate(names):
            pubs[n] = (pr.create_publisher(Odometry, f"{n}/odom", STREAM_QOS),
                       pr.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS))
            pr.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS).publish(
                make_path([(0.0, 10.0 * i), (500.0, 10.0 * i)]))
            pr.create_subscription(AccelStamped, f"{n}/cmd/lateral_accel",
                                   lambda m, n=n: cmds[n].append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                                  node.get_clock().now().nanoseconds)), STREAM_QOS)
        diags = h.listen(DiagnosticArray, "/diagnostics")
        h.spin_until(lambda: all(v.path is not None for v in fleet.vehicles)
                     and all(p.get_subscription_count() for n in names for p in pubs[n]), what="paths, graph")
        solved, threads = [], set()
        inner = fleet._solve_groups

        def slow(items, publish=True):
            threads.add(threading.current_thread().name)
            time.sleep(0.03)
            solved.append([(i, e[0], e[1].copy()) for i, e in items])
            return inner(items, publish)

        fleet._solve_groups = slow
        sent = {}

        def fly(seconds, silent=()):
            end, nxt, k = time.monotonic() + seconds, time.monotonic(), 0
            while time.monotonic() < end:
                if time.monotonic() >= nxt:
                    ns = node.get_clock().now().nanoseconds
                    for i, n in enumerate(names):
                        if n in silent:
                            continue
                        x = 0.1 * len(sent)
                        pubs[n][0].publish(make_odom(ns, x, 10.0 * i, 0.0))
                        pubs[n][1].publish(make_point(ns, x + R_LA, 10.0 * i))
                        sent[(i, ns)] = (x, 10.0 * i)
                    k += 1
                    nxt += 0.01
                h.executor.spin_once(timeout_sec=0.002)

        fly(2.0)
        assert threads == {"fleet_solve"}, threads          # never on the executor thread
        assert len(solved) >= 15, len(solved)                # ~30-ms ticks: up to ~60 in 2 s
        assert max(len(b) for b in solved) == 3             # the three vehicles in one batch
        for n in names:
            stamps = [c[0] for c in cmds[n]]
            assert len(stamps) >= 15 and stamps == sorted(stamps), n
            lat = sorted((rx - ns) / 1e9 for ns, rx in cmds[n][-50:])
            assert lat[len(lat) // 2] < 0.15, (n, lat)       # newest-pose answering: no backlog
        assert sum(v.inputs.poses_dropped for v in fleet.vehicles) >= 10
        # latency compensation: the late solves start ahead of their poses by ~V x median latency
        moved = [math.hypot(st[0] - sent[(i, ns)][0], st[1] - sent[(i, ns)][1])
                 for b in solved[-5:] for i, ns, st in b]
        delays = [fleet.vehicles[i].solve_latency.percentile(50) for i in range(3)]
        assert min(moved) > 0.1 and max(moved) < V * max(delays) * 1.5 + 0.05, (moved, delays)
        st = diag_status(diags, node.get_name())
        assert fleet.rt.misses >= 1 and diag_level(st) >= 1, (fleet.rt.misses, st and st.message)
        # the late vehicles are named (every batch is late here: each vehicle's commands)
        assert "late commands to" in st.message and all(n in st.message for n in names), st.message
        vals = diag_values(st)
        assert {"tick_solve_time_p95_ms", "deadline_misses", "uav1.latency_p50_ms"} <= set(vals)
        # every batch is late (30-ms solves against control_dt 0.02 s): those after the first second count apart
        assert 0 < int(vals["deadline_misses_after_1s"]) < int(vals["deadline_misses"]), vals
        parts = ("wait", "prepare", "publish") + (("steps", "device", "finish") if backend == "array" else ())
        assert {f"tick_{k}_time_p50_ms" for k in parts} <= set(vals), sorted(vals)   # where a batch's time goes
        if backend == "array":   # the solver's parts lie within the batch's solve (which sleeps 30 ms before them)
            inside = sum(float(vals[f"tick_{k}_time_p50_ms"]) for k in ("steps", "device", "finish"))
            assert 0.0 < inside < float(vals["tick_solve_time_p50_ms"]) - 25.0, vals
        # uav3 goes silent: the others keep their commands
        n0 = {n: len(cmds[n]) for n in names}
        fly(1.0, silent=("uav3",))
        assert len(cmds["uav1"]) - n0["uav1"] >= 8 and len(cmds["uav2"]) - n0["uav2"] >= 8
        assert fleet.vehicles[2].inputs.odom_stale


@pytest.mark.parametrize("cost", ["wind_track", "complex"])
def test_the_batched_cpu_step_equals_single_mppi_for_the_wind_stage_costs(cost):
    """The fleet's CPU solver (core.campaign CpuBatchedMPPI) with the wind stage costs (course heading and
    progress terms, which take the wind per flight) gives each vehicle the commands of a single array-backend
    MPPI with its seed (it raised TypeError on the per-flight wind)."""
    from mppi_guidance_ros.core.campaign.engine import CpuBatchedMPPI  # noqa: PLC0415
    from mppi_guidance_ros.core.costs import cost_from_config  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig  # noqa: PLC0415
    from mppi_guidance_ros.core.path import TargetState  # noqa: PLC0415

    cfg = MPPIConfig(samples=64, horizon=12, control_dt=0.05, warmup_iterations=3, lambda_=1.0)
    cm = cost_from_config({"cost": cost}, V, R_LA, 2.0)
    path = Path(PATHS[0])
    states = np.array([[0.0, 0.5, 0.1], [1.0, -0.5, -0.2]])
    winds = np.array([[3.0, -2.0], [-1.0, 4.0]])
    batched = CpuBatchedMPPI([cfg] * 2, [7, 8], cm, path, V, R_LA)
    idx = np.array([0, 1])
    for step_ in range(3):
        accel, _ = batched.command(idx, states, np.zeros(2, dtype=np.int64), np.array([5.0, 5.5]), winds,
                                   first=step_ == 0)
        if step_ == 0:
            singles = [MPPI(cfg, cm, path, V, R_LA, device="cpu", seed=7 + i, backend="array") for i in range(2)]
        want = [singles[i].command(states[i], TargetState(0, 5.0 + 0.5 * i), tuple(winds[i])).accel for i in range(2)]
        assert accel.tolist() == pytest.approx(want, rel=1e-9, abs=1e-9), step_


def _rt_fleet(h, names, **over):
    from geometry_msgs.msg import PointStamped  # noqa: PLC0415
    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from nav_msgs.msg import Path as PathMsg  # noqa: PLC0415

    kw = {**BASE, "vehicles": names, "mode": "realtime", "use_sim_time": False, "use_wind_estimate": False,
          "control_dt": 0.02, "odom_timeout": 0.3, "diagnostics_period": 0.2, **over}
    node = h.add(MppiControllerNode, parameter_overrides=params(**kw))
    pubs = {}
    for i, n in enumerate(names):
        pubs[n] = (h.probe.create_publisher(Odometry, f"{n}/odom", STREAM_QOS),
                   h.probe.create_publisher(PointStamped, f"{n}/virtual_target", STREAM_QOS))
        h.probe.create_publisher(PathMsg, f"{n}/path", LATCHED_QOS).publish(make_path([(0.0, 10.0 * i),
                                                                                       (500.0, 10.0 * i)]))
    h.spin_until(lambda: all(v.path is not None for v in node.fleet.vehicles)
                 and all(p.get_subscription_count() for n in names for p in pubs[n]), what="paths, graph")
    return node, pubs


def _fly_poses(h, node, pubs, seconds, names, until=None):
    """Poses and targets for every vehicle at 100 Hz for ``seconds`` (or until ``until()`` holds); returns the
    seconds flown."""
    import time  # noqa: PLC0415

    t0 = time.monotonic()
    end, nxt, k = t0 + seconds, t0, 0
    while time.monotonic() < end and not (until is not None and until()):
        if time.monotonic() >= nxt:
            ns = node.get_clock().now().nanoseconds
            for i, n in enumerate(names):
                pubs[n][0].publish(make_odom(ns, 0.1 * k, 10.0 * i, 0.0))
                pubs[n][1].publish(make_point(ns, 0.1 * k + R_LA, 10.0 * i))
            k += 1
            nxt += 0.01
        h.executor.spin_once(timeout_sec=0.002)
    return time.monotonic() - t0


def test_a_fleet_whose_commands_stop_while_odometry_flows_goes_error_per_vehicle():
    """The batched solve hangs (a stuck worker) while every vehicle's odometry flows: /diagnostics goes ERROR,
    naming each vehicle, within max_command_age (0.5 s) and a diagnostics period; with commands flowing it is OK."""
    import threading  # noqa: PLC0415

    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from ros_fixtures import diag_level, diag_message, diag_status  # noqa: PLC0415

    names = ["uav1", "uav2"]
    with RosHarness() as h:
        node, pubs = _rt_fleet(h, names)
        diags = h.listen(DiagnosticArray, "/diagnostics")
        _fly_poses(h, node, pubs, 1.0, names)
        st = diag_status(diags, node.get_name())
        assert diag_level(st) < 2 and "odometry flows" not in diag_message(st), diag_message(st)
        release = threading.Event()
        fleet = node.fleet
        inner = fleet._solve_groups

        def stuck(items, publish=True):
            release.wait(10.0)
            return inner(items, publish)

        fleet._solve_groups = stuck

        def named():
            return all(f"{n}: odometry flows, no command for" in diag_message(diag_status(diags, node.get_name()))
                       for n in names)

        try:
            # within max_command_age and one diagnostics period (1.5 s; the commands' ages cross 0.5 s a few ms apart,
            # so one report may name one vehicle and the next both), with slack for a loaded machine
            took = _fly_poses(h, node, pubs, 4.0, names, until=named)
            st = diag_status(diags, node.get_name())
            msg = diag_message(st)
            assert diag_level(st) == 2 and named(), msg
            assert took < 2.0, (took, msg)
        finally:
            release.set()


def test_a_fleet_with_paths_and_no_odometry_from_any_vehicle_goes_error():
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from ros_fixtures import diag_level, diag_message, diag_status  # noqa: PLC0415

    names = ["uav1", "uav2"]
    with RosHarness() as h:
        node, _ = _rt_fleet(h, names)
        diags = h.listen(DiagnosticArray, "/diagnostics")
        h.spin_until(lambda: "no vehicle's odometry has come: 2 with a path" in diag_message(
            diag_status(diags, node.get_name())), 5.0, "the ERROR")
        assert diag_level(diag_status(diags, node.get_name())) == 2


@pytest.mark.parametrize("backend", ["array", "jit"])
def test_the_warm_starts_of_skipped_ticks_shift_in_one_operation_as_each_alone(backend):
    """Real time: the vehicles whose last solve was more than one tick ago have their warm start moved on by the
    ticks skipped (Fleet.shift_sequences), in one array operation, as latency.shift_sequence moves each alone."""
    from mppi_guidance_ros.nodes.latency import shift_sequence  # noqa: PLC0415

    if backend == "jit":
        pytest.importorskip("numba")
    names = _names(3)
    with RosHarness() as h:
        node = h.add(MppiControllerNode, parameter_overrides=params(**{**BASE, "backend": backend, "vehicles": names}))
        f = node.fleet
        for v in f.vehicles:
            f.accept_path(v, b"key", Path(PATHS[0]))
        rng = np.random.default_rng(1)
        seqs = [rng.normal(size=node.config.horizon) for _ in names]
        for v, q in zip(f.vehicles, seqs):
            f.set_sequence_of(v, q)
        f.shift_sequences([(f.vehicles[0], 2), (f.vehicles[2], 40), (f.vehicles[1], 0)])
        want = [shift_sequence(seqs[0], 2), seqs[1], shift_sequence(seqs[2], 40)]
        for v, w in zip(f.vehicles, want):
            np.testing.assert_array_equal(f.sequence_of(v), w)
