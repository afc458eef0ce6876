"""rclpy nodes of mppi_guidance_ros.

Each node converts messages and parameters and calls the ROS-free core
(:mod:`mppi_guidance_ros.core`); no guidance math lives here.

========================  ==============================================  =====================
node (executable)         class                                           core object
========================  ==============================================  =====================
``uav_simulator``         :class:`.uav_simulator.UavSimulatorNode`        ``Simulator``
``ndo_estimator``         :class:`.ndo_estimator.NdoEstimatorNode`        ``DisturbanceObserver``
``virtual_target``        :class:`.virtual_target.VirtualTargetNode`      ``VirtualTarget``
``mppi_controller``       :class:`.mppi_controller.MppiControllerNode`    ``MPPI``
``pursuit_guidance``      :class:`.pursuit_guidance.PursuitGuidanceNode`  ``PursuitGuidance``
========================  ==============================================  =====================

Every class is a :class:`rclpy.node.Node` that takes ``**kwargs`` (``parameter_overrides``,
``namespace``, ``context``, ``cli_args`` ...), so a script can start them in-process
(see :mod:`mppi_guidance_ros.ros_engine`). Topics, frames, QoS and parameters: docs/NODES.md.
"""
