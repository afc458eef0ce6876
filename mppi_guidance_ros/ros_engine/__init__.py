"""The ``ros`` engine: every run of a scenario flown through the ROS 2 nodes and topics,
in one process, on one executor, in lockstep sim time, with no launch files.

::

    from mppi_guidance_ros.core import load_scenario
    from mppi_guidance_ros.ros_engine import InProcessStack, run_scenario_ros

    scn = load_scenario("line_wind", preset="fast")
    results = run_scenario_ros(scn, device="cpu", seed=0)      # same list[RunResult] as the core

    with InProcessStack(scn, scn.run("mppi_with_ndo")) as stack:  # one run, nodes at hand
        result = stack.run()
        stack.nodes["uav_simulator"].latency_stats()

Per run the stack starts, in a fresh ``rclpy.Context`` and a unique namespace (``/clock``
and ``/diagnostics`` remapped into it, so stacks never cross-talk):
``virtual_target``, ``ndo_estimator`` (runs with ``wind_estimate: ndo``),
``mppi_controller``, ``pursuit_guidance``, ``l1_guidance`` or ``npfg_guidance``, a :class:`TopicRecorder`, and
``uav_simulator`` in ``lockstep`` mode publishing ``/clock`` (every node has
``use_sim_time``). The closed loop of step k (stamp t_k) is::

    uav_simulator --odom(t_k)--> virtual_target --virtual_target(t_k)--> controller
                  --odom(t_k)--> ndo_estimator  --wind/estimate(t_k)---> controller
                  --odom(t_k)------------------------------------------> controller
    controller --cmd/lateral_accel(t_k)--> uav_simulator: step to t_k+1, publish ...

which is the order of :func:`mppi_guidance_ros.core.runner.run_closed_loop`: the target
updates from the pose of step k, the NDO has taken that pose, the controller solves on a
control tick (else holds), the simulator applies the command for one ``sim_dt``. The
recorder rebuilds each row from the topics (pose, command, true wind, estimate), runs the
core :class:`VirtualTarget` on the recorded poses for the target column and the
completion test, and scores with the core :class:`Recorder`. Hence, on the CPU backend,
the trajectory equals the core engine's to float rounding (the heading travels as a
quaternion).

Executors: ``events`` (rclpy's EventsExecutor, ~3x faster) is used only because the
stack spins it from the calling thread, which does everything; ``single``
(SingleThreadedExecutor) is the conservative choice. ``auto`` picks ``events``.

* :mod:`.in_process_stack`: :class:`InProcessStack` (one run's nodes), :func:`run_scenario_ros`,
  :func:`record_paths`, :func:`max_position_difference`;
* :mod:`.topic_recorder`: :class:`TopicRecorder`, the run rebuilt from the topics and scored;
* :mod:`.parameters`: :func:`node_parameters`, every node's parameters for a scenario run.
"""

from .in_process_stack import (EXECUTORS, InProcessStack, max_position_difference, record_paths,
                               run_scenario_ros)
from .parameters import (CONTROLLER_NODES, _overrides, cost_parameters, l1_parameters, mppi_parameters,
                         ndo_parameters, node_parameters, npfg_parameters, pursuit_parameters, simulator_parameters,
                         target_parameters)
from .topic_recorder import TopicRecorder

__all__ = ["EXECUTORS", "InProcessStack", "max_position_difference", "record_paths", "run_scenario_ros",
           "CONTROLLER_NODES", "cost_parameters", "l1_parameters", "mppi_parameters", "ndo_parameters",
           "node_parameters", "npfg_parameters", "pursuit_parameters", "simulator_parameters", "target_parameters",
           "TopicRecorder"]
