"""The controller's stall watchdog (nodes/stall.py on core/stall_watchdog.py): a virtual target that does
not advance along the path turns /diagnostics WARN, then ERROR; progress again gives OK."""

from __future__ import annotations

import pytest

from ros_fixtures import PAPER_MPPI, ControllerRig, RosHarness, diag_level, diag_message, diag_status, make_odom, make_point, params  # noqa: E501,I001

from rclpy.parameter import Parameter  # noqa: E402

from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: E402

MS = 1_000_000
FAST = params(**PAPER_MPPI, samples=32, horizon=5, control_dt=0.05, warmup_iterations=1, device="cpu", mode="lockstep",
              odom_timeout=3600.0, **{"stall.min_rate": 1.0, "stall.warn_after": 0.5, "stall.error_after": 1.0})


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


def _level(h, r):
    r.node.publish_diagnostics(None)
    h.spin_until(lambda: diag_status(r.diags, r.node.get_name()) is not None, what="diagnostics")
    st = diag_status(r.diags, r.node.get_name())
    return diag_level(st), diag_message(st)


def test_a_stalled_target_warns_then_errors_and_progress_clears_it(h):
    r = ControllerRig(h, MppiControllerNode, FAST)  # the path is the line (0, 0) -> (50, 50)

    def fly(k, along):  # pose and target on the path, the target `along` metres from the start
        n = len(r.cmds)
        ns = k * 50 * MS
        p = (along - 4.0) / 2 ** 0.5
        q = along / 2 ** 0.5
        r.po.publish(make_odom(ns, p, p, 0.785))
        r.pt.publish(make_point(ns, q, q))
        h.spin_until(lambda: len(r.cmds) > n, what=f"command {k}")

    k = 0
    for _ in range(30):  # 1.5 s at 10 m/s of progress: OK
        fly(k, 5.0 + 0.5 * k)
        k += 1
    assert _level(h, r)[0] == 0
    stuck = 5.0 + 0.5 * k
    levels = []
    for _ in range(50):  # 2.5 s without progress
        fly(k, stuck)
        k += 1
        r.node.publish_diagnostics(None)
        h.spin_until(lambda: diag_status(r.diags, r.node.get_name()) is not None, what="diagnostics")
        levels.append(diag_level(diag_status(r.diags, r.node.get_name())))
    assert 1 in levels and levels[-1] == 2, levels
    first_warn, first_error = levels.index(1), levels.index(2)
    assert first_warn < first_error  # WARN first, then ERROR (0.5 s and 1.0 s of stall + the window)
    assert "stall" in _level(h, r)[1]
    for _ in range(60):  # progress again: the rate over the window recovers
        stuck += 0.5
        fly(k, stuck)
        k += 1
    assert _level(h, r)[0] == 0


def test_stall_parameters_are_checked_and_zero_turns_it_off(h):
    r = ControllerRig(h, MppiControllerNode, FAST)
    res = r.node.set_parameters_atomically([Parameter("stall.error_after", value=0.1)])
    assert not res.successful and "stall.error_after" in res.reason
    assert r.node.set_parameters([Parameter("stall.min_rate", value=0.0)])[0].successful
    assert r.node.stall.watchdog is None
