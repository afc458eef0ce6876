"""MPPI path-following guidance for UAVs with a nonlinear disturbance observer.

The ROS-free core lives in :mod:`mppi_guidance_ros.core`; the rclpy nodes in
:mod:`mppi_guidance_ros.nodes` only convert messages and parameters and call it.
"""

__version__ = "0.1.0"
