"""Reliability (docs/RELIABILITY.md), device cases on a real CUDA device (skipped without one): ``auto`` picks CUDA and
the fused kernel, the kernel keeps no rollouts (said once), the array backend on CUDA shows
real rollouts, a CUDA error mid-run moves the controller to the CPU, and the ROS engine flies
a scenario on the GPU like the core engine.
"""

from __future__ import annotations

import pytest

from ros_fixtures import PAPER_MPPI, ControllerRig, RosHarness, diag_message, diag_status, diag_values, make_odom, make_point, params  # noqa: I001,E501

from mppi_guidance_ros.core.backend import cuda_status  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402

pytestmark = pytest.mark.skipif(not cuda_status()[0], reason="needs a usable CUDA device")


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


def _rig(h, **kw):
    over = params(**{**PAPER_MPPI, **kw}, samples=1024, horizon=20, control_dt=0.05, warmup_iterations=1,
                  diagnostics_period=0.01)
    r = ControllerRig(h, MppiControllerNode, over)

    def fly(k):
        n = len(r.cmds)
        ns = k * 50_000_000
        r.po.publish(make_odom(ns, 0.5 * k, 0.0, 0.3))
        r.pt.publish(make_point(ns, 0.5 * k + 4.0, 3.0))
        h.spin_until(lambda: len(r.cmds) == n + 1, timeout=30.0, what=f"command {k}")
        return r.cmds[-1].accel.linear.y

    return r, fly


def test_auto_picks_cuda_and_the_kernel_which_keeps_no_rollouts_and_says_so_once(h, capfd):
    from visualization_msgs.msg import MarkerArray  # noqa: PLC0415

    r, fly = _rig(h, device="auto", publish_candidates=True)
    ctrl = r.node
    assert (ctrl.device, ctrl.backend, ctrl.mppi.backend) == ("cuda", "kernel", "kernel")
    cand = h.listen(MarkerArray, "mppi_controller/candidate_trajectories")
    h.spin_until(lambda: ctrl.cand_pub.get_subscription_count(), what="candidates subscription")
    assert fly(0) != 0.0 and fly(1) != 0.0
    h.spin_for(0.1)
    assert not cand and "keeps no sampled rollouts" in ctrl._candidates_note
    assert capfd.readouterr().err.count("keeps no sampled rollouts") == 1
    h.spin_until(lambda: "candidates" in diag_values(diag_status(r.diags, "mppi_controller")), what="diagnostics")


def test_array_backend_on_cuda_publishes_the_real_rollouts(h):
    from visualization_msgs.msg import MarkerArray  # noqa: PLC0415

    r, fly = _rig(h, device="cuda", backend="array", publish_candidates=True, candidates_count=5)
    cand = h.listen(MarkerArray, "mppi_controller/candidate_trajectories")
    h.spin_until(lambda: r.node.cand_pub.get_subscription_count(), what="candidates subscription")
    fly(0)
    h.spin_until(lambda: cand, what="candidates")
    expected = r.node.mppi.candidate_trajectories(5)
    assert [[(p.x, p.y) for p in mk.points] for mk in cand[0].markers] == \
        [list(map(tuple, t)) for t in expected.tolist()]


def test_a_cuda_error_mid_run_moves_the_kernel_controller_to_the_cpu(h, capfd):
    r, fly = _rig(h, device="cuda")
    ctrl = r.node
    assert fly(0) != 0.0 and ctrl.backend == "kernel"

    def fail(*_a, **_k):
        raise RuntimeError("cudaErrorLaunchFailure: unspecified launch failure (simulated)")

    ctrl.mppi.command = fail
    assert fly(1) != 0.0
    assert (ctrl.device, ctrl.backend, ctrl.mppi.device) == ("cpu", "array", "cpu")
    assert fly(2) != 0.0
    assert "switching to the CPU" in capfd.readouterr().err
    h.spin_until(lambda: "running on the CPU" in diag_message(diag_status(r.diags, "mppi_controller")),
                 what="diagnostics WARN")


def test_ros_engine_on_cuda_flies_like_the_core_engine():
    from mppi_guidance_ros.core import load_scenario, run_scenario  # noqa: PLC0415
    from mppi_guidance_ros.ros_engine import max_position_difference, run_scenario_ros  # noqa: PLC0415

    scn = load_scenario("line_wind", preset="fast")
    runs = ["mppi_with_ndo"]
    core = run_scenario(scn, device="cuda", seed=0, runs=runs)[0]
    ros = run_scenario_ros(scn, device="cuda", seed=0, runs=runs)[0]
    print(f"cuda (kernel): core {core.time_to_complete} s, ros {ros.time_to_complete} s, max position "
          f"difference {max_position_difference(core, ros)} m")
    assert ros.completed and core.completed
    assert max_position_difference(core, ros) < 1e-6
