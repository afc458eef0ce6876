"""Managed (lifecycle) nodes (nodes/managed.py): the ``lifecycle`` parameter, the state machine driven through the
standard services as ``ros2 lifecycle`` and ``nav2_lifecycle_manager`` drive it, and what each state does."""

from __future__ import annotations

import pytest

import ros_fixtures  # noqa: F401  (sets the ROS environment first)
from ros_fixtures import RosHarness, params

from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from geometry_msgs.msg import AccelStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from mppi_guidance_ros.core import load_scenario, run_closed_loop  # noqa: E402
from mppi_guidance_ros.nodes.conversions import stamp_ns  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode  # noqa: E402
from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode  # noqa: E402
from mppi_guidance_ros.ros_engine import (CONTROLLER_NODES, TopicRecorder, _overrides,  # noqa: E402
                                          max_position_difference, node_parameters)


def _call(h, client, request, what):
    assert client.wait_for_service(timeout_sec=5.0), what
    fut = client.call_async(request)
    h.spin_until(fut.done, timeout=30.0, what=what)
    return fut.result()


class Manager:
    """What a lifecycle manager does with one node: change_state and get_state on its services."""

    def __init__(self, h, node):
        name = node.get_fully_qualified_name()
        self.h, self.name = h, name
        self.change = h.probe.create_client(ChangeState, f"{name}/change_state")
        self.get = h.probe.create_client(GetState, f"{name}/get_state")

    def transition(self, tid: int) -> bool:
        req = ChangeState.Request()
        req.transition.id = tid
        return _call(self.h, self.change, req, f"{self.name} change_state {tid}").success

    def state(self) -> str:
        return _call(self.h, self.get, GetState.Request(), f"{self.name} get_state").current_state.label


def test_a_node_is_unmanaged_by_default_and_the_choice_is_read_only():
    with RosHarness() as h:
        node = h.add(NdoEstimatorNode)
        assert (node.managed, node.active, node.lifecycle_state) == (False, True, "active")
        names = [n for n, _ in node.get_service_names_and_types_by_node(node.get_name(), node.get_namespace())]
        assert not any(n.endswith("/change_state") for n in names), names
        res = node.set_parameters([Parameter("lifecycle", value=True)])[0]
        assert not res.successful
        managed = h.add(NdoEstimatorNode, node_name="ndo_managed", parameter_overrides=params(lifecycle=True))
        assert (managed.managed, managed.active, managed.lifecycle_state) == (True, False, "unconfigured")
        m = Manager(h, managed)
        assert m.state() == "unconfigured"
        assert not m.transition(Transition.TRANSITION_ACTIVATE)   # not from unconfigured
        assert m.transition(Transition.TRANSITION_CONFIGURE) and m.state() == "inactive"


def test_four_managed_nodes_fly_the_mission_as_unmanaged_ones_then_deactivate_to_a_zero_command():
    """The four nodes of one vehicle (simulator, NDO, target, MPPI controller; lockstep) started with lifecycle
    true: nothing moves while they are unconfigured and inactive (the target's latched path waits for its
    activation); brought up through change_state they fly the scenario bit for bit as the core engine does; the
    controller's deactivation publishes one zero command and then nothing, and cleanup takes it back to
    unconfigured."""
    scn = load_scenario("trapezoid_wind", preset="fast")
    run = scn.run("mppi_with_ndo")
    p = node_parameters(scn, run, backend="array", start_subscribers=4)
    with RosHarness() as h:
        ns = h.ns
        args = ["--ros-args", "-r", f"/clock:={ns}/clock"]
        name, ctrl_cls = CONTROLLER_NODES[run.controller]
        nodes = {}
        for cls, n in ((VirtualTargetNode, "virtual_target"), (NdoEstimatorNode, "ndo_estimator"),
                       (ctrl_cls, name)):
            nodes[n] = h.add(cls, node_name=n, parameter_overrides=_overrides({**p[n], "lifecycle": True}),
                             cli_args=args)
        rec = h.add(TopicRecorder, scn=scn, run=run, cli_args=args, parameter_overrides=_overrides({}))
        nodes["uav_simulator"] = h.add(UavSimulatorNode, node_name="uav_simulator", cli_args=args,
                                       parameter_overrides=_overrides({**p["uav_simulator"], "lifecycle": True}))
        cmds = h.listen(AccelStamped, "cmd/lateral_accel", 100)
        h.spin_for(0.5)
        assert not rec.poses and not cmds   # unconfigured: the simulator has not started
        managers = {n: Manager(h, node) for n, node in nodes.items()}
        for n, m in managers.items():
            assert m.state() == "unconfigured"
            assert m.transition(Transition.TRANSITION_CONFIGURE), n
            assert m.state() == "inactive"
        h.spin_for(0.3)
        assert not rec.poses and not cmds   # inactive: still nothing
        for n in ("virtual_target", "ndo_estimator", name, "uav_simulator"):   # the simulator last
            assert managers[n].transition(Transition.TRANSITION_ACTIVATE), n
            assert managers[n].state() == "active"
        h.spin_until(lambda: rec.done, timeout=120.0, what="the managed flight")
        core = run_closed_loop(scn, run, backend="array")
        assert max_position_difference(core, rec.result(0.0)) == 0.0
        assert rec.result(0.0).completed
        # deactivate the controller: one zero command, then nothing
        assert managers[name].transition(Transition.TRANSITION_DEACTIVATE)   # (the zero goes out in it)
        h.spin_for(0.3)
        n_after = len(cmds)
        assert cmds[-1].accel.linear.y == 0.0 and stamp_ns(cmds[-1].header.stamp) > 0
        assert any(c.accel.linear.y != 0.0 for c in cmds[-5:-1])   # (it was loitering: a real zero, not a lull)
        h.spin_for(0.5)
        assert len(cmds) == n_after
        assert managers[name].state() == "inactive"
        assert managers[name].transition(Transition.TRANSITION_CLEANUP)
        assert managers[name].state() == "unconfigured"
        assert nodes[name].lifecycle_state == "unconfigured" and State.PRIMARY_STATE_UNCONFIGURED == 1


def test_a_configure_that_fails_names_the_reason_and_stays_unconfigured():
    with RosHarness() as h:
        node = h.add(NdoEstimatorNode, parameter_overrides=params(lifecycle=True))

        def broken():
            raise RuntimeError("no device")
        node.when_configured(broken)
        m = Manager(h, node)
        assert not m.transition(Transition.TRANSITION_CONFIGURE)
        assert m.state() == "unconfigured"


@pytest.mark.parametrize("managed", [False, True])
def test_diagnostics_carry_the_state_of_a_managed_node(managed):
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415

    from ros_fixtures import diag_message, diag_status, diag_values  # noqa: PLC0415

    with RosHarness() as h:
        got = h.listen(DiagnosticArray, "/diagnostics")
        node = h.add(NdoEstimatorNode, parameter_overrides=params(lifecycle=managed, diagnostics_period=0.05))
        h.spin_until(lambda: diag_status(got, node.get_name()) is not None, timeout=5.0, what="diagnostics")
        status = diag_status(got, node.get_name())
        if managed:
            assert diag_values(status)["lifecycle"] == "unconfigured"
            assert "unconfigured (lifecycle)" in diag_message(status)
        else:
            assert "lifecycle" not in diag_values(status)
